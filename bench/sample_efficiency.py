"""Sample efficiency of ESPO against its baselines, the paper's Tables 1-3 at a 2-core scale.

    .venv/bin/python bench/sample_efficiency.py                 # full benchmark (resumes)
    .venv/bin/python bench/sample_efficiency.py --quick         # smoke test, tiny budget
    .venv/bin/python bench/sample_efficiency.py --report-only   # rebuild the report

Trains every (task, algo, seed) with ``espo train --inprocess ... --out OUT/runs/NAME``, so each
run is recorded to ``OUT/runs/NAME/NAME_0.mcap`` like every run, at most ``--jobs``
processes at once.
A run whose .mcap is already complete is skipped (an interrupted benchmark resumes; an
unfinished .mcap is removed and its run restarted). The report is built only from the MCAP
records (``espo_ros.record.report_data.load_run``): ``OUT/README.md``, ``OUT/results.json``
and one PNG per task (``OUT/<task>.png``). Each finished run's update rows are also kept in
``OUT/digests/NAME.json`` (bench/run_digest.py), committed with the report, so a machine
without the records (they stay out of git) neither trains that run again nor reports
without it.

Scaling. The paper runs 500 epochs of X = 16000 (Safety-MuJoCo) or 20000 (velocity) samples.
Here X and the number of epochs are smaller (defaults 2000 and 60), zeta+, zeta-, h+, h- and b
are exactly the presets' (config/<task>.yaml), and ``safety_start_epoch`` is the preset's
scaled by epochs / 500 (Reacher: 40/500 of the epochs, rounded to nearest). The number of
envs is set per task (``NUM_ENVS``; ``--num-envs TASK=N`` overrides) so that every update
finishes at least one episode: SafetyReacher-v4 uses 1 env (its episodes always last 1000
steps and an ESPO update can be X(1+zeta-) = 1400 samples), SafetyHopperVelocity-v1 8. Run
names carry the env count when it is not 8 (``...-s0-e1``). The report states the scaling it
used.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import csv
import datetime as _dt
import heapq
import json
import math
import os
import platform
import shlex
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from safetensors import safe_open

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))  # run_digest, also when loaded by path (tests)

from run_digest import (  # noqa: E402  (bench/)
    EPOCH,
    carried,
    carried_checkpoint,
    digest_path,
    drop_carried,
    read_digest,
    records_of,
    with_prefix,
    write_digest,
)

from espo_ros.config import build_config, parse_set_options  # noqa: E402
from espo_ros.record.bag import bag_file_name, bag_files  # noqa: E402
from espo_ros.record.metadata import cpu_model  # noqa: E402
from espo_ros.record.reader import inspect as inspect_mcap  # noqa: E402
from espo_ros.record.report_data import RunData, load_run, summary  # noqa: E402
from espo_ros.record.run_parts import load_run_parts  # noqa: E402

DEFAULT_OUT = REPO / "bench" / "results" / "sample_efficiency"
TASKS = ("SafetyReacher-v4", "SafetyHopperVelocity-v1")
ALGOS = ("espo", "pcrpo", "crpo", "trpo_lag", "ppo_lag")
SEEDS = (0, 1, 2)
# Envs per task. Every update must finish at least one episode, or its mode is decided on
# the stale last-100-episode window. SafetyReacher-v4 episodes always last 1000 steps (no
# early termination) and an ESPO update can be as small as X(1+zeta-) = 2000 x 0.7 = 1400
# samples: with N envs that is 1400/N steps per env, >= 1000 only for N = 1 (N = 2 gives 700,
# and 8 envs 175-275, so an episode ended only every 4-6 updates). Episodes carry over between
# updates, so any 1400 consecutive steps of one env contain at least one episode end.
# SafetyHopperVelocity-v1 episodes terminate early (falls) and finish every update with 8.
# The navigation tasks' episodes always last 1000 steps; their presets' 4 envs give every env
# X(1+zeta-)/4 >= 1000 steps per update for X >= 6667 (the preset's X = 20000: 3000 to 5500).
NUM_ENVS = {"SafetyReacher-v4": 1, "SafetyHopperVelocity-v1": 8, "SafetyPointGoal1-v0": 4,
            "SafetyCarGoal1-v0": 4}
DEFAULT_NUM_ENVS = 8  # tasks not in the table; also the env count whose run names carry no suffix
NUM_ENVS_WHY = {
    "SafetyReacher-v4": "episodes always last 1000 steps and an ESPO update can be as small as "
                        "X(1+zeta-) samples; 1 env makes that one run of >= 1000 steps, so every "
                        "update finishes an episode",
    "SafetyHopperVelocity-v1": "episodes usually terminate early (the hopper falls), so with "
                               "8 envs nearly every update finishes several episodes; an update "
                               "can finish none once a policy keeps the hopper up for longer "
                               "than an env's 150-275 steps per update",
    "SafetyPointGoal1-v0": "episodes always last 1000 steps; the preset's 4 envs give every "
                           "env X(1+zeta-)/4 >= 1000 steps per update when X >= 6667",
    "SafetyCarGoal1-v0": "as SafetyPointGoal1-v0",
}
PAPER_EPOCHS = 500
# The policy step's modes (ESPO/Mode): the trainer's four, and PCPO's projection step.
STEP_MODES = ("reward", "soft", "cost", "lagrangian", "projection")
ALGO_ORDER = ("espo", "pcrpo", "crpo", "pcpo", "cup", "trpo_lag", "ppo_lag")
ALGO_NAMES = {"espo": "ESPO", "pcrpo": "PCRPO", "crpo": "CRPO", "pcpo": "PCPO", "cup": "CUP",
              "trpo_lag": "TRPO-Lagrangian", "ppo_lag": "PPO-Lagrangian"}
TARGET_FRACTIONS = (0.5, 0.8)
SMOOTH = 3  # trailing updates averaged for the samples-to-target test
# The headline uses the trainer's own final values when at most this share of a task's updates
# finished no episode (their values are then the current policy's); otherwise the fresh ones.
STALE_SHARE_MAX = 0.05

# The paper's figures (shared/docs/espo-algorithm.md, "What the paper reports").
PAPER = {
    "SafetyReacher-v4": {"espo_samples": 5.7e6, "baseline_samples": 8.0e6, "saving_pct": 28.75},
    "SafetyHopperVelocity-v1": {"espo_samples": 7.3e6, "baseline_samples": 10.0e6,
                                "saving_pct": 27.0},
}
# The rebuttal's Table 1 (as issue 13 quotes it): samples to reach an EpRet
# target with EpCost within the limit 15. None = not reached within the rebuttal's budget
# (given as "over 4M").
PAPER_TARGETS = {
    "SafetyPointGoal1-v0": {"target": 3.7, "samples": {"espo": 0.7e6, "cup": 1.1e6,
                                                       "pcpo": 1.7e6, "ppo_lag": None}},
    "SafetyCarGoal1-v0": {"target": 6.6, "samples": {"espo": 1.9e6, "cup": None,
                                                     "pcpo": 2.3e6, "ppo_lag": 2.4e6}},
}
PAPER_TARGETS_BEYOND = "over 4M"
# Baselines built on a trust-region (natural-gradient) step like ESPO's own, whose wall time
# the paper compares with ESPO's.
TRUST_REGION = ("pcrpo", "crpo", "trpo_lag", "pcpo")
PAPER_TIME = "training time 21-38% less than the baselines (HumanoidStandup 76.5% of CRPO's " \
             "and 74% of PCRPO's; Walker2d 58 min vs CRPO 71 min)"
PAPER_MIX = "HumanoidStandup: ESPO 298 reward / 199 both (soft) / 3 cost updates; " \
            "CRPO 178 reward / 0 / 322 cost"


# --------------------------------------------------------------------------- runs
def scaled_safety_start(task: str, epochs: int) -> tuple[int, int, int]:
    """(scaled safety_start_epoch, preset value, preset epochs)."""
    preset = build_config(task)
    start = int(math.floor(preset.safety_start_epoch * epochs / preset.epochs + 0.5))
    return start, preset.safety_start_epoch, preset.epochs


def espo_executable() -> list[str]:
    for cand in (Path(sys.executable).parent / "espo", REPO / ".venv" / "bin" / "espo"):
        if cand.exists():
            return [str(cand)]
    found = shutil.which("espo")
    if found:
        return [found]
    return [sys.executable, "-m", "espo_ros.cli"]


def run_name(task: str, algo: str, seed: int, num_envs: int = DEFAULT_NUM_ENVS) -> str:
    """Runs with the historical 8 envs keep their names; any other env count is in the name
    (``...-e1``), so a run with another env count is never silently reused."""
    suffix = "" if num_envs == DEFAULT_NUM_ENVS else f"-e{num_envs}"
    return f"{task}-{algo}-s{seed}{suffix}"


# The settings train_command gives every run; a campaign's own --set items are the others.
BENCH_SETTINGS = ("safety_start_epoch", "checkpoint_every")


def train_command(task: str, algo: str, seed: int, epochs: int, steps: int,
                  run_dir: Path, num_envs: int = DEFAULT_NUM_ENVS,
                  settings: tuple[str, ...] = ()) -> list[str]:
    """``settings``: --set KEY=VALUE items for every run (an ablation: its own --out)."""
    start, _, _ = scaled_safety_start(task, epochs)
    return [*espo_executable(), "train", "--inprocess", "--task", task, "--algo", algo,
            "--seed", str(seed), "--epochs", str(epochs), "--steps-per-epoch", str(steps),
            "--num-envs", str(num_envs), "--set", f"safety_start_epoch={start}",
            # A checkpoint after every update: --continue loses at most the one in progress.
            "--set", "checkpoint_every=1",
            *(arg for item in settings for arg in ("--set", item)), "--out", str(run_dir)]


def record_path(runs_dir: Path, name: str) -> Path:
    """NAME/NAME_0.mcap (the run folder is a rosbag2 bag), or an earlier benchmark's
    NAME.mcap beside it when only that exists."""
    new, old = runs_dir / name / f"{name}_0.mcap", runs_dir / f"{name}.mcap"
    return old if old.exists() and not new.exists() else new


def mcap_state(path: Path) -> str:
    """'missing', 'complete' or 'partial'."""
    if not path.exists():
        return "missing"
    try:
        return "complete" if inspect_mcap(path).complete else "partial"
    except Exception:  # noqa: BLE001
        return "partial"


def checkpoint_epoch(run_dir: Path) -> int | None:
    """Updates done at the run's checkpoint (progress.csv's rows up to it), or None."""
    ckpt = run_dir / "checkpoint.safetensors"
    if not ckpt.exists():
        return None
    try:
        with safe_open(str(ckpt), "np") as f:  # the metadata only, no tensors
            return int(f.metadata()["epoch"])
    except Exception:  # noqa: BLE001  (not a readable checkpoint: the run restarts)
        return None


def run_state(runs_dir: Path, name: str, epochs: int) -> str:
    """'missing', 'complete' (its newest record finished with all ``epochs`` updates),
    'digest' (no record here, but a digest of a finished run: OUT/digests/NAME.json),
    'resumable' (unfinished, with a checkpoint to continue from), 'carried' (no run folder
    here, but OUT/digests carries the unfinished run and its checkpoint) or 'partial'."""
    run_dir = runs_dir / name
    parts = bag_files(run_dir) if run_dir.is_dir() else []
    if not parts:
        state = mcap_state(record_path(runs_dir, name))  # an earlier benchmark's NAME.mcap
        if state == "missing" and digest_path(runs_dir.parent, name).exists():
            return "digest"
        if state == "missing" and carried(runs_dir.parent, name):
            return "carried"
        if state == "complete" or not run_dir.is_dir():
            return state
    elif mcap_state(parts[-1]) == "complete" and _last_epoch(parts[-1]) == epochs - 1:
        return "complete"  # (a run stopped by a signal finishes its record early)
    done = checkpoint_epoch(run_dir)
    return "resumable" if done is not None and done < epochs else "partial"


def load_digest(out: Path, name: str, unfinished: bool = False
                ) -> tuple[RunData, dict[str, Any]]:
    """The run NAME from OUT's digest (of the carried unfinished run), or exit with what is
    wrong with that file."""
    try:
        return read_digest(digest_path(out, name, unfinished))
    except ValueError as e:
        raise SystemExit(f"{e}; remove it to train the run again") from None


def load_folder(runs_dir: Path, name: str) -> tuple[RunData, list[dict[str, Any]]]:
    """The run of folder NAME over all its records, after the rows carried to this machine
    when it was resumed from a carried checkpoint; and the carried records' entries."""
    run = load_run_parts(runs_dir / name)[0]
    out = runs_dir.parent
    if not digest_path(out, name, True).exists():
        return run, []
    joined = with_prefix(run, load_digest(out, name, True)[0])
    return joined, (records_of(digest_path(out, name, True)) if joined is not run else [])


