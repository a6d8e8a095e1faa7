"""The lockstep round trip of RemoteVectorEnv.step against a real sim_node, taken apart.

    .venv/bin/python bench/round_trip.py [--steps 2000] [--rounds 3] [--variants a,b] [--profile]

Each case runs a sim_node process (``python -m sim_node.sim_node``, the sim under timing
wrappers) and a learner process (an rclpy node, its executor on a thread, RemoteVectorEnv,
zero actions), both started fresh, at N = 1 and N = 16. Per vector step both processes stamp
CLOCK_MONOTONIC (shared by all processes of the machine) around what the step is made of:

  learner: build the CommandBatch, publish, wait (wait set), take (bytes), deserialize,
           check, convert to a VectorStep;
  sim:     executor wake-up -> callback, deserialize, check + env.step, build the StepBatch,
           publish (transitions, /clock);

so the two deliveries (learner publish -> sim callback, sim publish -> learner wake-up) come
out too. Variants (``VARIANTS``) are run alternately, round by round, so that their ratios
are fair on a shared, noisy machine; the load average is recorded with each run. CPU time
of both processes over the measured steps is read from /proc. ``--profile`` adds a cProfile
of both processes per N. Writes bench/results/round_trip.json and round_trip.md.
"""

from __future__ import annotations

import os
import random
import sys

# Before anything imports rclpy: a domain of this run's own, nothing leaves the machine.
os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(101, 200)))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)

import argparse  # noqa: E402
import datetime as _dt  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import pstats  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "bench" / "results"
TASK = "SafetyHopperVelocity-v1"
NS = time.monotonic_ns

# name -> (description, extra environment of both processes). Only variants that the code
# and the process environment offer (nothing here patches the product's code).
VARIANTS: dict[str, tuple[str, dict[str, str]]] = {
    "base": ("this checkout's code, Fast DDS defaults (shared memory, synchronous)", {}),
    "baseline": ("the code of --baseline DIR (another checkout, e.g. a worktree of an older "
                 "commit)", {}),
    "pinned": ("as base, learner on CPU 0, sim on CPU 1 (sched_setaffinity)",
               {"ESPO_RT_PIN": "1"}),
    "udp": ("as base, Fast DDS builtin transport UDPv4 only (no shared memory)",
            {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}),
    "async": ("as base, Fast DDS asynchronous publication mode",
              {"RMW_FASTRTPS_PUBLICATION_MODE": "ASYNCHRONOUS"}),
}
BASELINE: list[str] = []  # --baseline DIR


def _process_settings(role: int) -> None:
    """The process-level knobs of a variant (no code of the product is changed)."""
    if os.environ.get("ESPO_RT_PIN") and len(os.sched_getaffinity(0)) > 1:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[role]})


