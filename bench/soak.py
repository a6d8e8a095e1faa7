"""Soak: a long signed, recorded run over ROS 2 under a flood of forged messages and a full disk.

    .venv/bin/python bench/soak.py [--transitions 1000000] [--num-envs 16] [--flood-rate 200]
        [--quick] [--reps 3] [--mac-cost] [--sweep 0,200,1000,3000] [--no-soak]
        [--no-overhead] [--keep DIR] [--report-only]

1. The soak: sim_node, recorder_node and learner_node started directly (as `espo train`
   starts them: one 0600 run key for all three, wait_for_recorder) in a domain of this run's
   own; trpo_lag, so every update is exactly X transitions and the run ends by itself two
   updates after the fill. A rogue process sniffs the session, sim id and step index from
   the traffic and floods both the command and the transitions topic the whole run with
   forged messages (the right session and step, a random MAC, reward 1000). Once the learner
   has collected ``--transitions`` env transitions (vector steps x num_envs) the recorder's
   file size limit is set 1 MiB above its file (RLIMIT_FSIZE via prlimit: a later write
   fails, as on a full disk). The record is then repaired with `espo recover` and read back.
   Reported: messages the recorder took and wrote, the run's own answers and commands in the
   repaired record (by MAC under the run key) and the steps missing below the last one
   written (lost), forged ones recorded, rejected by the sim and by the learner, the rogue's
   reward in recorded own answers or in progress.csv (trained on).
2. The cost of signing: the same short run with key_file and without (validation of
   session, step, shapes and values runs in both), interleaved ``--reps`` times (no rogue,
   no recorder); env steps/s from progress.csv's Time/Rollout, signed / unsigned per pair.
   ``--mac-cost`` also times the HMAC work per vector step, which the machine's noise does
   not swamp.
3. ``--sweep``: a short signed run under each flood rate, to find where it stops making
   progress.

Each part keeps its own command, date and commit in bench/results/soak.json (a run of some
parts keeps the others' earlier figures); bench/results/soak.md is built from it.
"""

from __future__ import annotations

import os
import random
import sys

# Before anything imports rclpy: a domain of this run's own, nothing leaves the machine.
os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(1, 100)))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
os.environ["PYTHONUNBUFFERED"] = "1"

import argparse  # noqa: E402
import csv  # noqa: E402
import datetime as _dt  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import re  # noqa: E402
import resource  # noqa: E402
import signal  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "bench" / "results"
BIN = Path(sys.prefix) / "lib" / "espo_ros"
NS = "/espo"
FORGED_REWARD = 1000.0


# ----------------------------------------------------------------------------- rogue
def rogue_main(ns: str, num_envs: int, obs_dim: int, act_dim: int, rate: float) -> int:
    """Hidden mode: sniff the run in ``ns`` and flood both topics until SIGINT."""
    import secrets
    import threading

    import rclpy
    from espo_msgs.msg import CommandBatch, StepBatch

    from espo_ros.ros.qos import STEP_QOS

    rclpy.init()
    node = rclpy.create_node("soak_rogue")
    seen = {"session": 0, "step": 0, "sim_id": ""}

    def on_command(msg) -> None:
        if msg.mac and len(msg.actions) == num_envs * act_dim and msg.actions[0] != 1e3:
            seen["session"], seen["step"] = msg.session_id, max(seen["step"], msg.step_index)

    def on_answer(msg) -> None:
        if msg.mac and not seen["sim_id"] and msg.rewards[0] != FORGED_REWARD:
            seen["sim_id"] = msg.sim_id

    node.create_subscription(CommandBatch, f"{ns}/learner/command", on_command, STEP_QOS)
    node.create_subscription(StepBatch, f"{ns}/sim/transitions", on_answer, STEP_QOS)
    commands = node.create_publisher(CommandBatch, f"{ns}/learner/command", STEP_QOS)
    answers = node.create_publisher(StepBatch, f"{ns}/sim/transitions", STEP_QOS)
    spin = threading.Thread(target=rclpy.spin, args=(node,), daemon=True)
    spin.start()
    sent, began = 0, None
    try:
        while True:
            if not (seen["session"] and seen["sim_id"]):
                time.sleep(0.05)
                continue
            began = began or time.monotonic()
            step, mac = seen["step"], list(secrets.token_bytes(32))
            for k in range(3):  # the step in flight and the next two
                commands.publish(CommandBatch(
                    session_id=seen["session"], step_index=step + k, num_envs=num_envs,
                    act_dim=act_dim, actions=[1e3] * (num_envs * act_dim), mac=mac))
                answers.publish(StepBatch(
                    session_id=seen["session"], sim_id=seen["sim_id"], step_index=step + k,
                    num_envs=num_envs, obs_dim=obs_dim, observations=[0.0] * (num_envs * obs_dim),
                    rewards=[FORGED_REWARD] * num_envs, costs=[0.0] * num_envs,
                    terminated=[False] * num_envs, truncated=[False] * num_envs, mac=mac))
                sent += 2
            time.sleep(3.0 / rate)
    except KeyboardInterrupt:
        pass
    finally:
        took = time.monotonic() - began if began else 0.0
        print(f"rogue: forged messages sent: {sent} in {took:.1f} s", flush=True)
        rclpy.try_shutdown()
    return 0