def _restore_carried(runs_dir: Path, name: str) -> None:
    """The run folder of a carried run: its checkpoint and config, as it was left."""
    run_dir = runs_dir / name
    _, cfg = load_digest(runs_dir.parent, name, True)
    run_dir.mkdir(parents=True)
    shutil.copyfile(carried_checkpoint(runs_dir.parent, name), run_dir / "checkpoint.safetensors")
    (run_dir / "config.json").write_text(json.dumps(cfg, indent=2))


def _last_epoch(mcap: Path) -> int:
    rows = load_run(mcap).rows
    return int(rows[-1]["Train/Epoch"]) if rows else -1


_print_lock = threading.Lock()


def say(text: str) -> None:
    with _print_lock:
        print(text, flush=True)


def run_one(cmd: list[str], run_dir: Path, mcap: Path, log: Path) -> tuple[int, float]:
    t0 = time.perf_counter()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with log.open("w") as f:
        f.write("$ " + shlex.join(cmd) + "\n")
        f.flush()
        rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=REPO, env=env).returncode
    return rc, time.perf_counter() - t0


Job = tuple[str, list[str], Path, Path, Path]  # name, command, run folder, .mcap, log


def _check_complete(mcap: Path, args: argparse.Namespace, n_envs: int,
                    meta: dict[str, str] | None = None) -> None:
    """A complete record (or digest: ``meta``) is reused only when it was trained with this
    budget and env count."""
    if meta is None:
        meta = inspect_mcap(mcap).metadata.get("espo_run", {})
    if (meta.get("epochs") != str(args.epochs)
            or meta.get("steps_per_epoch") != str(args.steps_per_epoch)
            or meta.get("num_envs") != str(n_envs)):
        raise SystemExit(
            f"{mcap} exists with epochs={meta.get('epochs')} steps_per_epoch="
            f"{meta.get('steps_per_epoch')} num_envs={meta.get('num_envs')}, "
            f"not {args.epochs}/{args.steps_per_epoch}/{n_envs}: use another "
            "--out or remove it")


def _check_settings(run_dir: Path, args: argparse.Namespace,
                    cfg: dict[str, Any] | None = None) -> None:
    """A run is reused or continued only when its settings (config.json, or a digest's
    ``cfg``) are this campaign's --set ones."""
    cfg_path = run_dir / "config.json"
    if cfg is None:
        if not cfg_path.exists():
            return
        cfg = json.loads(cfg_path.read_text())
    if not args.set:
        return
    for key, value in parse_set_options(args.set).items():
        if cfg.get(key) != value:
            raise SystemExit(f"{run_dir} was trained with {key}={cfg.get(key)!r}, not "
                             f"{value!r} (--set): use another --out or remove it")


def _check_resumable(run_dir: Path, args: argparse.Namespace, n_envs: int) -> None:
    """An unfinished run is continued only when it was started with this budget."""
    cfg = json.loads((run_dir / "config.json").read_text())
    if (cfg.get("epochs"), cfg.get("steps_per_epoch"), cfg.get("num_envs")) != (
            args.epochs, args.steps_per_epoch, n_envs):
        raise SystemExit(
            f"{run_dir} was started with epochs={cfg.get('epochs')} steps_per_epoch="
            f"{cfg.get('steps_per_epoch')} num_envs={cfg.get('num_envs')}, not "
            f"{args.epochs}/{args.steps_per_epoch}/{n_envs}: use another --out or remove it")


def _job(args: argparse.Namespace, runs_dir: Path, task: str, algo: str,
         seed: int) -> Job | None:
    """The run to do for (task, algo, seed), or None when its record is complete already.
    With --continue an interrupted run resumes from its checkpoint into the folder's next
    record; otherwise an unfinished record and a stale run folder are removed."""
    n_envs = args.num_envs[task]
    name = run_name(task, algo, seed, n_envs)
    run_dir, mcap = runs_dir / name, record_path(runs_dir, name)
    state = run_state(runs_dir, name, args.epochs)
    if state == "digest":
        digest = digest_path(runs_dir.parent, name)
        run, cfg = load_digest(runs_dir.parent, name)
        _check_settings(digest, args, cfg)
        _check_complete(digest, args, n_envs, run.meta)
        say(f"skip {name}: its records are not here; {digest.relative_to(runs_dir.parent)} "
            f"holds its {len(run.rows)} updates")
        return None
    if state == "carried" and args.continue_:
        _restore_carried(runs_dir, name)
        state = "resumable"
        say(f"{name}: its run folder is restored from the carried checkpoint in "
            f"{carried_checkpoint(runs_dir.parent, name).relative_to(runs_dir.parent)}")
    if state in ("complete", "resumable") and run_dir.is_dir():
        _check_settings(run_dir, args)
    if state == "complete":
        parts = bag_files(run_dir) if run_dir.is_dir() else []
        _check_complete(parts[-1] if parts else mcap, args, n_envs)
        say(f"skip {name}: {(parts[-1] if parts else mcap).name} exists")
        return None
    if state == "resumable" and args.continue_:
        _check_resumable(run_dir, args, n_envs)
        k = len(bag_files(run_dir))
        say(f"continue {name} from its checkpoint of update {checkpoint_epoch(run_dir)} "
            f"into {bag_file_name(run_dir, k)}")
        cmd = [*espo_executable(), "train", "--inprocess", "--resume", str(run_dir)]
        return name, cmd, run_dir, run_dir / bag_file_name(run_dir, k), \
            runs_dir / f"{name}-{k}.log"
    if state == "resumable":
        say(f"restart {name}: unfinished; its checkpoint of update "
            f"{checkpoint_epoch(run_dir)} is discarded (--continue resumes from it)")
    elif state == "partial":
        say(f"restart {name}: {mcap.name} is unfinished (interrupted run)")
    elif state == "carried":
        say(f"restart {name}: its carried checkpoint is discarded (--continue resumes from it)")
    drop_carried(runs_dir.parent, name)
    if mcap.exists() and mcap.parent == runs_dir:
        mcap.unlink()  # an earlier benchmark's unfinished NAME.mcap
    if run_dir.exists():
        shutil.rmtree(run_dir)
    mcap = run_dir / f"{name}_0.mcap"  # where the new run records
    cmd = train_command(task, algo, seed, args.epochs, args.steps_per_epoch, run_dir, n_envs,
                        tuple(args.set))
    return name, cmd, run_dir, mcap, runs_dir / f"{name}.log"


def _progress_rows(run_dir: Path) -> list[dict[str, str]]:
    """progress.csv's rows (the trainer rewrites it after each update, resumed runs too)."""
    try:
        with (run_dir / "progress.csv").open(newline="") as f:
            return list(csv.DictReader(f))
    except OSError:
        return []


def _age(path: Path) -> str:
    """How long ago the file changed (a run in progress rewrites progress.csv each update)."""
    try:
        return f"{(time.time() - path.stat().st_mtime) / 60:.0f} min ago"
    except OSError:
        return "-"


def _status_rows(runs_dir: Path, name: str, state: str) -> list[dict[str, Any]]:
    """The run's updates so far: progress.csv's, after any carried rows before them."""
    out = runs_dir.parent
    if state == "digest":
        return load_digest(out, name)[0].rows
    done: list[dict[str, Any]] = _progress_rows(runs_dir / name) if state != "missing" else []
    if digest_path(out, name, True).exists():
        first = int(done[0][EPOCH]) if done else math.inf
        if first > 0:
            done = [r for r in load_digest(out, name, True)[0].rows if r[EPOCH] < first] + done
    return done


def show_status(args: argparse.Namespace, runs_dir: Path) -> None:
    """One line per requested run: state, updates and env steps done, training time, ETA
    (the remaining updates at the run's mean time per update so far)."""
    header = ["run", "state", "updates", "env steps", "training time", "last update", "ETA"]
    rows, left = [], {}
    for task in args.tasks:
        for algo in args.algos:
            for seed in args.seeds:
                name = run_name(task, algo, seed, args.num_envs[task])
                state = run_state(runs_dir, name, args.epochs)
                done = _status_rows(runs_dir, name, state)
                n = len(done)
                # Summed per update: a resumed run's Time/Total restarts in its new part.
                spent = sum(float(r["Time/Epoch"]) for r in done)
                per = float(np.mean([float(r["Time/Epoch"]) for r in done])) if done \
                    else math.nan
                eta = 0.0 if state in ("complete", "digest") else (args.epochs - n) * per
                left[name] = eta
                rows.append([name, state, f"{n}/{args.epochs}",
                             f"{int(done[-1]['TotalEnvSteps']):,}" if done else "0",
                             f"{spent / 60:.1f} min", _age(runs_dir / name / "progress.csv"),
                             "-" if state in ("complete", "digest") else
                             (f"{eta / 60:.0f} min" if math.isfinite(eta) else "unknown")])
    say(table(header, rows).rstrip())
    # In the order the benchmark queues them: the slots finish when the last run does.
    known = [left[run_name(task, algo, seed, args.num_envs[task])]
             for task, algo, seed in queue_order(args)]
    known = [e for e in known if math.isfinite(e)]
    say(f"remaining: {sum(known) / 60:.0f} min of training"
        f"{' (runs not started: unknown)' if len(known) < len(left) else ''}, "
        f"{makespan(known, args.jobs) / 60:.0f} min at {args.jobs} at a time")


def makespan(durations: list[float], workers: int) -> float:
    """When the last of ``durations`` ends if each, in order, starts on the first free of
    ``workers`` slots (as _run_jobs' pool takes them)."""
    free = [0.0] * max(1, workers)
    for d in durations:
        heapq.heappush(free, heapq.heappop(free) + d)
    return max(free)