def _cpu_s(pid: int | str = "self") -> float:
    """utime + stime of a process, in seconds."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _profiled(out: str | None):
    if not out:
        return None
    import cProfile  # only in a profiled run

    prof = cProfile.Profile()
    prof.enable()
    return prof


def _dump(prof, out: str | None) -> None:
    if prof is not None:
        prof.disable()
        prof.dump_stats(out)


# ------------------------------------------------------------------ sim process
def run_sim(out: str, prof_out: str | None, argv: list[str]) -> int:
    """sim_node's main, with stamps around its per-command work (class-level wrappers)."""
    import rclpy.publisher

    import sim_node.sim_node as sn
    from espo_ros.envs.vector_env import SafeVectorEnv

    rows: list[list[int]] = []  # [enter, deser_end, step0, step1, msg1, pub0, pub1, leave]
    cur: list[int] = []
    cpu_at: dict[int, float] = {}

    orig_bytes = sn.SimNode.on_command_bytes
    deser_name = "deserialize" if hasattr(sn, "deserialize") else "deserialize_message"
    orig_deser = getattr(sn, deser_name)
    # The sim steps a group of its envs (step_range) since pipelined lockstep; older code
    # steps them all (step).
    step_name = "step_range" if hasattr(SafeVectorEnv, "step_range") else "step"
    orig_step = getattr(SafeVectorEnv, step_name)
    orig_to_msg = getattr(sn, "step_to_msg", None)
    orig_publish = rclpy.publisher.Publisher.publish

    def on_command_bytes(self, data):
        nonlocal cur
        cur = [NS(), 0, 0, 0, 0, 0, 0, 0]
        if len(rows) == 200:  # from here on, the sim's CPU per command
            cpu_at[200] = time.process_time()
        orig_bytes(self, data)
        cur[7] = NS()
        rows.append(cur)
        cpu_at["last"] = time.process_time()

    def deser(data, cls):
        msg = orig_deser(data, cls)
        cur[1] = NS()
        return msg

    def step(self, *args):
        cur[2] = NS()
        res = orig_step(self, *args)
        cur[3] = NS()
        return res

    def to_msg(*a, **k):
        msg = orig_to_msg(*a, **k)
        cur[4] = NS()
        return msg

    def publish(self, msg):
        t0 = NS()
        orig_publish(self, msg)
        if cur and not cur[5] and self.topic_name.endswith("/sim/transitions"):
            cur[5], cur[6] = t0, NS()

    _process_settings(1)
    sn.SimNode.on_command_bytes = on_command_bytes
    setattr(sn, deser_name, deser)
    setattr(SafeVectorEnv, step_name, step)
    if orig_to_msg is not None:
        sn.step_to_msg = to_msg
    if hasattr(sn, "step_bytes"):  # a raw publish of CDR bytes
        orig_bytes_out = sn.step_bytes

        def to_bytes(*a, **k):
            out = orig_bytes_out(*a, **k)
            cur[4] = NS()
            return out
        sn.step_bytes = to_bytes
    rclpy.publisher.Publisher.publish = publish
    prof = _profiled(prof_out)
    try:
        code = sn.main(["sim_node", *argv])
    finally:
        _dump(prof, prof_out)
        Path(out).write_text(json.dumps({"rows": rows, "cpu": {str(k): v for k, v in
                                                               cpu_at.items()}}))
    return code


# ------------------------------------------------------------------ learner process
def run_learner(out: str, prof_out: str | None, ns: str, n: int, steps: int,
                warmup: int) -> int:
    import threading

    import numpy as np
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    import espo_ros.ros.remote_env as re_mod
    import espo_ros.ros.sim_link as link_mod
    from espo_ros.ros.taker import SubscriptionTaker

    _process_settings(0)
    rclpy.init()
    node = rclpy.create_node(f"rt_learner_{os.getpid()}")
    executor = SingleThreadedExecutor()
    executor.add_node(node)

    def spin():
        try:
            executor.spin()
        except Exception:  # noqa: BLE001 - shutdown races at the end
            pass

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    env = re_mod.RemoteVectorEnv(node, [ns], step_timeout=30.0, connect_timeout=120.0)
    env.reset(0)

    # [start, cmd_built, pub0, pub1, first_wake, wait_s, waits, take_s, deser_s, check_s,
    #  conv0, end]
    cur: list = []
    deser_name = "deserialize" if hasattr(link_mod, "deserialize") else "deserialize_message"
    orig = {"cmd": getattr(re_mod, "command_msg", None), "conv": re_mod.msg_to_step,
            "deser": getattr(link_mod, deser_name), "check": link_mod.check_answer,
            "take": SubscriptionTaker.take_all, "wait": SubscriptionTaker.wait}
    pub = env.links[0].command_pub
    orig_pub = pub.publish

    def cmd(*a, **k):
        m = orig["cmd"](*a, **k)
        cur[1] = NS()
        return m

    def publish(msg):
        cur[2] = NS()
        orig_pub(msg)
        cur[3] = NS()

    def wait(self, subs, timeout):
        t0 = NS()
        orig["wait"](self, subs, timeout)
        t1 = NS()
        if not cur[4]:
            cur[4] = t1
        cur[5] += t1 - t0
        cur[6] += 1

    def take(sub):
        t0 = NS()
        r = orig["take"](sub)
        cur[7] += NS() - t0
        return r

    def deser(data, cls):
        t0 = NS()
        r = orig["deser"](data, cls)
        cur[8] += NS() - t0
        return r

    def check(*a, **k):
        t0 = NS()
        r = orig["check"](*a, **k)
        cur[9] += NS() - t0
        return r

    def conv(msg):
        cur[10] = NS()
        return orig["conv"](msg)

    re_mod.msg_to_step = conv
    if orig["cmd"] is not None:
        re_mod.command_msg = cmd
    if hasattr(re_mod, "command_bytes"):  # a raw publish of CDR bytes
        orig["cmd_bytes"] = re_mod.command_bytes

        def cmd_bytes(*a, **k):
            m = orig["cmd_bytes"](*a, **k)
            cur[1] = NS()
            return m
        re_mod.command_bytes = cmd_bytes
    setattr(link_mod, deser_name, deser)
    link_mod.check_answer = check
    SubscriptionTaker.take_all = staticmethod(take)
    SubscriptionTaker.wait = wait
    pub.publish = publish

    actions = np.zeros((n, env.act_dim))
    rows = []
    cpu0 = wall0 = 0.0
    prof = None
    for k in range(warmup + steps):
        if k == warmup:
            cpu0, wall0 = time.process_time(), time.monotonic()
            prof = _profiled(prof_out)
        cur = [NS(), 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]
        env.step(actions)
        cur[11] = NS()
        rows.append(cur)
    _dump(prof, prof_out)
    cpu = time.process_time() - cpu0
    wall = time.monotonic() - wall0
    Path(out).write_text(json.dumps({"rows": rows, "cpu_s": cpu, "wall_s": wall,
                                     "warmup": warmup}))
    env.close()
    executor.shutdown(timeout_sec=2.0)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