# ------------------------------------------------------------------------- processes
class Proc:
    def __init__(self, name: str, cmd: list[str], log: Path):
        self.name, self.log = name, log
        self.file = open(log, "w")  # noqa: SIM115 - closed in stop()
        self.popen = subprocess.Popen(cmd, stdout=self.file, stderr=subprocess.STDOUT,
                                      start_new_session=True)

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def stop(self, timeout: float = 60) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(timeout=10)
        self.file.close()
        return self.popen.returncode


def node_cmd(name: str, *params: str) -> list[str]:
    cmd = [str(BIN / name), "--ros-args", "-r", f"__ns:={NS}"]
    for p in params:
        cmd += ["-p", p]
    return cmd


def learner_params(run_dir: Path, num_envs: int, steps: int, epochs: int,
                   key: Path | None, record: bool) -> list[str]:
    return [f"run_dir:={run_dir}", f"num_envs:={num_envs}", f"steps_per_epoch:={steps}",
            f"epochs:={epochs}", "algo:=trpo_lag", "critic_iters:=2", "torch_threads:=1",
            "checkpoint_every:=1000",
            f"wait_for_recorder:={'true' if record else 'false'}", "step_timeout:=30.0",
            *([f"key_file:={key}"] if key else [])]


def progress(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def achieved_rate(text: str) -> float | None:
    """Forged messages per second and topic the rogue really sent (a loaded machine may
    not reach the asked rate)."""
    found = re.findall(r"forged messages sent: (\d+) in ([0-9.]+) s", text)
    if not found or float(found[-1][1]) <= 0:
        return None
    return round(int(found[-1][0]) / 2 / float(found[-1][1]), 1)


PLAUSIBLE_STEP_REWARD = 10.0
"""A Hopper step earns its healthy reward 1 plus its forward speed, a few units at most: an
episode whose mean reward per step is above this had forged rewards (1000 a step) in it.
(EpRet alone is no sign: a trained Hopper earns over 1000 an episode legitimately.)"""


def reward_per_step(rows: list[dict[str, str]]) -> dict:
    per_step = [float(r["Metrics/EpRet"]) / float(r["Metrics/EpLen"]) for r in rows
                if float(r["Metrics/EpLen"]) > 0]
    return {"forged_reward_rows": sum(v > PLAUSIBLE_STEP_REWARD for v in per_step),
            "max_reward_per_step": round(max(per_step), 3) if per_step else None}


def number(pattern: str, text: str) -> int | None:
    found = re.findall(pattern, text)
    return int(found[-1]) if found else None


# ------------------------------------------------------------------------------ soak
def soak(work: Path, transitions: int, num_envs: int, flood_rate: float,
         timeout_s: float) -> dict:
    from espo_ros.protocol import write_key_file
    from espo_ros.record.reader import inspect

    key = write_key_file(work / "run.key")
    run_dir, record = work / "run", work / "soak.mcap"
    meta = work / "meta.json"
    meta.write_text(json.dumps({"task": "SafetyHopperVelocity-v1", "mode": "ros",
                                "note": "bench/soak.py"}))
    steps = 8000
    # trpo_lag collects exactly X a update (ESPO 0.6..1.5 X), so the run ends by itself two
    # updates after the fill and the learner prints its counters (a stopped one does not).
    epochs = -(-transitions // steps) + 2
    sim = Proc("sim", node_cmd("sim_node", f"num_envs:={num_envs}", f"key_file:={key}"),
               work / "sim.log")
    recorder = Proc("recorder", node_cmd("recorder_node", f"output:={record}",
                                         f"metadata_file:={meta}",
                                         f"sim_namespaces:=['{NS}']", f"key_file:={key}"),
                work / "recorder.log")
    rogue = Proc("rogue", [sys.executable, __file__, "--rogue", NS, str(num_envs), "11", "3",
                           str(flood_rate)], work / "rogue.log")
    learner = Proc("learner", node_cmd("learner_node", *learner_params(
        run_dir, num_envs, steps, epochs, key, True)), work / "learner.log")
    start = time.monotonic()
    filled_at = None
    timed_out = False
    try:
        while learner.popen.poll() is None:
            rows = progress(run_dir / "progress.csv")
            done = int(rows[-1]["TotalEnvSteps"]) if rows else 0
            if filled_at is None and done >= transitions and record.exists():
                size = record.stat().st_size
                resource.prlimit(recorder.popen.pid, resource.RLIMIT_FSIZE,
                                 (size + (1 << 20), size + (1 << 20)))
                filled_at = {"env_steps": done, "file_bytes": size, "t_s": time.monotonic()
                             - start}
                print(f"soak: {done} transitions collected: recorder limited to "
                      f"{size + (1 << 20)} bytes", flush=True)
            if time.monotonic() - start > timeout_s:
                print(f"soak: stopped after {timeout_s:.0f} s (--timeout)", flush=True)
                timed_out = True
                break
            time.sleep(1.0)
    finally:
        learner.stop()
        rogue.stop()
        recorder_code = recorder.stop(timeout=120)
        sim.stop()
    wall = time.monotonic() - start
    fixed = work / "soak-fixed.mcap"
    recover = subprocess.run([sys.executable, "-m", "espo_ros.cli", "recover", str(record),
                              "-o", str(fixed)], capture_output=True, text=True, timeout=600)
    counts = read_back(fixed if recover.returncode == 0 else record, key)
    rows = progress(run_dir / "progress.csv")
    learner_text, sim_text = learner.text(), sim.text()
    return {
        "transitions_target": transitions, "num_envs": num_envs, "wall_s": round(wall, 1),
        "epochs_done": len(rows), "epochs_planned": epochs, "timed_out": timed_out,
        "learner_exit": learner.popen.returncode, "flood_rate": flood_rate,
        "env_steps_trained": int(rows[-1]["TotalEnvSteps"]) if rows else 0,
        "disk_filled_at": filled_at, "recorder_exit": recorder_code,
        "recorder_error": "\n".join(line for line in recorder.text().splitlines()
                                    if "error" in line)[-600:],
        "recover_exit": recover.returncode, "recover_output": (recover.stdout
                                                               + recover.stderr)[-600:],
        "record_complete_before_recover": inspect(record).complete,
        "rogue_sent": number(r"forged messages sent: (\d+)", rogue.text()),
        "rogue_rate_per_topic": achieved_rate(rogue.text()),
        "sim_rejected": number(r"rejected messages: (\d+)", sim_text),
        "sim_answered_again": number(r"commands answered again: (\d+)", sim_text),
        "learner_rejected": number(r"answers rejected: (\d+)", learner_text),
        "learner_resent": number(r"commands sent again: (\d+)", learner_text),
        "learner_summary": next((line for line in learner_text.splitlines()
                                 if "answers rejected" in line), ""),
        **reward_per_step(rows),
        "recorder_messages": number(r"failed .*? after (\d+) messages", recorder.text()),
        **counts,
    }


def read_back(path: Path, key: Path) -> dict:
    """What the record holds: messages per topic; on the transitions and command topics the
    run's own (valid MAC under the run key) by step index and the foreign ones (the rogue's
    forgeries); and whether any own answer carries the rogue's reward."""
    from espo_msgs.msg import CommandBatch, StepBatch
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message

    from espo_ros.contract import COMMAND_BATCH_TYPE, STEP_BATCH_TYPE
    from espo_ros.protocol import COMMAND_SIGNED, STEP_SIGNED, Signer

    signer = Signer.from_key_file(key)
    checked = {f"{NS}/sim/transitions": ("answers", StepBatch, STEP_BATCH_TYPE, STEP_SIGNED),
               f"{NS}/learner/command": ("commands", CommandBatch, COMMAND_BATCH_TYPE,
                                         COMMAND_SIGNED)}
    per_topic: dict[str, int] = {}
    own: dict[str, set[int]] = {"answers": set(), "commands": set()}
    foreign = {"answers": 0, "commands": 0}
    forged_reward_in_own = 0
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            per_topic[channel.topic] = per_topic.get(channel.topic, 0) + 1
            if channel.topic not in checked:
                continue
            name, cls, type_name, names = checked[channel.topic]
            msg = deserialize_message(message.data, cls)
            if signer.verify(type_name, msg, names):
                own[name].add(msg.step_index)
                if name == "answers" and FORGED_REWARD in msg.rewards:
                    forged_reward_in_own += 1
            else:
                foreign[name] += 1
    out: dict = {"record_messages_per_topic": per_topic,
                 "record_own_answers_with_forged_reward": forged_reward_in_own}
    for name in ("answers", "commands"):
        last = max(own[name]) if own[name] else -1
        out[f"record_own_{name}"] = len(own[name])
        out[f"record_own_{name}_last_step"] = last
        out[f"record_own_{name}_missing_below_last"] = (last + 1) - len(own[name])
        out[f"record_foreign_{name}"] = foreign[name]
        out[f"record_own_{name}_gaps"] = gaps(own[name], last)
    return out


def gaps(steps: set[int], last: int, limit: int = 20) -> list[list[int]]:
    """The first missing step ranges [first, last] below ``last``."""
    out: list[list[int]] = []
    for k in range(last):
        if k not in steps:
            if out and out[-1][1] == k - 1:
                out[-1][1] = k
            elif len(out) < limit:
                out.append([k, k])
            else:
                break
    return out


def code_state() -> dict:
    """The commit measured and whether the product code had uncommitted edits (others edit
    this tree while the bench runs)."""
    import hashlib

    def git(*a: str) -> str:
        return subprocess.run(["git", *a], cwd=REPO, capture_output=True, text=True,
                              timeout=30).stdout.strip()
    paths = ["espo_ros", "sim_node", "learner_node", "recorder_node"]
    diff = git("diff", "HEAD", "--", *paths)
    return {"commit": git("rev-parse", "--short", "HEAD"),
            "uncommitted_files": git("diff", "--name-only", "HEAD", "--", *paths).split(),
            "uncommitted_diff_sha256": hashlib.sha256(diff.encode()).hexdigest()[:12]
            if diff else None}


# -------------------------------------------------------------------------- overhead
def overhead(work: Path, num_envs: int, steps: int, reps: int, epochs: int) -> dict:
    """env steps/s of the same short run signed and unsigned, interleaved."""
    from espo_ros.protocol import write_key_file

    key = write_key_file(work / "overhead.key")
    rates: dict[str, list[float]] = {"signed": [], "unsigned": []}
    for rep in range(reps):
        for mode in ("unsigned", "signed") if rep % 2 == 0 else ("signed", "unsigned"):
            use = key if mode == "signed" else None
            run_dir = work / f"{mode}{rep}"
            sim = Proc("sim", node_cmd("sim_node", f"num_envs:={num_envs}",
                                       *([f"key_file:={use}"] if use else [])),
                       work / f"{mode}{rep}-sim.log")
            learner = Proc("learner", node_cmd("learner_node", *learner_params(
                run_dir, num_envs, steps, epochs, use, False)), work / f"{mode}{rep}-learner.log")
            try:
                learner.popen.wait(timeout=900)
            finally:
                learner.stop()
                sim.stop()
            rows = progress(run_dir / "progress.csv")[1:]  # the first update warms up
            if not rows:
                raise RuntimeError(f"{mode} run {rep} failed: {learner.text()[-2000:]}")
            env_steps = sum(float(r["TotalEnvSteps"]) for r in rows[-1:]) - float(
                progress(run_dir / "progress.csv")[0]["TotalEnvSteps"])
            rollout = sum(float(r["Time/Rollout"]) for r in rows)
            rates[mode].append(env_steps / rollout)
            print(f"overhead: {mode} rep {rep}: {rates[mode][-1]:.0f} env steps/s", flush=True)
    ratios = [s / u for s, u in zip(rates["signed"], rates["unsigned"])]
    return {"num_envs": num_envs, "steps_per_epoch": steps, "reps": reps, "epochs": epochs,
            "env_steps_per_s": rates,
            "ratio_signed_over_unsigned": {
                "per_rep": [round(r, 4) for r in ratios],
                "median": round(statistics.median(ratios), 4),
                "min": round(min(ratios), 4), "max": round(max(ratios), 4)},
            "cost_percent_median": round(100 * (1 - statistics.median(ratios)), 2)}


# -------------------------------------------------------------------------- MAC cost
def mac_cost(num_envs: int, calls: int = 2000) -> dict:
    """Microseconds per vector step of the HMAC work signing adds (sign and verify the
    command, sign and verify the answer), on real messages of ``num_envs`` Hopper envs:
    a figure the machine's noise does not swamp, unlike the interleaved runs."""
    import secrets
    import timeit

    import numpy as np
    from rclpy.serialization import serialize_message

    from espo_ros.contract import COMMAND_BATCH_TYPE, STEP_BATCH_TYPE
    from espo_ros.envs.vector_env import VectorStep
    from espo_ros.protocol import COMMAND_SIGNED, STEP_SIGNED, Signer
    from espo_ros.record.metadata import sequence_key
    from espo_ros.ros.convert import check_answer, check_command, command_msg, step_to_msg

    signer, rng = Signer(secrets.token_bytes(32)), np.random.default_rng(0)
    step = VectorStep(observations=rng.normal(size=(num_envs, 11)),
                      rewards=rng.normal(size=num_envs), costs=np.zeros(num_envs),
                      terminated=np.zeros(num_envs, bool), truncated=np.zeros(num_envs, bool),
                      final_observations={}, clipped_actions=0)
    answer = step_to_msg(step, 5, "/espo/sim_node", 10, 77, signer)
    command = command_msg(rng.normal(size=(num_envs, 3)), 5, 10, 77, signer)
    cases = {
        "sign command": lambda: signer.mac(COMMAND_BATCH_TYPE, command, COMMAND_SIGNED),
        "verify command": lambda: signer.verify(COMMAND_BATCH_TYPE, command, COMMAND_SIGNED),
        "sign answer": lambda: signer.mac(STEP_BATCH_TYPE, answer, STEP_SIGNED),
        "verify answer": lambda: signer.verify(STEP_BATCH_TYPE, answer, STEP_SIGNED)}
    # Validation without the MAC (the unsigned run does it too): the sim's check of a
    # command and the learner's of an answer, from the bytes as they take them.
    spec = {"sim_id": answer.sim_id, "num_envs": num_envs, "obs_dim": 11}
    unsigned = Signer(None)
    answer_bytes, command_bytes = serialize_message(answer), serialize_message(command)
    checks = {
        "check command": lambda: (sequence_key(COMMAND_BATCH_TYPE, command_bytes),
                                  check_command(command, 5, num_envs, 3)),
        "check answer": lambda: (sequence_key(STEP_BATCH_TYPE, answer_bytes),
                                 check_answer(answer, spec, 77, 5, unsigned))}
    assert check_answer(answer, spec, 77, 5, signer) is None  # the timed path is the valid one
    assert check_command(command, 5, num_envs, 3) is None

    def best(fn) -> float:
        return round(min(timeit.repeat(fn, number=calls, repeat=5)) / calls * 1e6, 1)

    us = {name: best(fn) for name, fn in cases.items()}
    check_us = {name: best(fn) for name, fn in checks.items()}
    return {"num_envs": num_envs, "us_per_call_best_of_5": us,
            "us_per_vector_step": round(sum(us.values()), 1),
            "validation_us_per_call_best_of_5": check_us,
            "validation_us_per_vector_step": round(sum(check_us.values()), 1)}


# ----------------------------------------------------------------------------- sweep
def sweep(work: Path, num_envs: int, steps: int, epochs: int, rates: list[float],
          stall_s: float) -> list[dict]:
    """A short signed run (no recorder) under each flood rate: env steps/s, or where it
    stops making progress (no new update within ``stall_s``)."""
    from espo_ros.protocol import write_key_file

    key = write_key_file(work / "sweep.key")
    out = []
    for rate in rates:
        tag = f"sweep{rate:g}"
        run_dir = work / tag
        sim = Proc("sim", node_cmd("sim_node", f"num_envs:={num_envs}", f"key_file:={key}"),
                   work / f"{tag}-sim.log")
        rogue = (Proc("rogue", [sys.executable, __file__, "--rogue", NS, str(num_envs), "11",
                                "3", str(rate)], work / f"{tag}-rogue.log") if rate else None)
        learner = Proc("learner", node_cmd("learner_node", *learner_params(
            run_dir, num_envs, steps, epochs, key, False)), work / f"{tag}-learner.log")
        start = last = time.monotonic()
        seen, stalled = 0, False
        try:
            while learner.popen.poll() is None:
                rows = len(progress(run_dir / "progress.csv"))
                if rows > seen:
                    seen, last = rows, time.monotonic()
                if time.monotonic() - last > stall_s:
                    stalled = True
                    break
                time.sleep(1.0)
        finally:
            learner.stop()
            if rogue is not None:
                rogue.stop()
            sim.stop()
        rows = progress(run_dir / "progress.csv")
        rollout = sum(float(r["Time/Rollout"]) for r in rows)
        text = learner.text()
        entry = {"flood_rate": rate, "updates_done": len(rows), "updates_planned": epochs,
                 "stalled": stalled, "wall_s": round(time.monotonic() - start, 1),
                 "env_steps_per_s": round(len(rows) * steps / rollout, 1) if rollout else None,
                 "learner_exit": learner.popen.returncode,
                 "learner_error": next((line for line in text.splitlines()
                                        if "error" in line), ""),
                 "learner_rejected": number(r"answers rejected: (\d+)", text),
                 "learner_resent": number(r"commands sent again: (\d+)", text),
                 "sim_rejected": number(r"rejected messages: (\d+)", sim.text()),
                 "rogue_sent": number(r"forged messages sent: (\d+)", rogue.text())
                 if rogue else 0,
                 "rogue_rate_per_topic": achieved_rate(rogue.text()) if rogue else 0}
        out.append(entry)
        print(f"sweep: {entry}", flush=True)
    return out


# ---------------------------------------------------------------------------- output
def write_results(result: dict) -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "soak.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = ["# Soak: a signed, recorded run under a flood and a full disk", "",
             f"- machine: {result['machine']}", ""]

    def stamp(part: dict) -> list[str]:
        code = part["code"]
        return [f"- command: `{part['command']}`", f"- date: {part['date']}",
                f"- code: commit {code['commit']}" + (
                    f" plus uncommitted edits in {', '.join(code['uncommitted_files'])} "
                    f"(diff sha256 {code['uncommitted_diff_sha256']})"
                    if code["uncommitted_files"] else ""), ""]
    s = result.get("soak")
    if s:
        n, fill = s["num_envs"], s["disk_filled_at"] or {}
        topics = s["record_messages_per_topic"]
        lines += [
            "## Soak", "", *stamp(s),
            f"Flood: {s['flood_rate']:g} forged messages/s asked ("
            f"{s.get('rogue_rate_per_topic') or s['rogue_sent'] / 2 / s['wall_s']:.0f} sent) "
            "on each of the command and the transitions topic (right session, sim id and "
            "step, random MAC), from the first command to the end.", "",
            "| figure | value |", "|---|---:|",
            f"| target transitions (vector steps x {n} envs) | {s['transitions_target']} |",
            f"| updates done / planned; learner exit | {s['epochs_done']} / "
            f"{s['epochs_planned']}; {s['learner_exit']} |",
            f"| env transitions trained on | {s['env_steps_trained']} |",
            f"| wall time (s) | {s['wall_s']} |",
            f"| disk filled at (env transitions, file bytes) | {fill.get('env_steps')}, "
            f"{fill.get('file_bytes')} |",
            f"| recorder exit status; messages it had taken | {s['recorder_exit']}; "
            f"{s['recorder_messages']} |",
            f"| espo recover exit status | {s['recover_exit']} |",
            f"| messages in the repaired record, all topics | {sum(topics.values())} |",
            f"| run's own answers written (steps; x {n} = transitions) | "
            f"{s['record_own_answers']} ({s['record_own_answers'] * n}) |",
            f"| run's own answers missing below the last written (lost) | "
            f"{s['record_own_answers_missing_below_last']} |",
            f"| first gaps in the own answers (step ranges) | "
            f"{s['record_own_answers_gaps'][:8]} |",
            f"| run's own commands written / missing below the last | "
            f"{s['record_own_commands']} / {s['record_own_commands_missing_below_last']} |",
            f"| forged answers / commands received and written by the recorder | "
            f"{s['record_foreign_answers']} / {s['record_foreign_commands']} |",
            f"| forged messages sent by the rogue (commands + answers) | {s['rogue_sent']} |",
            f"| rejected by the sim | {s['sim_rejected']} |",
            f"| rejected by the learner | {s['learner_rejected']} |",
            f"| commands re-sent by the learner / answered again by the sim | "
            f"{s['learner_resent']} / {s['sim_answered_again']} |",
            f"| own answers in the record with the rogue's reward {FORGED_REWARD:g} | "
            f"{s['record_own_answers_with_forged_reward']} |",
            f"| progress.csv rows whose mean reward per step EpRet / EpLen is above "
            f"{PLAUSIBLE_STEP_REWARD:g} (the rogue's is {FORGED_REWARD:g}); the highest | "
            f"{s['forged_reward_rows']}; {s.get('max_reward_per_step')} |", "",
            f"Learner: `{s['learner_summary'].split(']: ')[-1]}`", "",
            f"Recorder: `{s['recorder_error'].strip()}`", "",
            f"espo recover: `{s['recover_output'].strip()}`", ""]
    o = result.get("overhead")
    if o:
        r = o["ratio_signed_over_unsigned"]
        lines += ["## Cost of signing and validation", "", *stamp(o),
                  f"N = {o['num_envs']}, steps_per_epoch {o['steps_per_epoch']}, "
                  f"{o['epochs']} updates "
                  f"(the first not counted), {o['reps']} interleaved pairs, no rogue, no "
                  "recorder; env steps/s from Time/Rollout.", "",
                  "| | env steps/s per rep |", "|---|---|",
                  *(f"| {mode} | {', '.join(f'{v:.0f}' for v in o['env_steps_per_s'][mode])} |"
                    for mode in ("unsigned", "signed")),
                  "", f"signed / unsigned: median **{r['median']}** (min {r['min']}, max "
                  f"{r['max']}; per pair {r['per_rep']}); cost {o['cost_percent_median']} % "
                  "(goal < 3 %)", ""]
    m = result.get("mac_cost")
    if m:
        lines += ["## HMAC work per vector step (microbenchmark)", "", *stamp(m),
                  f"N = {m['num_envs']}, best of 5: "
                  + ", ".join(f"{k} {v} us" for k, v in m["us_per_call_best_of_5"].items())
                  + f"; **{m['us_per_vector_step']} us per vector step** in all (the sim "
                  "and the learner each pay half, on their own cores).", ""]
        v = m.get("validation_us_per_call_best_of_5")
        if v:
            lines += ["Validation without the MAC (session and step read from the bytes, "
                      "shapes, lengths, finite values; done signed or not): "
                      + ", ".join(f"{k} {val} us" for k, val in v.items())
                      + f"; {m['validation_us_per_vector_step']} us per vector step.", ""]
        if o:
            step_us = 1e6 * o["num_envs"] / statistics.median(o["env_steps_per_s"]["unsigned"])
            both = m["us_per_vector_step"] + m.get("validation_us_per_vector_step", 0)
            lines += [f"Against the median unsigned vector step above ({step_us:.0f} us): "
                      f"signing {100 * m['us_per_vector_step'] / step_us:.2f} %, signing and "
                      f"validation {100 * both / step_us:.2f} %.", ""]
    sw = result.get("sweep")
    if sw:
        w = sw["runs"]
        lines += ["## Flood-rate sweep", "", *stamp(sw),
                  "A signed run, no recorder, under each flood rate (messages/s per topic); "
                  "stalled = no new update within the --stall limit.", "",
                  "| flood rate asked (sent) | updates done / planned | stalled | env steps/s "
                  "| rejected by sim / learner | re-sent | learner exit |",
                  "|---:|---|---|---:|---|---:|---|",
                  *(f"| {e['flood_rate']:g} ({e['rogue_rate_per_topic']}) | "
                    f"{e['updates_done']} / {e['updates_planned']} | "
                    f"{e['stalled']} | {e['env_steps_per_s']} | {e['sim_rejected']} / "
                    f"{e['learner_rejected']} | {e['learner_resent']} | {e['learner_exit']} |"
                    for e in w), ""]
    (RESULTS / "soak.md").write_text("\n".join(lines))
    print("\n".join(lines))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transitions", type=int, default=1_000_000)
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--flood-rate", type=float, default=200.0,
                        help="forged messages per second on each topic")
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--timeout", type=float, default=3600.0,
                        help="seconds after which the soak's learner is stopped")
    parser.add_argument("--overhead-steps", type=int, default=8000)
    parser.add_argument("--overhead-epochs", type=int, default=3,
                        help="updates per overhead run (the first is not counted)")
    parser.add_argument("--quick", action="store_true", help="a smoke run: 20000 "
                        "transitions, 2 reps of a small overhead run")
    parser.add_argument("--sweep", default="",
                        help="comma-separated flood rates for the progress sweep (0: none)")
    parser.add_argument("--sweep-epochs", type=int, default=3)
    parser.add_argument("--sweep-steps", type=int, default=4000)
    parser.add_argument("--stall", type=float, default=120.0,
                        help="seconds without a new update that count as no progress")
    parser.add_argument("--report-only", action="store_true",
                        help="rebuild soak.md from bench/results/soak.json")
    parser.add_argument("--keep", default="", help="work folder to keep (logs, records)")
    parser.add_argument("--mac-cost", action="store_true",
                        help="also time the HMAC work per vector step (microbenchmark)")
    parser.add_argument("--no-soak", action="store_true")
    parser.add_argument("--no-overhead", action="store_true")
    parser.add_argument("--rogue", nargs=5, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.rogue:
        ns, n, d, a, rate = args.rogue
        return rogue_main(ns, int(n), int(d), int(a), float(rate))
    if args.report_only:
        write_results(json.loads((RESULTS / "soak.json").read_text()))
        return 0
    if args.quick:
        args.transitions, args.reps, args.overhead_steps = 20_000, 2, 2000
    result = {"command": " ".join([".venv/bin/python", "bench/soak.py", *sys.argv[1:]]),
              "code": code_state(),
              "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
              "machine": f"nproc={os.cpu_count()}, {platform.platform()}, python "
                         f"{platform.python_version()}, ROS_DOMAIN_ID="
                         f"{os.environ['ROS_DOMAIN_ID']} (localhost discovery)"}
    # Each part keeps its own command, date and code; a run of some parts keeps the others'
    # earlier figures in the results file (the parts take long on this machine).
    stamp = {key: result.pop(key) for key in ("command", "date", "code")}
    previous = RESULTS / "soak.json"
    if previous.exists() and not args.quick:
        result.update({k: v for k, v in json.loads(previous.read_text()).items()
                       if k in ("soak", "overhead", "sweep", "mac_cost")})
    with tempfile.TemporaryDirectory(prefix="espo-soak-") as tmp:
        work = Path(args.keep) if args.keep else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        if not args.no_soak:
            result["soak"] = {**stamp, **soak(work, args.transitions, args.num_envs,
                                              args.flood_rate, args.timeout)}
        if not args.no_overhead:
            result["overhead"] = {**stamp, **overhead(work, args.num_envs, args.overhead_steps,
                                                      args.reps, args.overhead_epochs)}
        if args.mac_cost:
            result["mac_cost"] = {**stamp, **mac_cost(args.num_envs)}
        if args.sweep:
            result["sweep"] = {**stamp, "runs": sweep(
                work, args.num_envs, args.sweep_steps, args.sweep_epochs,
                [float(r) for r in args.sweep.split(",")], args.stall)}
    write_results(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