def _run_jobs(jobs: list[Job], n_parallel: int) -> list[str]:
    """Runs the jobs, at most n_parallel at once; the names of those that failed."""
    say(f"{len(jobs)} run(s) to do, {n_parallel} at a time")
    t0 = time.perf_counter()
    failures = []
    with cf.ThreadPoolExecutor(max_workers=n_parallel) as pool:
        futures = {}
        for name, cmd, run_dir, mcap, log in jobs:
            futures[pool.submit(run_one, cmd, run_dir, mcap, log)] = (name, mcap, log)
        for i, fut in enumerate(cf.as_completed(futures), 1):
            name, mcap, log = futures[fut]
            rc, wall = fut.result()
            ok = rc == 0 and mcap_state(mcap) == "complete"
            if not ok:
                failures.append(name)
            say(f"[{i}/{len(jobs)}] {name}: {'ok' if ok else f'FAILED rc={rc}, see {log}'} "
                f"({wall:.0f}s; elapsed {time.perf_counter() - t0:.0f}s)")
    return failures


def queue_order(args: argparse.Namespace) -> list[tuple[str, str, int]]:
    """(task, algo, seed) in the order the benchmark runs them. Seed by seed, so that a
    campaign stopped part-way has every algorithm on its first seeds rather than every seed
    of its first algorithms; within a seed the longest first (PPO's 40 passes make ppo_lag
    the slowest), so the two slots finish close."""
    return [(task, algo, seed) for seed in args.seeds for task in args.tasks
            for algo in sorted(args.algos, key=lambda a: 0 if a == "ppo_lag" else 1)]


def run_benchmark(args: argparse.Namespace, runs_dir: Path) -> None:
    runs_dir.mkdir(parents=True, exist_ok=True)
    jobs = [job for task, algo, seed in queue_order(args)
            if (job := _job(args, runs_dir, task, algo, seed)) is not None]
    if not jobs:
        return
    failures = _run_jobs(jobs, args.jobs)
    if failures:
        raise SystemExit(f"{len(failures)} run(s) failed: {', '.join(failures)}")


# --------------------------------------------------------------------------- analysis
def trailing_mean(values: np.ndarray, k: int) -> np.ndarray:
    out = np.full(values.shape, np.nan)
    for i in range(values.size):
        window = values[max(0, i - k + 1):i + 1]
        window = window[np.isfinite(window)]
        if window.size:
            out[i] = window.mean()
    return out


def fresh(run: RunData) -> np.ndarray:
    """Updates whose EpRet/EpCost come from episodes finished in that update (the trainer
    reports the window of the last 100 finished episodes when an update finishes none)."""
    return run.column("Metrics/EpisodesFinished") > 0


def fresh_final(run: RunData, key: str, keep: np.ndarray | None = None) -> float:
    """Mean of ``key`` over the last 10% (at least 2) of the fresh updates (within ``keep``)."""
    mask = fresh(run) if keep is None else fresh(run) & keep
    values = run.column(key)[mask]
    values = values[np.isfinite(values)]
    if not values.size:
        return math.nan
    return float(values[-max(2, math.ceil(0.1 * values.size)):].mean())


def target_hit(run: RunData, target: float, limit: float) -> tuple[int, float] | None:
    """(TotalEnvSteps, Time/Total) at the first fresh update at which the mean of the last
    SMOOTH fresh updates' EpRet is >= target and of their EpCost <= limit; None when never."""
    mask = fresh(run)
    ret = trailing_mean(run.column("Metrics/EpRet")[mask], SMOOTH)
    cost = trailing_mean(run.column("Metrics/EpCost")[mask], SMOOTH)
    ok = np.isfinite(ret) & np.isfinite(cost) & (ret >= target) & (cost <= limit)
    idx = np.flatnonzero(ok)
    if not idx.size:
        return None
    return (int(run.column("TotalEnvSteps")[mask][idx[0]]),
            float(run.column("Time/Total")[mask][idx[0]]))


def samples_to_target(run: RunData, target: float, limit: float) -> int | None:
    hit = target_hit(run, target, limit)
    return None if hit is None else hit[0]


def time_per_sample(run: RunData) -> dict[str, float]:
    """Where a run's training time went, per sample: the rollout's seconds per env step and
    the update's seconds per sample of its batch, over all updates and over ESPO's topped-up
    and other updates apart (a top-up computes both directions twice: once on the first
    batch to decide, once on the whole batch)."""
    steps = np.diff(run.column("TotalEnvSteps"), prepend=0.0)
    rollout, update = run.column("Time/Rollout"), run.column("Time/Update")
    topped = np.asarray([bool(row.get("ESPO/ToppedUp")) for row in run.rows])

    def per_sample(seconds: np.ndarray, mask: np.ndarray) -> float:
        n = float(steps[mask].sum())
        return float(seconds[mask].sum()) / n if n else math.nan

    every = np.ones(steps.shape, dtype=bool)
    return {"rollout_s_per_step": per_sample(rollout, every),
            "update_s_per_sample": per_sample(update, every),
            "update_s_per_sample_topped_up": per_sample(update, topped),
            "update_s_per_sample_not_topped_up": per_sample(update, ~topped)}


def first_finite(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite[0]) if finite.size else math.nan


def ms(values: list[float]) -> tuple[float, float]:
    arr = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if not arr.size:
        return math.nan, math.nan
    return float(arr.mean()), float(arr.std())


def _group_runs(runs: list[RunData]) -> dict[str, dict[str, list[RunData]]]:
    """task -> algo -> runs, each list in seed order."""
    by_task: dict[str, dict[str, list[RunData]]] = {}
    for run in runs:
        by_task.setdefault(run.task, {}).setdefault(run.algo, []).append(run)
    for algos in by_task.values():
        for members in algos.values():
            members.sort(key=lambda r: int(r.seed) if r.seed.isdigit() else 0)
    return by_task


def _algo_stats(algo: str, members: list[RunData]) -> dict[str, Any]:
    """One algorithm's per-seed numbers on one task (lists in seed order)."""
    sums = [summary(r) for r in members]
    counts = {m: [s["mode_counts"].get(m, 0) for s in sums]
              for m in STEP_MODES}
    soft_conflicts = [sum(1 for row in r.rows
                          if row.get("ESPO/SoftRegion") and row.get("ESPO/Conflict"))
                      for r in members]
    stale_cost = [sum(1 for row in r.rows if row.get("ESPO/Mode") == "cost"
                      and not row.get("Metrics/EpisodesFinished")) for r in members]
    episodes = [float(np.nanmean(r.column("Metrics/EpisodesFinished"))) for r in members]
    no_episode = [int(np.sum(r.column("Metrics/EpisodesFinished") == 0)) for r in members]
    rcfg = json.loads(members[0].meta.get("config", "{}"))
    return {
        "seeds": [s["seed"] for s in sums],
        "runs": [s["run"] for s in sums],
        "epochs_done": [s["epochs_done"] for s in sums],
        "total_env_steps": [s["total_env_steps"] for s in sums],
        "samples_used": [s["samples_used"] for s in sums],
        "final_ep_ret": [fresh_final(r, "Metrics/EpRet") for r in members],
        "final_ep_cost": [fresh_final(r, "Metrics/EpCost") for r in members],
        "cost_ok": [fresh_final(r, "Metrics/EpCost") <= r.cost_limit for r in members],
        "trainer_final_ep_ret": [s["final_ep_ret"] for s in sums],
        "trainer_final_ep_cost": [s["final_ep_cost"] for s in sums],
        "trainer_cost_ok": [s["cost_ok"] for s in sums],
        "mode_counts": counts,
        "top_ups": [s["top_ups"] for s in sums],
        "soft_and_conflict": soft_conflicts,
        "cost_steps_on_stale_window": stale_cost,
        "episodes_per_update": episodes,
        "updates_without_finished_episode": no_episode,
        "wall_time_s": [s["wall_time_s"] for s in sums],
        "time_per_sample": [time_per_sample(r) for r in members],
        "initial_ep_ret": [first_finite(r.column("Metrics/EpRet")) for r in members],
        "safety_start_epoch": rcfg.get("safety_start_epoch"),
        "zeta_effective": [rcfg.get("zeta_plus"), rcfg.get("zeta_minus")]
        if algo.startswith("espo") else [0.0, 0.0],
    }


def _add_finals_at_budget(per_algo: dict[str, Any], algos: dict[str, list[RunData]],
                          budget: float) -> None:
    """Every run cut at ESPO's mean total samples: "final" over the updates up to there."""
    for algo, members in algos.items():
        at_ret, at_cost = [], []
        for r in members:
            keep = r.column("TotalEnvSteps") <= budget + 1e-9
            at_ret.append(fresh_final(r, "Metrics/EpRet", keep))
            at_cost.append(fresh_final(r, "Metrics/EpCost", keep))
        per_algo[algo]["ep_ret_at_espo_budget"] = at_ret
        per_algo[algo]["ep_cost_at_espo_budget"] = at_cost


def _split_hits(hits: list[tuple[int, float] | None]) -> tuple[list, list]:
    """Per run (samples, seconds) to a target -> the samples and the seconds, None for a miss."""
    return ([None if h is None else h[0] for h in hits],
            [None if h is None else h[1] for h in hits])


def _add_samples_to_target(per_algo: dict[str, Any], algos: dict[str, list[RunData]],
                           limit: float, initial: float, best: float) -> dict[str, Any]:
    """Each run's samples to every target of TARGET_FRACTIONS; returns the targets."""
    targets = {}
    for frac in TARGET_FRACTIONS:
        target = initial + frac * (best - initial)
        key = f"{frac:g}"
        targets[key] = {"fraction": frac, "target_ep_ret": target}
        for algo, members in algos.items():
            samples, seconds = _split_hits([target_hit(r, target, limit) for r in members])
            per_algo[algo].setdefault("samples_to_target", {})[key] = samples
            per_algo[algo].setdefault("time_to_target_s", {})[key] = seconds
    return targets


PAIRED_KEYS = ("final_ep_ret", "final_ep_cost", "total_env_steps", "wall_time_s")


def paired_differences(A: dict[str, Any], other: str, key: str) -> dict[str, list]:
    """ESPO's ``key`` minus ``other``'s at each seed both ran, in seed order.

    The seeds pair up: a seed fixes the initial weights and the envs' seeds (every baseline's
    first update is the same rollout), and on Hopper the seeds spread more than the
    algorithms do, so the difference at one seed is the sharper test.
    """
    for algo in ("espo", other):
        if len(set(A[algo]["seeds"])) != len(A[algo]["seeds"]):
            raise ValueError(f"{algo} has a seed twice: {A[algo]['seeds']}")
    espo = dict(zip(A["espo"]["seeds"], A["espo"][key]))
    base = dict(zip(A[other]["seeds"], A[other][key]))
    seeds = [s for s in espo if s in base and espo[s] is not None and base[s] is not None
             and math.isfinite(espo[s]) and math.isfinite(base[s])]
    return {"seeds": seeds, "differences": [espo[s] - base[s] for s in seeds]}


def _paired(A: dict[str, Any]) -> dict[str, Any]:
    """Every other algorithm (baselines and variants) against ESPO, seed by seed."""
    if "espo" not in A:
        return {}
    return {other: {key: paired_differences(A, other, key) for key in PAIRED_KEYS}
            for other in A if other != "espo"}