# ------------------------------------------------------------------ orchestration
def _median(xs):
    s = sorted(xs)
    return s[len(s) // 2] if s else float("nan")


def _pct(xs, p):
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(p / 100 * (len(s) - 1))))] if s else float("nan")


def analyse(lrn: dict, sim: dict) -> dict:
    """Per-step medians (ms) of each part, joined by step index (both count from reset)."""
    warm = lrn["warmup"]
    lr = lrn["rows"][warm:]
    # The sim's rows: one per command, in order; the reset leaves the step index at 0, so
    # row i of the sim is step i of the learner (no re-sends in a healthy run).
    sr = sim["rows"][warm:warm + len(lr)]
    ms = 1e-6
    parts: dict[str, list[float]] = {k: [] for k in (
        "round_trip", "l_build", "l_publish", "deliver_l2s", "s_deserialize", "s_step",
        "s_build", "s_publish", "s_after", "deliver_s2l", "l_wait", "l_take", "l_deserialize",
        "l_check", "l_convert", "l_rest")}
    for a, b in zip(lr, sr):
        start, built, p0, p1, wake, wait_ns, _w, take, deser, check, conv0, end = a
        enter, d1, st0, st1, m1, sp0, sp1, leave = b
        parts["round_trip"].append((end - start) * ms)
        parts["l_build"].append((built - start) * ms)
        parts["l_publish"].append((p1 - p0) * ms)
        parts["deliver_l2s"].append((enter - p0) * ms)
        parts["s_deserialize"].append((d1 - enter) * ms)
        parts["s_step"].append((st1 - d1) * ms)
        parts["s_build"].append((m1 - st1) * ms)
        parts["s_publish"].append((sp1 - sp0) * ms)
        parts["s_after"].append((leave - sp1) * ms)
        parts["deliver_s2l"].append((wake - sp0) * ms)
        parts["l_wait"].append(wait_ns * ms)
        parts["l_take"].append(take * ms)
        parts["l_deserialize"].append(deser * ms)
        parts["l_check"].append(check * ms)
        parts["l_convert"].append((end - conv0) * ms)
        parts["l_rest"].append(((end - start) - (built - start) - (p1 - p0) - wait_ns - take
                                - check - (end - conv0)) * ms)
    out = {k: {"p50": _median(v), "mean": sum(v) / len(v)} for k, v in parts.items() if v}
    rt = parts["round_trip"]
    out["round_trip"]["p99"] = _pct(rt, 99)
    out["steps"] = len(lr)
    out["learner_cpu_per_step_ms"] = lrn["cpu_s"] / len(lr) * 1e3
    out["wall_per_step_ms"] = lrn["wall_s"] / len(lr) * 1e3
    cpu = sim.get("cpu", {})
    if "200" in cpu and "last" in cpu:
        steps_after = max(1, len(sim["rows"]) - 201)
        out["sim_cpu_per_step_ms"] = (cpu["last"] - cpu["200"]) / steps_after * 1e3
    return out


def run_case(variant: str, n: int, steps: int, warmup: int, tmp: Path,
             profile: bool = False) -> dict:
    extra = VARIANTS[variant][1]
    src = BASELINE[0] if variant == "baseline" else str(REPO)
    env = dict(os.environ, **extra, PYTHONPATH=src + os.pathsep
               + os.environ.get("PYTHONPATH", ""))
    tag = f"rt{os.getpid()}_{variant}_{n}_{random.randrange(1 << 30)}"
    ns = f"/{tag}"
    sim_out, lrn_out = tmp / f"{tag}_sim.json", tmp / f"{tag}_lrn.json"
    sim_prof = str(tmp / f"{tag}_sim.pstats") if profile else ""
    lrn_prof = str(tmp / f"{tag}_lrn.pstats") if profile else ""
    here = str(Path(__file__).resolve())
    log = tempfile.TemporaryFile(mode="w+")
    sim = subprocess.Popen(
        [sys.executable, here, "--as-sim", str(sim_out), sim_prof, "--ros-args", "-r",
         f"__ns:={ns}", "-p", f"task:={TASK}", "-p", f"num_envs:={n}", "-p", "seed:=0"],
        stdout=log, stderr=subprocess.STDOUT, env=env, cwd=REPO)
    load = os.getloadavg()[0]
    lrn_log = tempfile.TemporaryFile(mode="w+")
    learner = subprocess.Popen(
        [sys.executable, here, "--as-learner", str(lrn_out), lrn_prof, ns, str(n), str(steps),
         str(warmup)], env=env, cwd=REPO, stdout=lrn_log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 600
        while learner.poll() is None:
            if sim.poll() is not None or time.monotonic() > deadline:  # no waiting in vain
                learner.kill()
                learner.wait(timeout=5)
                log.seek(0)
                raise RuntimeError(f"sim of {variant} N={n} exited ({sim.returncode}) or "
                                   f"the case ran over 600 s: {log.read()[-2000:]}")
            time.sleep(0.2)
        if learner.returncode != 0 and not lrn_out.exists():
            lrn_log.seek(0)
            raise RuntimeError(f"learner of {variant} N={n} failed: {lrn_log.read()[-2000:]}")
    finally:
        sim.send_signal(signal.SIGINT)
        try:
            sim.wait(timeout=20)
        except subprocess.TimeoutExpired:
            sim.kill()
            sim.wait(timeout=5)
    if not sim_out.exists():
        log.seek(0)
        raise RuntimeError(f"sim of {variant} N={n} wrote no stamps: {log.read()[-2000:]}")
    out = analyse(json.loads(lrn_out.read_text()), json.loads(sim_out.read_text()))
    out["load_avg_1min"] = load
    if profile:
        out["profiles"] = {"learner": lrn_prof, "sim": sim_prof}
    return out


def top(path: str, n: int = 25) -> str:
    s = io.StringIO()
    pstats.Stats(path, stream=s).strip_dirs().sort_stats("tottime").print_stats(n)
    text = s.getvalue()
    return text[text.find("ncalls"):] if "ncalls" in text else text


PARTS = [("round_trip", "round trip (RemoteVectorEnv.step)"),
         ("l_build", "learner: build CommandBatch"),
         ("l_publish", "learner: publish"),
         ("deliver_l2s", "learner publish start -> sim callback"),
         ("s_deserialize", "sim: deserialize"),
         ("s_step", "sim: checks + env.step"),
         ("s_build", "sim: build StepBatch"),
         ("s_publish", "sim: publish transitions"),
         ("s_after", "sim: /clock publish, callback end"),
         ("deliver_s2l", "sim publish start -> learner wake-up"),
         ("l_wait", "learner: in the wait set"),
         ("l_take", "learner: take (bytes)"),
         ("l_deserialize", "learner: deserialize"),
         ("l_check", "learner: check_answer"),
         ("l_convert", "learner: msg_to_step"),
         ("l_rest", "learner: the rest of step")]


def markdown(res: dict) -> str:
    m = res["machine"]
    lines = ["# Round trip of RemoteVectorEnv.step (learner <-> one sim_node)", "",
             f"- command: `{res['command']}`", f"- date: {res['date']}",
             f"- machine: nproc={m['nproc']}, {m['platform']}, python {m['python']}, "
             f"RMW {m['rmw']}",
             f"- {res['steps']} measured vector steps per run at N=1 (fewer at larger N) after "
             f"{res['warmup']} warm-up, "
             f"{res['rounds']} round(s), variants alternated within each round; load "
             "average (1 min) at each run's start in the tables", ""]
    ref = "baseline" if "baseline" in res["variants"] else "base"
    lines += ["## Round trip per variant (median over rounds of each run's p50 / p99)", "",
              f"Ratios are to `{ref}`. CPU: the process CPU time (all threads, /proc) per "
              "measured step, which a loaded machine inflates less than the wall-clock "
              "round trip.", "",
              "| variant | N | p50 ms | p99 ms | p50 ratio | learner CPU ms/step | "
              "sim CPU ms/step | CPU ratio | p50 of each round | load (1 min) |",
              "|---|---|---:|---:|---:|---:|---:|---:|---|---|"]
    for n_key, by_var in res["summary"].items():
        r = by_var.get(ref, {})
        for var, v in by_var.items():
            p50_ratio = v["p50"] / r["p50"] if r else float("nan")
            cpu_ratio = ((v["learner_cpu"] + v["sim_cpu"]) / (r["learner_cpu"] + r["sim_cpu"])
                         if r else float("nan"))
            rounds = "/".join(f"{x:.2f}" for x in v["all_p50"])
            lines.append(f"| {var} | {n_key} | {v['p50']:.3f} | {v['p99']:.3f} | "
                         f"{p50_ratio:.2f} | {v['learner_cpu']:.3f} | {v['sim_cpu']:.3f} | "
                         f"{cpu_ratio:.2f} | {rounds} | {v['load']} |")
    lines += ["", "Variants:", ""]
    lines += [f"- `{k}`: {d}" + (f" (`{e}`)" if e else "") for k, (d, e) in VARIANTS.items()
              if k in res["variants"]]
    shown = [v for v in ("baseline", "base") if v in res["variants"]]
    cols = [(var, n_key) for n_key in res["summary"] for var in shown]
    lines += ["", "## Where a step's time goes (per-step medians, ms; each variant's last "
              "round)", "",
              "| part | " + " | ".join(f"{var} {n_key}" for var, n_key in cols) + " |",
              "|---|" + "---:|" * len(cols)]
    for key, label in PARTS:
        cells = []
        for var, n_key in cols:
            runs = [r for r in res["runs"] if r["variant"] == var and f"N={r['n']}" == n_key]
            cells.append(f"{runs[-1]['result'][key]['p50']:.3f}" if runs else "")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    if res.get("notes"):
        lines += ["", "## Notes", ""] + [f"- {x}" for x in res["notes"]]
    for title, text in res.get("profiles", {}).items():
        lines += ["", f"## cProfile: {title} (by tottime)", "", "```", text.rstrip(), "```"]
    return "\n".join(lines) + "\n"


NOTES: list[str] = []


def steps_for(steps: int, n: int) -> int:
    """Measured steps at N envs: ``steps`` at N = 1, fewer for bigger N (physics dominates)."""
    return steps if n == 1 else max(300, steps * 4 // n)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--sizes", default="1,16")
    ap.add_argument("--variants", default="base,pinned,udp,async",
                    help=f"comma-separated, of: {', '.join(VARIANTS)}")
    ap.add_argument("--baseline", default="",
                    help="a checkout whose code the variant 'baseline' runs (and which the "
                    "ratios are taken to, if given)")
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--profile-variant", default="base")
    ap.add_argument("--out", default=str(RESULTS / "round_trip"))
    a = ap.parse_args()
    variants = a.variants.split(",")
    if a.baseline:
        if not (Path(a.baseline) / "sim_node" / "sim_node.py").is_file():
            print(f"round_trip: error: --baseline {a.baseline} is not a checkout of this "
                  "project (no sim_node/sim_node.py in it)", file=sys.stderr)
            return 2
        BASELINE.append(str(Path(a.baseline).resolve()))
        if "baseline" not in variants:
            variants.insert(0, "baseline")
    elif "baseline" in variants:
        print("round_trip: error: variant baseline needs --baseline DIR", file=sys.stderr)
        return 2
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        print(f"round_trip: error: unknown variant(s) {unknown}: expected some of "
              f"{list(VARIANTS)}", file=sys.stderr)
        return 2
    sizes = [int(x) for x in a.sizes.split(",")]
    runs = []
    profiles = {}
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        for rnd in range(a.rounds):
            order = variants if rnd % 2 == 0 else variants[::-1]
            for n in sizes:
                for var in order:
                    r = run_case(var, n, steps_for(a.steps, n), a.warmup, tmp)
                    runs.append({"round": rnd, "variant": var, "n": n, "result": r})
                    print(f"round {rnd} N={n:<3} {var:<14} p50 {r['round_trip']['p50']:.3f} "
                          f"p99 {r['round_trip']['p99']:.3f} ms  load {r['load_avg_1min']:.2f}",
                          flush=True)
        if a.profile:
            for n in sizes:
                r = run_case(a.profile_variant, n, steps_for(a.steps, n), a.warmup, tmp,
                             profile=True)
                profiles[f"learner, N={n} (measured steps)"] = top(r["profiles"]["learner"])
                profiles[f"sim node, N={n} (whole life)"] = top(r["profiles"]["sim"])
    summary: dict[str, dict] = {}
    for n in sizes:
        by_var = summary.setdefault(f"N={n}", {})
        for var in variants:
            rs = [r["result"] for r in runs if r["variant"] == var and r["n"] == n]
            by_var[var] = {
                "p50": _median([r["round_trip"]["p50"] for r in rs]),
                "p99": _median([r["round_trip"]["p99"] for r in rs]),
                "learner_cpu": _median([r["learner_cpu_per_step_ms"] for r in rs]),
                "sim_cpu": _median([r.get("sim_cpu_per_step_ms", float("nan")) for r in rs]),
                "load": "/".join(f"{r['load_avg_1min']:.1f}" for r in rs),
                "all_p50": [r["round_trip"]["p50"] for r in rs]}
    res = {"command": ".venv/bin/python bench/round_trip.py " + " ".join(sys.argv[1:]),
           "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
           "machine": {"nproc": os.cpu_count(), "platform": platform.platform(),
                       "python": platform.python_version(),
                       "rmw": os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")},
           "steps": a.steps, "warmup": a.warmup, "rounds": a.rounds, "variants": variants,
           "summary": summary, "runs": runs, "profiles": profiles, "notes": NOTES}
    Path(a.out + ".json").write_text(json.dumps(res, indent=1))
    Path(a.out + ".md").write_text(markdown(res))
    print(f"wrote {a.out}.json and {a.out}.md")
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--as-sim":
        sys.exit(run_sim(sys.argv[2], sys.argv[3] or None, sys.argv[4:]))
    if len(sys.argv) > 2 and sys.argv[1] == "--as-learner":
        o, p, ns_, n_, s_, w_ = sys.argv[2:8]
        sys.exit(run_learner(o, p or None, ns_, int(n_), int(s_), int(w_)))
    sys.exit(main())