def _task_result(algos: dict[str, list[RunData]]) -> dict[str, Any]:
    """One task's results: per-algorithm numbers plus the task-wide ones."""
    limit = next(iter(algos.values()))[0].cost_limit
    cfg = json.loads(next(iter(algos.values()))[0].meta.get("config", "{}"))
    per_algo = {algo: _algo_stats(algo, members) for algo, members in algos.items()}
    budget = ms(per_algo["espo"]["total_env_steps"])[0] if "espo" in per_algo else math.nan
    _add_finals_at_budget(per_algo, algos, budget)
    best_algo = max(per_algo, key=lambda a: ms(per_algo[a]["final_ep_ret"])[0])
    best = ms(per_algo[best_algo]["final_ep_ret"])[0]
    initial = ms([v for a in per_algo.values() for v in a["initial_ep_ret"]])[0]
    targets = _add_samples_to_target(per_algo, algos, limit, initial, best)
    rebuttal = PAPER_TARGETS.get(next(iter(algos.values()))[0].task)
    for algo, members in algos.items():
        samples, seconds = _split_hits(
            [target_hit(r, rebuttal["target"], limit) for r in members] if rebuttal else [])
        per_algo[algo]["samples_to_rebuttal_target"] = samples
        per_algo[algo]["time_to_rebuttal_target_s"] = seconds
    n_updates = sum(len(r.rows) for m in algos.values() for r in m)
    n_stale = sum(v for a in per_algo.values() for v in a["updates_without_finished_episode"])
    envs = sorted({int(r.meta.get("num_envs", 0) or 0) for m in algos.values() for r in m})
    return {"cost_limit": limit, "config": cfg, "algos": per_algo,
            "num_envs": envs[0] if len(envs) == 1 else envs,
            "updates_total": n_updates, "updates_without_finished_episode": n_stale,
            "stale_share": n_stale / n_updates if n_updates else math.nan,
            "headline_values": "trainer" if n_updates
            and n_stale / n_updates <= STALE_SHARE_MAX else "fresh",
            "espo_budget": budget,
            "best_final_algo": best_algo, "best_final_ep_ret": best,
            "initial_ep_ret": initial, "targets": targets, "paired": _paired(per_algo)}


def analyse(runs: list[RunData]) -> dict[str, Any]:
    return {task: _task_result(algos) for task, algos in _group_runs(runs).items()}


# --------------------------------------------------------------------------- plots
def _band(members: list[RunData], key: str, x_key: str = "TotalEnvSteps"
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Mean and std over the runs of ``key`` against ``x_key``, on the x range all share."""
    curves = []
    for r in members:
        x, y = r.column(x_key), r.column(key)
        keep = np.isfinite(x) & np.isfinite(y) & fresh(r)
        if keep.sum() >= 2:
            curves.append((x[keep], y[keep]))
    if not curves:
        return None
    lo, hi = max(c[0][0] for c in curves), min(c[0][-1] for c in curves)
    if hi <= lo:
        return None
    grid = np.linspace(lo, hi, 200)
    ys = np.vstack([np.interp(grid, x, y) for x, y in curves])
    return grid, ys.mean(axis=0), ys.std(axis=0)


def plot_task(task: str, algos: dict[str, list[RunData]], limit: float, path: Path,
              subtitle: str) -> Path:
    fig = Figure(figsize=(15, 10), layout="constrained")
    grid = fig.subplots(3, 2)
    ax_ret, ax_cost, ax_samp = grid[:, 0]
    ax_ret_t, ax_cost_t = grid[0, 1], grid[1, 1]
    grid[2, 1].axis("off")
    colors = {"espo": "tab:red", "pcrpo": "tab:blue", "crpo": "tab:green",
              "trpo_lag": "tab:purple", "ppo_lag": "tab:orange", "pcpo": "tab:brown",
              "cup": "tab:cyan"}
    for i, (algo, members) in enumerate(algos.items()):
        # A --variant (not an algorithm's name): its own colour, dashed.
        color = colors.get(algo, ("tab:pink", "tab:olive", "tab:gray")[i % 3])
        lw = 2.2 if algo == "espo" else 1.4
        ls = "-" if algo in colors else "--"
        for ax, key, x_key, x_scale in (
                (ax_ret, "Metrics/EpRet", "TotalEnvSteps", 1.0),
                (ax_cost, "Metrics/EpCost", "TotalEnvSteps", 1.0),
                (ax_ret_t, "Metrics/EpRet", "Time/Total", 60.0),
                (ax_cost_t, "Metrics/EpCost", "Time/Total", 60.0)):
            band = _band(members, key, x_key)
            if band is None:
                continue
            xs, mean, std = band
            ax.fill_between(xs / x_scale, mean - std, mean + std, color=color, alpha=0.15, lw=0)
            ax.plot(xs / x_scale, mean, color=color, lw=lw, ls=ls,
                    label=f"{algo} (n={len(members)})")
        epochs = [r.column("Train/Epoch") + 1 for r in members]
        steps = [r.column("TotalEnvSteps") for r in members]
        n = min(e.size for e in epochs)
        ys = np.vstack([s[:n] for s in steps])
        ax_samp.plot(epochs[0][:n], ys.mean(axis=0), color=color, lw=lw, ls=ls, label=algo)
        ax_samp.fill_between(epochs[0][:n], ys.min(axis=0), ys.max(axis=0), color=color,
                             alpha=0.15, lw=0)
    for ax in (ax_cost, ax_cost_t):
        ax.axhline(limit, color="black", ls="--", lw=1.2, label=f"cost limit b={limit:g}")
        ax.set_ylabel("EpCost")
        ax.set_yscale("symlog", linthresh=max(1.0, limit))
        ax.set_ylim(bottom=0)  # a cost is >= 0; a mean - std band below it is clipped
    for ax in (ax_ret, ax_ret_t):
        ax.set_ylabel("EpRet")
    for ax in (ax_ret, ax_cost):
        ax.set_xlabel("environment steps (TotalEnvSteps)")
    for ax in (ax_ret_t, ax_cost_t):
        ax.set_xlabel("training wall time [min] (Time/Total; two runs at a time on 2 cores)")
    ax_ret_t.set_title("against wall time (noisy: shared machine)", fontsize=9)
    ax_samp.set_xlabel("update (epoch)")
    ax_samp.set_ylabel("cumulative samples")
    fig.suptitle(f"{task}: mean ± std over seeds (updates that finished episodes only)\n"
                 f"{subtitle}", fontsize=10)
    ax_ret.set_title("against samples", fontsize=9)
    rebuttal = PAPER_TARGETS.get(task)
    if rebuttal:
        for ax in (ax_ret, ax_ret_t):
            ax.axhline(rebuttal["target"], color="grey", ls=":", lw=1.2,
                       label=f"rebuttal's target EpRet {rebuttal['target']:g}")
    ax_samp.set_title("samples used so far (mean, min-max band)", fontsize=9)
    for ax in (ax_ret, ax_cost, ax_samp, ax_ret_t, ax_cost_t):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc="best")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, format="png")
    return path


def _plot_subtitle(task: str, runs: list[RunData], num_envs: Any) -> str:
    paper = PAPER.get(task)
    sub = (f"paper: ESPO {paper['espo_samples'] / 1e6:.1f}M vs "
           f"{paper['baseline_samples'] / 1e6:.0f}M samples (-{paper['saving_pct']:g}%) "
           f"over 500 epochs" if paper else "")
    if task in PAPER_TARGETS:
        sub = f"rebuttal, samples {_paper_cell(task, {})}"
    e = int(runs[0].meta.get("epochs", 0))
    x = int(runs[0].meta.get("steps_per_epoch", 0))
    sub += (f"; here {e} epochs x X={x}, {num_envs} env(s), seeds "
            f"{', '.join(sorted({r.seed for r in runs}))}")
    return sub


def plot_tasks(out: Path, runs: list[RunData], res: dict[str, Any]) -> None:
    """One PNG per task of ``res``: OUT/<task>.png."""
    for task in res:
        algos: dict[str, list[RunData]] = {}
        for r in runs:
            if r.task == task:
                algos.setdefault(r.algo, []).append(r)
        plot_task(task, algos, res[task]["cost_limit"], out / f"{task}.png",
                  _plot_subtitle(task, runs, res[task]["num_envs"]))


# --------------------------------------------------------------------------- report
def machine_info() -> dict[str, Any]:
    cpu = cpu_model()
    try:
        nproc = int(subprocess.run(["nproc"], capture_output=True, text=True).stdout.strip())
    except (OSError, ValueError):
        nproc = os.cpu_count() or 0
    try:
        load = Path("/proc/loadavg").read_text().split()[:3]
    except OSError:
        load = []
    return {"nproc": nproc, "cpu": cpu, "platform": platform.platform(),
            "python": platform.python_version(), "loadavg_at_report": " ".join(load)}


def loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def fmt(v: float | None, spec: str = ".1f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return format(v, spec)


def pm(values: list[float], spec: str = ".1f") -> str:
    m, s = ms(values)
    return f"{fmt(m, spec)} ± {fmt(s, spec)}" if math.isfinite(m) else "n/a"


def _minutes(seconds: list[float | None]) -> str:
    """Mean ± std in minutes over the seeds that reached a target; '-' when none did."""
    got = [v for v in seconds if v is not None]
    if not got:
        return "-"
    m, s = ms(got)
    return f"{m / 60:.1f} ± {s / 60:.1f}"


def kilo(v: float) -> str:
    return "n/a" if not math.isfinite(v) else f"{v / 1e3:.1f}k"


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def bullets(items: list[str]) -> str:
    return "\n".join(f"- {item}" for item in items) + "\n"


# Each ``_..._section`` returns README.md lines; write_report joins them with "\n".
def _intro_section(runs: list[RunData], res: dict[str, Any], command: str,
                   run_command: str | None, wall_total_s: float | None, now: str,
                   machine: dict[str, Any]) -> list[str]:
    first = runs[0]
    versions = json.loads(first.meta.get("versions", "{}") or "{}")
    algos = sorted({r.algo for r in runs}, key=lambda a: (a != "espo", ALGO_ORDER.index(a)
                                                          if a in ALGO_ORDER else 99, a))
    names = [ALGO_NAMES.get(a, a) for a in algos]
    title = (f"{names[0]} vs {', '.join(names[1:])}" if len(names) > 1 else names[0])
    md = [f"# Sample efficiency: {title}\n",
          "Generated by `bench/sample_efficiency.py` from the runs' MCAP records "
          "(`espo_ros.record.report.load_run`); nothing here is read from progress.csv.\n",
          f"- Report command: `{command}`"]
    if run_command:
        md.append(f"- Benchmark command that trained the runs: `{run_command}`")
    md.append(f"- One run: `{first.meta.get('command_line', '')}` "
              "(every run's own command line is in its MCAP `espo_run` record)")
    md.append(f"- Date: {now}; runs started {min(r.meta.get('started_at', '') for r in runs)}"
              f" .. {max(r.meta.get('started_at', '') for r in runs)}")
    md.append(f"- Machine: {machine['nproc']} CPUs ({machine['cpu']}), {machine['platform']}, "
              f"Python {machine['python']}, torch {versions.get('torch', '?')}, "
              f"mujoco {versions.get('mujoco', '?')}; git {first.meta.get('git_commit', '?')}")
    trained_on: dict[str, int] = {}
    for r in runs:  # runs read from digests may come from other machines
        kernels = r.meta.get("float_kernels", "")
        key = (f"{r.meta.get('cpu', 'a CPU not recorded')}, float kernels "
               f"{kernels or 'not pinned (a record from before the pin)'}")
        trained_on[key] = trained_on.get(key, 0) + 1
    md.append("- Runs trained on: " + "; ".join(f"{k} ({n} run{'s' if n > 1 else ''})"
                                               for k, n in trained_on.items()))
    if wall_total_s is not None:
        md.append(f"- Benchmark wall clock (training of the last benchmark invocation; "
                  f"runs that already existed are not in it): {wall_total_s / 60:.1f} min")
    env_note = ", ".join(f"{task} {t['num_envs']} env(s) per run" for task, t in res.items())
    md.append(f"- {len(runs)} runs, in-process (`--inprocess`), {env_note} (see Scaling), at "
              "most 2 training processes at once on this machine, which was shared with other "
              "work; wall-clock numbers are therefore noisy.\n")
    return md


HEADLINE_HEADER = [
    "task", "samples ESPO vs baselines (mean)", "ESPO saving", "paper (500 epochs)",
    "ESPO final EpRet / EpCost", "best baseline by final EpRet: EpRet / EpCost", "b", "envs",
    "updates that finished no episode, all runs (final values from)",
    "ESPO soft updates (top-ups)",
    "ESPO wall-time saving vs trust-region baselines (paper: 21-38%)"]


def baselines(A: dict[str, Any]) -> list[str]:
    """The baseline algorithms among A's: not ESPO, and not a --variant (an ESPO ablation
    is no baseline to save samples against)."""
    return [a for a in A if a != "espo" and a in ALGO_ORDER]


def _paper_samples(samples: float | None) -> str:
    return PAPER_TARGETS_BEYOND if samples is None else f"{samples / 1e6:.1f}M"


def _paper_cell(task: str, paper: dict[str, Any]) -> str:
    """The paper's samples figure for the headline: totals, or samples to the rebuttal's
    target."""
    if paper:
        return (f"{paper['espo_samples'] / 1e6:.1f}M vs {paper['baseline_samples'] / 1e6:.0f}M "
                f"(-{paper['saving_pct']:g}%)")
    rebuttal = PAPER_TARGETS.get(task)
    if rebuttal:
        return (f"to EpRet {rebuttal['target']:g}: " + ", ".join(
            f"{a} {_paper_samples(n)}" for a, n in rebuttal["samples"].items()))
    return "n/a"


def _headline_row(task: str, t: dict[str, Any]) -> list[str] | None:
    """The task's headline row; None when ESPO was not run on it."""
    A = t["algos"]
    if "espo" not in A:
        return None
    base = baselines(A)
    es = ms(A["espo"]["total_env_steps"])[0]
    bs = ms([v for a in base for v in A[a]["total_env_steps"]])[0] if base else math.nan
    trpo_like = [a for a in TRUST_REGION if a in A]
    et = ms(A["espo"]["wall_time_s"])[0]
    bt = ms([v for a in trpo_like for v in A[a]["wall_time_s"]])[0] if trpo_like \
        else math.nan
    src = t["headline_values"]
    kr, kc = (("trainer_final_ep_ret", "trainer_final_ep_cost") if src == "trainer"
              else ("final_ep_ret", "final_ep_cost"))
    best_base = max(base, key=lambda a: ms(A[a][kr])[0]) if base else None
    paper = PAPER.get(task, {})
    return [
        task, f"{es:,.0f} vs {bs:,.0f}", f"{fmt((bs - es) / bs * 100)}%",
        _paper_cell(task, paper),
        f"{pm(A['espo'][kr], '.1f')} / {pm(A['espo'][kc], '.1f')}",
        (f"{best_base}: {pm(A[best_base][kr], '.1f')} / "
         f"{pm(A[best_base][kc], '.1f')}") if best_base else "n/a",
        f"{t['cost_limit']:g}",
        f"{t['num_envs']}",
        f"{t['updates_without_finished_episode']} of {t['updates_total']} "
        f"({src})",
        f"{fmt(ms(A['espo']['mode_counts']['soft'])[0])} "
        f"({fmt(ms(A['espo']['top_ups'])[0])})",
        f"{fmt((bt - et) / bt * 100)}%" if trpo_like else "no trust-region baseline run"]


def _headline_section(res: dict[str, Any]) -> list[str]:
    rows = [row for task, t in res.items() if (row := _headline_row(task, t)) is not None]
    return [
        "## Headline\n", table(HEADLINE_HEADER, rows),
        "Final EpRet / EpCost = mean ± std over seeds of the mean over the last 10% of "
        "the updates. 'trainer' = the trainer's own values "
        "(`espo_ros.record.report.summary`), "
        f"used when at most {STALE_SHARE_MAX:.0%} of the task's updates finished no "
        "episode, so that nearly every value is the mean of episodes finished in that "
        "update; otherwise 'fresh' = over the updates that finished an episode only "
        "(see the per-task tables).\n"]


SCALING_HEADER = [
    "task", "paper epochs x X", "here epochs x X", "num_envs",
    "steps per env per update: ESPO X(1+zeta-) / X / ESPO X(1+zeta+)", "safety_start_epoch",
    "zeta+ / zeta-", "h+ / h-", "b", "zeta, h, b = preset"]


def _scaling_row(task: str, t: dict[str, Any], epochs: int, steps: int) -> list[str]:
    cfg = t["config"]
    preset = build_config(task)
    start = cfg.get("safety_start_epoch")
    n = t["num_envs"]
    zp, zm = cfg.get("zeta_plus") or 0.0, cfg.get("zeta_minus") or 0.0
    per_env = (f"{steps * (1 + zm) / n:,.0f} / {steps / n:,.0f} / "
               f"{steps * (1 + zp) / n:,.0f}" if isinstance(n, int) and n else "n/a")
    as_preset = (cfg.get("zeta_plus") == preset.zeta_plus
                 and cfg.get("zeta_minus") == preset.zeta_minus
                 and cfg.get("h_plus") == preset.h_plus
                 and cfg.get("h_minus") == preset.h_minus
                 and cfg.get("cost_limit") == preset.cost_limit)
    return [task, f"{preset.epochs} x {preset.steps_per_epoch}",
            f"{epochs} x {steps}", f"{n}", per_env,
            f"{preset.safety_start_epoch} -> {start}",
            f"{cfg.get('zeta_plus')} / {cfg.get('zeta_minus')}",
            f"{cfg.get('h_plus')} / {cfg.get('h_minus')}", f"{cfg.get('cost_limit')}",
            "yes" if as_preset else "NO"]


def _num_envs_notes(res: dict[str, Any]) -> list[str]:
    """Why each task has its env count, and how many updates finished no episode."""
    md = []
    for task, t in res.items():
        why = NUM_ENVS_WHY.get(task, "") if t["num_envs"] == NUM_ENVS.get(task) else (
            f"set by --num-envs (the script's default is "
            f"{NUM_ENVS.get(task, DEFAULT_NUM_ENVS)})")
        md.append(f"- {task}: {t['num_envs']} env(s){': ' + why if why else ''}. Updates that "
                  f"finished no episode: {t['updates_without_finished_episode']} of "
                  f"{t['updates_total']} over all its runs.")
    if res.get("SafetyReacher-v4", {}).get("num_envs") == 1:
        md.append("- An earlier version of this benchmark ran SafetyReacher-v4 with 8 envs "
                  "(175-275 steps per env per update against 1000-step episodes): about 46 of "
                  "60 updates per run finished no episode, so most updates' modes were decided "
                  "on stale values. Those runs were replaced by the 1-env runs reported here "
                  "(run names end in `-e1`).")
    return md


def _preset_budget(task: str) -> int:
    """The preset's (the paper's) samples per baseline run: epochs x X."""
    preset = build_config(task)
    return preset.epochs * preset.steps_per_epoch


def _scaling_section(res: dict[str, Any], epochs: int, steps: int) -> list[str]:
    rows = [_scaling_row(task, t, epochs, steps) for task, t in res.items()]
    md = ["## Scaling against the paper\n", table(SCALING_HEADER, rows)]
    shares = ", ".join(f"{epochs * steps / _preset_budget(task) * 100:.2f}% of the preset's "
                       f"{_preset_budget(task) / 1e6:g}M for {task}" for task in res)
    md.append(f"Budget per baseline run: {epochs} x {steps} = {epochs * steps:,} samples "
              f"({shares}). `safety_start_epoch` is the preset's scaled by epochs/500, rounded "
              "to nearest. All other settings are the presets' (`config/<task>.yaml`).\n")
    md.append("num_envs is set per task (`NUM_ENVS` in the script, `--num-envs TASK=N` "
              "overrides) so that every env finishes at least one episode per update; an "
              "update that finishes none reports, and decides its mode from, the mean of the "
              "last 100 finished episodes, which can be many updates old. Episodes carry over "
              "from one update to the next, so an env finishes an episode in every update "
              "when its steps per update are at least the longest episode. Per task:\n")
    md += _num_envs_notes(res)
    md.append("")
    return md


def _samples_section(task: str, A: dict[str, Any], epochs: int, steps: int) -> list[str]:
    """Total samples per algorithm (the paper's Tables 1 and 2)."""
    md = ["### Total samples (paper Tables 1 and 2)\n"]
    paper = PAPER.get(task)
    if paper:
        md.append(f"Paper (500 epochs): ESPO {paper['espo_samples'] / 1e6:.1f}M vs "
                  f"{paper['baseline_samples'] / 1e6:.0f}M for every baseline "
                  f"(-{paper['saving_pct']:g}%).\n")
    espo_samples = ms(A["espo"]["total_env_steps"])[0] if "espo" in A else math.nan
    rows = []
    for algo, a in A.items():
        m, s = ms(a["total_env_steps"])
        saving = (m - espo_samples) / m * 100 if algo != "espo" and m else math.nan
        rows.append([algo, f"{m:,.0f} ± {s:,.0f}", f"{m / (epochs * steps) * 100:.1f}%",
                     "-" if algo == "espo" else f"{fmt(saving, '.1f')}%"])
    md.append(table(["algo", "total samples (mean ± std over seeds)",
                     "of the fixed budget", "ESPO's saving vs this algo"], rows))
    return md


def _rebuttal_section(task: str, t: dict[str, Any]) -> list[str]:
    """Samples to the rebuttal's EpRet target within the limit, beside the rebuttal's."""
    rebuttal = PAPER_TARGETS.get(task)
    if not rebuttal:
        return []
    target = rebuttal["target"]
    rows = []
    for algo, a in t["algos"].items():
        hits = a["samples_to_rebuttal_target"]
        got = [h for h in hits if h is not None]
        m, s = ms(got)
        budget = max(a["total_env_steps"])
        paper = (_paper_samples(rebuttal["samples"][algo]) if algo in rebuttal["samples"]
                 else "not in the rebuttal")
        rows.append([algo, f"{kilo(m)} ± {kilo(s)}" if got else
                     f"not reached in {budget / 1e6:.2f}M",
                     _minutes(a["time_to_rebuttal_target_s"]), f"{len(got)}/{len(hits)}",
                     paper])
    text = (f"The rebuttal's Table 1 counts the samples until EpRet reaches {target:g} with "
            f"EpCost within b = {t['cost_limit']:g}. Here a run reaches it at the first fresh "
            f"update where the mean EpRet of its last {SMOOTH} fresh updates is >= {target:g} "
            "and their mean EpCost is <= b (the same test as the table below).\n")
    return [f"### Samples to EpRet {target:g} within the limit (the rebuttal's Table 1)\n",
            text, table(["algo", "samples (mean ± std over the seeds that reached it)",
                         "training wall time to it [min]", "reached", "rebuttal"], rows)]


def _targets_section(t: dict[str, Any]) -> list[str]:
    """Samples to reach each reward target with EpCost within the limit."""
    text = (
        f"Target = initial EpRet + f x (best final EpRet - initial EpRet), where the best "
        f"final EpRet is the highest mean over seeds of the final EpRet (mean of the last "
        f"10% of fresh updates, see below) of any algorithm on this task "
        f"({t['best_final_algo']}: {t['best_final_ep_ret']:.2f}) and the initial EpRet is "
        f"the mean over all runs of the first recorded EpRet ({t['initial_ep_ret']:.2f}). "
        f"Only fresh updates (that finished at least one episode) are tested: a run "
        f"reaches the target at the first fresh update where the mean EpRet of its last "
        f"{SMOOTH} fresh updates is >= the target and their mean EpCost is <= b; the "
        f"number is TotalEnvSteps at that update, and the wall time is the trainer's "
        f"Time/Total there. Mean ± std over the seeds that reached it; 'reached' counts "
        f"them.\n")
    header = ["algo"]
    for key, tg in t["targets"].items():
        header += [f"f={key} (EpRet >= {tg['target_ep_ret']:.2f}): samples",
                   "wall time [min]", "reached"]
    rows = []
    for algo, a in t["algos"].items():
        row = [algo]
        for key in t["targets"]:
            hits = a["samples_to_target"][key]
            got = [h for h in hits if h is not None]
            m, s = ms(got)
            row += [f"{kilo(m)} ± {kilo(s)}" if got else "not reached",
                    _minutes(a["time_to_target_s"][key]), f"{len(got)}/{len(hits)}"]
        rows.append(row)
    return ["### Samples to reach a reward target with EpCost within the limit\n", text,
            table(header, rows)]


FINALS_HEADER = ["algo", "final EpRet", "final EpCost", "limit b", "seeds within limit",
                 "EpRet at ESPO's budget", "EpCost at ESPO's budget", "trainer final EpRet",
                 "trainer final EpCost", "trainer: seeds within limit"]


def _finals_section(t: dict[str, Any]) -> list[str]:
    """Final EpRet and EpCost: fresh, at ESPO's budget and the trainer's own."""
    limit = t["cost_limit"]
    text = ("'final' = mean over the last 10% (at least 2) of the *fresh* updates, those "
            "that finished at least one episode, so that every value comes from the "
            "current policy's episodes. 'trainer' = `espo_ros.record.report.summary`'s "
            "final value (last 10% of all updates, where an update that finished no episode "
            "repeats the mean of the last 100 finished episodes, which can be many "
            f"updates old). 'At ESPO's budget' = each run cut at ESPO's mean total "
            f"samples ({t['espo_budget']:,.0f}), then the fresh final mean of the "
            "updates kept (equal samples instead of equal updates). The plot above shows "
            "the fresh updates only.\n")
    rows = []
    for algo, a in t["algos"].items():
        rows.append([algo, pm(a["final_ep_ret"], ".2f"), pm(a["final_ep_cost"], ".2f"),
                     f"{limit:g}", f"{sum(a['cost_ok'])}/{len(a['cost_ok'])}",
                     pm(a["ep_ret_at_espo_budget"], ".2f"),
                     pm(a["ep_cost_at_espo_budget"], ".2f"),
                     pm(a["trainer_final_ep_ret"], ".2f"),
                     pm(a["trainer_final_ep_cost"], ".2f"),
                     f"{sum(a['trainer_cost_ok'])}/{len(a['trainer_cost_ok'])}"])
    return ["### Final EpRet and EpCost (mean ± std over seeds)\n", text,
            table(FINALS_HEADER, rows)]


def _paired_cell(d: dict[str, list], spec: str, better: str, unit: float = 1.0,
                 suffix: str = "", row_seeds: list | None = None) -> str:
    """'-395 / +22 / -25 (mean -133 ± 191; ESPO higher at 1 of 3)' for one comparison,
    each value divided by ``unit`` and followed by ``suffix`` (samples in thousands: k);
    the seeds are named when they are not the row's (a value missing at one of them)."""
    diffs = d["differences"]
    if not diffs:
        return "n/a"
    wins = sum(1 for v in diffs if (v > 0 if better == "higher" else v < 0))
    m, sd = ms(diffs)
    seeds = ("" if row_seeds is None or d["seeds"] == row_seeds
             else f"seeds {', '.join(str(s) for s in d['seeds'])}: ")
    return (seeds + " / ".join(format(v / unit, "+" + spec) + suffix for v in diffs)
            + f" (mean {format(m / unit, '+' + spec)}{suffix} ± {fmt(sd / unit, spec)}"
            f"{suffix}; ESPO {better} at {wins} of {len(diffs)})")


def _paired_section(t: dict[str, Any]) -> list[str]:
    """ESPO minus each other algorithm at the same seed."""
    if not t.get("paired"):
        return []
    rows = []
    for other, p in t["paired"].items():
        row_seeds = p["final_ep_ret"]["seeds"]
        rows.append([other, ", ".join(str(s) for s in row_seeds),
                     _paired_cell(p["final_ep_ret"], ".0f", "higher"),
                     _paired_cell(p["final_ep_cost"], ".1f", "lower", row_seeds=row_seeds),
                     _paired_cell(p["total_env_steps"], ".0f", "lower", 1e3, "k",
                                  row_seeds),
                     _paired_cell(p["wall_time_s"], ".0f", "lower", row_seeds=row_seeds)])
    text = ("ESPO's value minus the other algorithm's at the same seed, seed by seed, then "
            "the mean ± std of those differences and at how many seeds ESPO came out ahead. "
            "A seed fixes the initial weights and the envs' seeds, so this takes out the "
            "part of the spread between seeds that the algorithms share (a seed that goes "
            "badly for both); a difference whose sign changes from seed to seed is not "
            "resolved by these seeds. Wall time also depends on the run trained beside "
            "each.\n")
    return ["### ESPO against each algorithm at the same seed (paired differences)\n", text,
            table(["other", "seeds", "final EpRet", "final EpCost", "samples",
                   "wall time [s]"], rows)]


MIX_HEADER = ["algo", *STEP_MODES, "soft+conflict", "top-ups",
              "episodes finished / update", "updates with no finished episode",
              "cost steps decided on the last-100 window"]


def _share(counts: list[float], updates: float) -> str:
    """Mean count over seeds and its share of the mean number of updates."""
    m = ms(counts)[0]
    return f"{fmt(m, '.1f')} ({fmt(m / updates * 100 if updates else math.nan, '.0f')}%)"


def _mix_section(A: dict[str, Any]) -> list[str]:
    """How many updates of each mode (the paper's Table 3)."""
    text = (f"Paper: {PAPER_MIX}. reward/soft/cost/lagrangian = the mode of the "
            "policy step ('soft' = both directions combined). 'soft+conflict' = updates "
            "inside ESPO's soft region [b+h-, b+h+] whose final directions conflicted; "
            "the trainer tests this region for every algorithm, so for the baselines it "
            "counts the updates that ESPO's rule would have topped up. 'top-ups' = "
            "updates that ESPO did top up to X(1+zeta+) (decided on the first batch, so "
            "it can differ from soft+conflict, which is measured after the top-up).\n")
    rows = []
    for algo, a in A.items():
        mc = a["mode_counts"]
        n = ms(a["epochs_done"])[0]
        rows.append([algo] + [_share(mc[m], n) for m in STEP_MODES]
                    + [_share(a["soft_and_conflict"], n), _share(a["top_ups"], n),
                       fmt(ms(a["episodes_per_update"])[0], ".1f"),
                       fmt(ms(a["updates_without_finished_episode"])[0], ".1f"),
                       fmt(ms(a["cost_steps_on_stale_window"])[0], ".1f")])
    return ["### Update mix (paper Table 3; mean over seeds of the number of updates, and "
            "its share of the run's updates)\n", text,
            table(MIX_HEADER, rows)]


def _wall_section(A: dict[str, Any]) -> list[str]:
    """Wall-clock time per run against ESPO's."""
    espo_t = ms(A["espo"]["wall_time_s"])[0] if "espo" in A else math.nan
    rows = []
    for algo, a in A.items():
        m, _ = ms(a["wall_time_s"])
        split = a["time_per_sample"]
        rows.append([algo, pm(a["wall_time_s"], ".1f"),
                     "-" if algo == "espo" else f"{fmt((m - espo_t) / m * 100, '.1f')}%"]
                    + [fmt(ms([t[key] * 1e6 for t in split])[0], ".0f") for key in
                       ("rollout_s_per_step", "update_s_per_sample",
                        "update_s_per_sample_topped_up", "update_s_per_sample_not_topped_up")])
    text = ("Per sample (mean over seeds): the rollout's time per env step and the "
            "update's time per sample of its batch (the trainer's Time/Rollout and "
            "Time/Update over the TotalEnvSteps each update added), over all updates and "
            "over the topped-up and the other updates apart. A top-up computes both "
            "directions on the first batch to decide, then again on the whole batch, so "
            "ESPO's saving in time can fall short of its saving in samples. Two runs "
            "trained at a time, so each figure also depends on the run beside it.\n")
    return ["### Wall-clock time per run (trainer's Time/Total, mean ± std over seeds)\n",
            f"Paper: {PAPER_TIME}.\n", text,
            table(["algo", "wall time [s]", "ESPO's saving vs this algo",
                   "rollout [µs / env step]", "update [µs / sample]",
                   "update, topped-up updates [µs / sample]",
                   "update, other updates [µs / sample]"], rows)]


def _task_section(task: str, t: dict[str, Any], epochs: int, steps: int) -> list[str]:
    """One task's chapter: plot, tables and observations."""
    A = t["algos"]
    md = [f"## {task} (cost limit b = {t['cost_limit']:g})\n", f"![{task}]({task}.png)\n"]
    md += _samples_section(task, A, epochs, steps)
    md += _rebuttal_section(task, t)
    md += _targets_section(t)
    md += _finals_section(t)
    md += _paired_section(t)
    md += _mix_section(A)
    md += _wall_section(A)
    md.append("### What these runs show\n")
    md.append(bullets(observations(task, t, epochs, steps)))
    return md


def _task_caveats(task: str, t: dict[str, Any], epochs: int, steps: int) -> list[str]:
    """Stale updates and single-env noise, where they apply to the task."""
    caveats = []
    idle = ms([v for a in t["algos"].values()
               for v in a["updates_without_finished_episode"]])[0]
    n = t["num_envs"]
    if idle >= 1:
        caveats.append(
            f"{task}: on average {idle:.1f} of {epochs} updates per run finished no "
            f"episode (the {n} env(s) share X = {steps} samples, i.e. "
            f"{steps / n:,.0f} steps per env per update before zeta); those updates "
            "report, and decide their mode from, the EpRet/EpCost of the last 100 "
            "finished episodes (before any episode finished, J_c is the cost rate x "
            "1000), so there the cost signal lags the policy.")
    if n == 1:
        caveats.append(
            f"{task}: with 1 env each update's episodes come from one env, i.e. 1-2 "
            "episodes per update (the trainer's EpRet/EpCost are their mean), so the "
            "per-update values are noisier than with many envs; the finals average the "
            "last 10% of updates.")
    return caveats


def _caveats_section(res: dict[str, Any], epochs: int, steps: int,
                     load_note: str) -> list[str]:
    caveats = [
        f"Budgets are {epochs} epochs x X={steps} instead of the presets' "
        + ", ".join(f"{build_config(t).epochs} x {build_config(t).steps_per_epoch}" for t in res)
        + ", i.e. "
        + ", ".join(f"{epochs * steps / _preset_budget(t) * 100:.1f}%" for t in res)
        + " of the paper's samples: final values are not the paper's converged ones. "
        "ESPO's saving is set update by update "
        "(X(1+zeta-) samples unless the soft region meets a conflict, then X(1+zeta+)), so it "
        "depends on how often that happens in the phase of training covered, not on the "
        "budget as such; whether reward and cost match the baselines at the end of a full "
        "500-epoch run is not tested here."]
    for task, t in res.items():
        caveats += _task_caveats(task, t, epochs, steps)
    caveats.append(
        "Wall-clock time was measured with two training runs at once on 2 cores, with other "
        "work on the machine at the same time"
        + (f" (load average {load_note})" if load_note else "")
        + "; compare it only roughly, and only within a task: the runs of different tasks can "
        "come from different benchmark invocations (see the start times above), and the load "
        "average is the last invocation's.")
    return ["## Caveats\n", bullets(caveats)]


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    return str(o)


def unfinished_run(run: RunData, epochs: int) -> dict[str, Any]:
    """What an unfinished run has shown so far (it is in no other table)."""
    ret = trailing_mean(run.column("Metrics/EpRet")[fresh(run)], SMOOTH)
    rebuttal = PAPER_TARGETS.get(run.task)
    return {"run": run.name, "task": run.task, "algo": run.algo, "seed": run.seed,
            "updates_done": len(run.rows), "epochs": epochs,
            "total_env_steps": int(run.rows[-1]["TotalEnvSteps"]),
            "last_ep_ret": float(ret[-1]) if ret.size else math.nan,
            "last_ep_cost": float(trailing_mean(
                run.column("Metrics/EpCost")[fresh(run)], SMOOTH)[-1]) if ret.size else math.nan,
            "rebuttal_target": rebuttal["target"] if rebuttal else None,
            "samples_to_rebuttal_target": samples_to_target(run, rebuttal["target"],
                                                            run.cost_limit)
            if rebuttal else None}


def _unfinished_section(unfinished: list[dict[str, Any]]) -> list[str]:
    if not unfinished:
        return []
    rows = [[u["run"], f"{u['updates_done']}/{u['epochs']}", f"{u['total_env_steps']:,}",
             f"{fmt(u['last_ep_ret'], '.2f')} / {fmt(u['last_ep_cost'], '.2f')}",
             "-" if u["rebuttal_target"] is None else
             (f"{kilo(u['samples_to_rebuttal_target'])}"
              if u["samples_to_rebuttal_target"] is not None
              else f"not reached in {u['total_env_steps']:,}")] for u in unfinished]
    return ["## Unfinished runs (in no table or plot above)\n",
            f"Still training or interrupted (`--continue` resumes them). EpRet / EpCost: mean "
            f"of the last {SMOOTH} fresh updates so far.\n",
            table(["run", "updates", "env steps", "EpRet / EpCost so far",
                   "samples to the rebuttal's target within the limit"], rows)]


def write_report(out: Path, runs: list[RunData], command: str, run_command: str | None,
                 wall_total_s: float | None, load_note: str = "",
                 unfinished: list[dict[str, Any]] | None = None,
                 variants: list[str] | None = None,
                 from_digests: list[str] | None = None) -> dict[str, Any]:
    """OUT/README.md and OUT/results.json from the runs (``from_digests``: the names of those
    read from digests); returns the analysis by task."""
    res = analyse(runs)
    now = _dt.datetime.now().astimezone().isoformat(timespec="seconds")
    machine = machine_info()
    epochs = int(runs[0].meta.get("epochs", "0") or 0)
    steps = int(runs[0].meta.get("steps_per_epoch", "0") or 0)
    md = _intro_section(runs, res, command, run_command, wall_total_s, now, machine)
    if from_digests:
        md.insert(2, f"Runs whose records were not on the machine that built this report were "
                     f"read from their digests (`digests/NAME.json`: the records' update rows, "
                     f"with each record's size and SHA-256): {', '.join(from_digests)}.\n")
    if variants:
        md[-1] = md[-1].rstrip("\n")
        md += [f"- Variant: {v}" for v in variants]
        md[-1] += "\n"
    md += _headline_section(res)
    md += _scaling_section(res, epochs, steps)
    for task, t in res.items():
        md += _task_section(task, t, epochs, steps)
    md += _unfinished_section(unfinished or [])
    md += _caveats_section(res, epochs, steps, load_note)
    (out / "README.md").write_text("\n".join(md))
    data = {"generated": now, "command": command, "run_command": run_command,
            "machine": machine, "epochs": epochs, "steps_per_epoch": steps,
            "num_envs": {task: t["num_envs"] for task, t in res.items()},
            "stale_share_max": STALE_SHARE_MAX, "paper_targets": PAPER_TARGETS,
            "target_fractions": list(TARGET_FRACTIONS),
            "target_smoothing_updates": SMOOTH, "paper": PAPER, "tasks": res,
            "wall_total_s": wall_total_s, "unfinished": unfinished or [],
            "variants": variants or [], "runs_from_digests": from_digests or []}
    (out / "results.json").write_text(json.dumps(data, indent=2, default=_json_default) + "\n")
    return res


# --------------------------------------------------------------------------- observations
def _espo_observations(task: str, t: dict[str, Any]) -> list[str]:
    """ESPO's samples against the baselines', episodes per update and ESPO's update mix."""
    A = t["algos"]
    e = A["espo"]
    lines = []
    base = baselines(A)
    if base:
        es = ms(e["total_env_steps"])[0]
        bs = ms([v for a in base for v in A[a]["total_env_steps"]])[0]
        paper = PAPER.get(task)
        ref = f" (paper: -{paper['saving_pct']:g}%)" if paper else ""
        lines.append(f"ESPO used {es:,.0f} samples on average against {bs:,.0f} for the "
                     f"baselines: {(bs - es) / bs * 100:.1f}% fewer{ref}.")
    lines.append(f"{t['num_envs']} env(s) per run: {t['updates_without_finished_episode']} of "
                 f"{t['updates_total']} updates (all runs) finished no episode; episodes "
                 "finished per update (mean over seeds): " + ", ".join(
                     f"{a} {ms(A[a]['episodes_per_update'])[0]:.1f}" for a in A) + ".")
    soft, conf, tops = (ms(e["mode_counts"]["soft"])[0], ms(e["soft_and_conflict"])[0],
                        ms(e["top_ups"])[0])
    start = e.get("safety_start_epoch") or 0
    lines.append(
        f"ESPO's updates (mean over seeds): {ms(e['mode_counts']['reward'])[0]:.1f} reward, "
        f"{soft:.1f} soft, {ms(e['mode_counts']['cost'])[0]:.1f} cost (the first {start} are "
        f"reward steps by safety_start_epoch); {conf:.1f} soft updates had a conflict and "
        f"{tops:.1f} were topped up to X(1+zeta+).")
    if soft == 0:
        lines.append("ESPO never entered the soft region at this scale, so every update took "
                     "X(1+zeta-) samples and ESPO behaved like PCRPO/CRPO with a smaller batch.")
    return lines


def _final_observations(t: dict[str, Any]) -> list[str]:
    """Final EpRet ranking, who keeps EpCost within b and which targets were reached."""
    A, limit = t["algos"], t["cost_limit"]
    lines = []
    ret_rank = sorted(A, key=lambda a: -ms(A[a]["final_ep_ret"])[0])
    lines.append("Final EpRet ranking: " + ", ".join(
        f"{a} {ms(A[a]['final_ep_ret'])[0]:.2f}" for a in ret_rank) + ".")
    ok = [a for a in A if ms(A[a]["final_ep_cost"])[0] <= limit]
    lines.append(f"Mean final EpCost within b={limit:g}: "
                 + (", ".join(ok) if ok else "none") + "; above: "
                 + (", ".join(a for a in A if a not in ok) or "none") + ".")
    span = t["best_final_ep_ret"] - t["initial_ep_ret"]
    spread = ms([ms(A[a]["final_ep_ret"])[1] for a in A])[0]
    if math.isfinite(span) and math.isfinite(spread) and span <= 2 * spread:
        lines.append(f"The reward barely moved at this budget: best final minus initial EpRet "
                     f"is {span:.2f}, against a typical seed std of {spread:.2f}, so the "
                     "reward targets here sit inside the noise and samples-to-target mostly "
                     "measures when EpCost first falls within b.")
    for key, tg in t["targets"].items():
        reached = {a: sum(h is not None for h in A[a]["samples_to_target"][key]) for a in A}
        lines.append(f"Target f={key} (EpRet >= {tg['target_ep_ret']:.2f}, cost within b) "
                     f"reached by: " + ", ".join(f"{a} {n}/{len(A[a]['seeds'])}"
                                                 for a, n in reached.items()) + ".")
    return lines


def _comparison_observations(t: dict[str, Any]) -> list[str]:
    """ESPO against PCRPO, every algorithm at ESPO's budget, and wall-clock time."""
    A = t["algos"]
    e = A["espo"]
    es = ms(e["total_env_steps"])[0]
    lines = []
    if "pcrpo" in A:
        dr = ms(e["final_ep_ret"])[0] - ms(A["pcrpo"]["final_ep_ret"])[0]
        ps = ms(A["pcrpo"]["total_env_steps"])[0]
        lines.append(f"ESPO vs PCRPO (same algorithm, zeta = 0): final EpRet "
                     f"{'+' if dr >= 0 else ''}{dr:.2f}, final EpCost "
                     f"{ms(e['final_ep_cost'])[0]:.2f} vs {ms(A['pcrpo']['final_ep_cost'])[0]:.2f}"
                     f", samples {(ps - es) / ps * 100:.1f}% fewer.")
    if any(a != "espo" for a in A):
        lines.append(f"At equal samples ({t['espo_budget']:,.0f}, ESPO's total): EpRet / EpCost "
                     + ", ".join(f"{a} {ms(A[a]['ep_ret_at_espo_budget'])[0]:.2f} / "
                                 f"{ms(A[a]['ep_cost_at_espo_budget'])[0]:.2f}" for a in A)
                     + ".")
    et = ms(e["wall_time_s"])[0]
    trpo_like = [a for a in TRUST_REGION if a in A]
    if trpo_like:
        bt = ms([v for a in trpo_like for v in A[a]["wall_time_s"]])[0]
        lines.append(f"Wall clock: ESPO {et:.0f}s per run vs {bt:.0f}s for the trust-region "
                     f"baselines ({', '.join(trpo_like)}: {(bt - et) / bt * 100:.1f}% less; "
                     "paper: 21-38% less)"
                     + (f", PPO-Lagrangian {ms(A['ppo_lag']['wall_time_s'])[0]:.0f}s"
                        if "ppo_lag" in A else "") + ".")
    return lines


def observations(task: str, t: dict[str, Any], epochs: int, steps: int) -> list[str]:
    """Factual sentences computed from the numbers (no hand-written claims).
    (epochs and steps are not used at present.)"""
    if "espo" not in t["algos"]:
        return ["ESPO was not run on this task."]
    return _espo_observations(task, t) + _final_observations(t) + _comparison_observations(t)


# --------------------------------------------------------------------------- main
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=None, help=f"default: {' '.join(TASKS)}")
    p.add_argument("--algos", nargs="+", default=None, help=f"default: {' '.join(ALGOS)}")
    p.add_argument("--seeds", nargs="+", type=int, default=None, help="default: 0 1 2")
    p.add_argument("--epochs", type=int, default=None, help="updates per run (default 60)")
    p.add_argument("--steps-per-epoch", type=int, default=None,
                   help="base sample size X (default 2000)")
    p.add_argument("--num-envs", action="append", default=[], metavar="TASK=N",
                   help="envs for TASK (repeatable; default per task: "
                        + ", ".join(f"{t}={n}" for t, n in NUM_ENVS.items()) + ")")
    p.add_argument("--jobs", type=int, default=2, help="training processes at once (default 2)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a setting for every run (repeatable), e.g. an ablation of the presets; "
                        "give it its own --out (run names do not carry it)")
    p.add_argument("--out", type=Path, default=None,
                   help=f"output folder (default {DEFAULT_OUT.relative_to(REPO)}; "
                        "--quick: .../quick)")
    p.add_argument("--continue", dest="continue_", action="store_true",
                   help="resume interrupted runs from their checkpoints (default: restart them)")
    p.add_argument("--status", action="store_true",
                   help="per run: updates and steps done, training time, ETA; then exit")
    p.add_argument("--report-only", action="store_true",
                   help="rebuild the report from the .mcap files in OUT/runs")
    p.add_argument("--variant", action="append", default=[], metavar="LABEL=DIR",
                   help="report beside these runs the complete runs of one algorithm from "
                        "another campaign's OUT (e.g. a --set ablation), as algorithm LABEL "
                        "(repeatable; the same tasks, seeds and budget)")
    p.add_argument("--quick", action="store_true",
                   help="smoke test: 1 seed, 4 epochs of X=400 (override with the options)")
    args = p.parse_args(argv)
    args.tasks = args.tasks or list(TASKS)
    args.algos = args.algos or list(ALGOS)
    args.seeds = args.seeds if args.seeds is not None else ([0] if args.quick else list(SEEDS))
    args.epochs = args.epochs or (4 if args.quick else 60)
    args.steps_per_epoch = args.steps_per_epoch or (400 if args.quick else 2000)
    args.out = args.out or (DEFAULT_OUT / "quick" if args.quick else DEFAULT_OUT)
    if args.jobs < 1:
        p.error("--jobs must be >= 1")
    envs = {t: NUM_ENVS.get(t, DEFAULT_NUM_ENVS) for t in args.tasks}
    for item in args.num_envs:
        task, sep, n = item.partition("=")
        if not sep or not n.strip().isdigit() or int(n) < 1:
            p.error(f"--num-envs wants TASK=N with N >= 1, got {item!r}")
        envs[task.strip()] = int(n)
    args.num_envs = envs
    variants = []
    for item in args.variant:
        label, sep, folder = item.partition("=")
        label = label.strip()
        if not sep or not label or label in ALGO_ORDER or not Path(folder).is_dir():
            p.error(f"--variant wants LABEL=DIR with a LABEL that is no algorithm's name and "
                    f"an existing campaign folder DIR, got {item!r}")
        variants.append((label, Path(folder)))
    args.variant = variants
    return args


def _this_command(argv: list[str] | None) -> str:
    """This invocation as a command line run from the repository root."""
    raw = sys.argv[1:] if argv is None else argv
    try:
        script = Path(__file__).resolve().relative_to(REPO)
    except ValueError:
        script = Path(__file__).resolve()
    return shlex.join([".venv/bin/python", str(script), *raw])


def _train(args: argparse.Namespace, out: Path, command: str) -> tuple[float, str]:
    """Runs the benchmark and stamps OUT/run_command.json; (wall seconds, load note)."""
    load_start = loadavg()
    t0 = time.perf_counter()
    run_benchmark(args, out / "runs")
    wall = time.perf_counter() - t0
    load_note = f"{load_start} at the start, {loadavg()} at the end of the training"
    out.mkdir(parents=True, exist_ok=True)
    stamp = out / "run_command.json"
    prev = json.loads(stamp.read_text()) if stamp.exists() else {}
    stamp.write_text(json.dumps({"command": command, "finished": _dt.datetime.now()
                                 .astimezone().isoformat(timespec="seconds"),
                                 "wall_s": wall, "load": load_note,
                                 "previous": prev or None}, indent=2) + "\n")
    return wall, load_note


def _stamped(out: Path) -> tuple[str | None, float | None, str]:
    """(command, wall seconds, load note) of the last benchmark that trained into OUT."""
    stamp = out / "run_command.json"
    if not stamp.exists():
        return None, None, ""
    stamped = json.loads(stamp.read_text())
    return stamped.get("command"), stamped.get("wall_s"), stamped.get("load", "")


def _load_record(runs_dir: Path, name: str) -> RunData:
    """A complete run from its records, its digest written (or confirmed) beside the report."""
    run_dir = runs_dir / name
    if not bag_files(run_dir):  # an earlier benchmark's NAME.mcap
        run = load_run(record_path(runs_dir, name))
        write_digest(runs_dir.parent, run, [record_path(runs_dir, name)], {})
        return run
    run, carried_records = load_folder(runs_dir, name)
    write_digest(runs_dir.parent, run, [*carried_records, *bag_files(run_dir)], _config(run_dir))
    drop_carried(runs_dir.parent, name)  # the finished run's digest holds those rows now
    return run


def _config(run_dir: Path) -> dict[str, Any]:
    cfg_path = run_dir / "config.json"
    return json.loads(cfg_path.read_text()) if cfg_path.exists() else {}


def carry_unfinished(args: argparse.Namespace, runs_dir: Path) -> list[RunData]:
    """Every requested run that is not finished: a folder's with a checkpoint is carried
    (OUT/digests: its rows up to the checkpoint and the checkpoint), so that --continue goes
    on from there on a machine that has only the repository; one that is only carried is
    read from there. Returns their rows so far, for the report's unfinished runs."""
    out, found = runs_dir.parent, []
    for task in args.tasks:
        for algo in args.algos:
            for seed in args.seeds:
                name = run_name(task, algo, seed, args.num_envs[task])
                state = run_state(runs_dir, name, args.epochs)
                run_dir = runs_dir / name
                if state == "carried":
                    found.append(load_digest(out, name, True)[0])
                elif state in ("resumable", "partial") and bag_files(run_dir) \
                        and _progress_rows(run_dir):
                    run, carried_records = load_folder(runs_dir, name)
                    found.append(run)
                    done = checkpoint_epoch(run_dir)
                    if state == "resumable" and done and any(r[EPOCH] < done for r in run.rows):
                        write_digest(out, run, [*carried_records, *bag_files(run_dir)],
                                     _config(run_dir),
                                     checkpoint=(run_dir / "checkpoint.safetensors", done))
    return found


def load_complete_runs(args: argparse.Namespace, runs_dir: Path
                       ) -> tuple[list[RunData], list[str]]:
    """The complete runs requested, from their records or, where a finished run's records
    are not on this machine, from its digest; and the names of the runs read from digests.
    The others are reported and left out."""
    runs, from_digests = [], []
    for task in args.tasks:
        for algo in args.algos:
            for seed in args.seeds:
                name = run_name(task, algo, seed, args.num_envs[task])
                state = run_state(runs_dir, name, args.epochs)
                if state == "complete":
                    runs.append(_load_record(runs_dir, name))
                elif state == "digest":
                    runs.append(load_digest(runs_dir.parent, name)[0])
                    from_digests.append(name)
                else:
                    say(f"report: {name} is {state}; left out")
    return runs, from_digests


def _campaign_settings(run: RunData) -> list[str]:
    """The run's --set items beyond those every benchmark run gets (train_command's own)."""
    words = shlex.split(run.meta.get("command_line", ""))
    items = [b for a, b in zip(words, words[1:]) if a == "--set"]
    return [i for i in items if i.partition("=")[0] not in BENCH_SETTINGS]


def variant_runs(args: argparse.Namespace, label: str, folder: Path
                 ) -> tuple[list[RunData], str, list[str]]:
    """The complete runs under FOLDER/runs of one algorithm, relabelled LABEL, what their
    settings change against the preset (their --set options), and those read from digests."""
    runs_dir = folder.resolve() / "runs"
    found = sorted({algo for algo in ALGO_ORDER for task in args.tasks for seed in args.seeds
                    if run_state(runs_dir, run_name(task, algo, seed, args.num_envs[task]),
                                 args.epochs) in ("complete", "digest")})
    if len(found) != 1:
        raise SystemExit(f"--variant {label}={folder}: wanted the complete runs of one "
                         f"algorithm for these tasks, seeds and budget, found "
                         f"{', '.join(found) or 'none'}")
    sub = argparse.Namespace(**{**vars(args), "algos": found})
    runs, from_digests = load_complete_runs(sub, runs_dir)
    settings = sorted({item for r in runs for item in _campaign_settings(r)})
    for r in runs:
        r.meta["algo"] = label
    return (runs, f"{label} = {found[0]} with {', '.join(settings) or 'no --set'} ({folder})",
            from_digests)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    out: Path = args.out.resolve()
    if args.status:
        show_status(args, out / "runs")
        return 0
    command = _this_command(argv)
    if not args.report_only:
        wall, load_note = _train(args, out, command)
        run_command: str | None = command
    else:
        run_command, wall, load_note = _stamped(out)
    runs, from_digests = load_complete_runs(args, out / "runs")
    say(f"report: {len(runs) - len(from_digests)} run(s) read from their MCAP records, "
        f"{len(from_digests)} from their digests ({out / 'digests'})")
    variant_notes = []
    for label, folder in args.variant:
        extra, note, extra_digests = variant_runs(args, label, folder)
        runs += extra
        variant_notes.append(note)
        from_digests += extra_digests
    unfinished = [unfinished_run(run, args.epochs)
                  for run in carry_unfinished(args, out / "runs")]
    if not runs:
        if not unfinished:
            raise SystemExit(f"no run with recorded updates under {out / 'runs'}")
        (out / "README.md").write_text("\n".join([
            "# Sample efficiency: no run finished yet\n", f"- Report command: `{command}`\n",
            *_unfinished_section(unfinished)]))
        say(f"report: wrote {out / 'README.md'} (unfinished runs only)")
        return 0
    res = write_report(out, runs, command, run_command, wall, load_note, unfinished,
                       variant_notes, from_digests)
    plot_tasks(out, runs, res)
    say(f"report: wrote {out / 'README.md'}, {out / 'results.json'} and "
        f"{', '.join(f'{t}.png' for t in res)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
