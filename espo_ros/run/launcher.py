"""``espo train`` in ROS mode: sim node(s), learner and recorder as separate processes.

The Python counterpart of launch/train.launch.py for machines without ros2launch: the same
executables with the same parameters, in an isolated ROS domain with localhost-only
discovery. Ctrl-C is passed on; every wait is bounded; the exit code is the learner's.
"""

from __future__ import annotations

import ctypes
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from espo_ros.config import TrainConfig
from espo_ros.contract import DEFAULT_NAMESPACE, EXIT_INTERRUPTED, EXIT_OK, RECORDING_REPORT
from espo_ros.record.metadata import run_metadata
from espo_ros.record.reader import inspect
from espo_ros.run.folder import (
    new_recording_path,
    print_run_summary,
    resolve_checkpoint,
    run_folder_for,
)

NAMESPACE = DEFAULT_NAMESPACE
STOP_TIMEOUT = 15.0


def executable(name: str) -> list[str]:
    """The installed executable that `ros2 run espo_ros <name>` runs, else its module."""
    installed = Path(sys.prefix) / "lib" / "espo_ros" / name
    if installed.exists():
        return [str(installed)]
    module = {"recorder_node": "recorder_node.recorder_node"}.get(name, f"{name}.{name}")
    return [sys.executable, "-m", module]


def split_envs(num_envs: int, sim_nodes: int) -> list[tuple[int, int]]:
    """(num_envs, env_index_offset) per sim node; the first sims take any remainder."""
    if sim_nodes < 1 or sim_nodes > num_envs:
        raise ValueError(f"--sim-nodes {sim_nodes} is invalid: expected 1 <= sim-nodes <= "
                         f"num_envs ({num_envs})")
    base, extra = divmod(num_envs, sim_nodes)
    out, offset = [], 0
    for k in range(sim_nodes):
        n = base + (1 if k < extra else 0)
        out.append((n, offset))
        offset += n
    return out


def sim_namespaces(sim_nodes: int) -> list[str]:
    return [NAMESPACE] if sim_nodes == 1 else [f"{NAMESPACE}/sim{k}" for k in range(sim_nodes)]


def ros_environment() -> dict[str, str]:
    """This run's environment: its own ROS domain unless one is set, localhost discovery."""
    env = dict(os.environ)
    if not env.get("ROS_DOMAIN_ID"):
        env["ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(1, 100))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def ros_list(values: list[str]) -> str:
    """A string list as a `-p name:=value` argument (YAML flow style)."""
    return yaml.safe_dump(values, default_flow_style=True).strip()


def sim_command(cfg: TrainConfig, namespace: str, num_envs: int, offset: int,
                publish_clock: bool) -> list[str]:
    return [*executable("sim_node"), "--ros-args", "-r", f"__ns:={namespace}",
            "-p", f"task:={cfg.task}", "-p", f"num_envs:={num_envs}",
            "-p", f"seed:={cfg.seed}", "-p", f"env_index_offset:={offset}",
            "-p", f"publish_clock:={'true' if publish_clock else 'false'}",
            "-p", "idle_timeout:=600.0"]


def learner_command(config_file: Path, run_dir: Path, namespaces: list[str],
                    step_timeout: float, resume: str | Path | None,
                    wait_for_recorder: bool = False) -> list[str]:
    cmd = [*executable("learner_node"), "--ros-args", "-r", f"__ns:={NAMESPACE}",
           "-p", f"config_file:={config_file}", "-p", f"run_dir:={run_dir}",
           "-p", f"sim_namespaces:={ros_list(namespaces)}",
           "-p", f"step_timeout:={float(step_timeout)}",
           "-p", f"wait_for_recorder:={'true' if wait_for_recorder else 'false'}"]
    if resume:
        cmd += ["-p", f"resume:={resolve_checkpoint(resume)}"]
    return cmd


def recorder_command(path: Path, namespaces: list[str], meta_file: Path) -> list[str]:
    return [*executable("recorder_node"), "--ros-args", "-r", f"__ns:={NAMESPACE}",
            "-p", f"output:={path}", "-p", f"metadata_file:={meta_file}",
            "-p", f"sim_namespaces:={ros_list(namespaces)}"]


def _detached_child() -> None:
    """preexec_fn of sims and recorder: out of the terminal's process group (the launcher
    stops them, after the learner, so the recorder sees the learner's last messages) and
    sent SIGINT by the kernel if the launcher dies, so nothing is left running."""
    os.setsid()
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGINT)  # PR_SET_PDEATHSIG


def _foreground_child() -> None:
    """preexec_fn of the learner: stays in the terminal's group, dies with the launcher."""
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGINT)


def stop(procs: list[subprocess.Popen], timeout: float = STOP_TIMEOUT,
         already_interrupted: bool = False) -> None:
    """SIGINT (clean shutdown, files finished), then SIGTERM, then SIGKILL; all bounded.

    ``already_interrupted``: the processes got the terminal's SIGINT themselves; a second
    one would cut their clean shutdown short, so only wait before escalating.
    """
    steps = ((None if already_interrupted else signal.SIGINT, timeout),
             (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0))
    for sig, wait in steps:
        alive = [p for p in procs if p.poll() is None]
        if not alive:
            return
        for p in alive:
            if sig is not None:
                p.send_signal(sig)
        deadline = time.monotonic() + wait
        for p in alive:
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass


def recording_outcome(path: Path) -> str:
    """What the record says about itself: the recorder's own loss report (espo_recording)."""
    if not path.exists():
        return f"espo: no record was written to {path}"
    info = inspect(path)
    report = info.metadata.get(RECORDING_REPORT)
    if not info.complete or report is None:
        return (f"espo: the record {path} is incomplete (the recorder did not finish it); "
                f"repair a copy with `espo recover {path} -o FIXED.mcap`")
    lost = [f"{topic}: {line}" for topic, line in sorted(report.items())
            if "missing_in_sequence=0" not in line]
    return (f"espo: recorded {len(report)} topics to {path}"
            + (f"; LOST MESSAGES: {'; '.join(lost)}" if lost else ", nothing lost"))


def launch_training(cfg: TrainConfig, run_dir: Path, resume: str | Path | None = None,
                    sim_nodes: int = 1, record: bool = True, step_timeout: float = 10.0,
                    recording_path: Path | None = None) -> int:
    run_dir = Path(run_dir).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    layout = split_envs(cfg.num_envs, sim_nodes)
    namespaces = sim_namespaces(sim_nodes)
    env = ros_environment()
    config_file = run_dir / "train_config.yaml"
    config_file.write_text(yaml.safe_dump(
        {k: v for k, v in cfg.to_dict().items() if k != "preset"}, sort_keys=False))
    print(f"espo: training {cfg.algo} on {cfg.task} over ROS 2 (ROS_DOMAIN_ID="
          f"{env['ROS_DOMAIN_ID']}, {sim_nodes} sim node(s), {cfg.num_envs} envs); "
          f"run folder {run_dir}", flush=True)

    helpers: list[subprocess.Popen] = []
    logs = []
    learner = None
    try:
        for k, ((n, offset), ns) in enumerate(zip(layout, namespaces)):
            log = open(run_dir / f"sim{k}.log", "w")
            logs.append(log)
            helpers.append(subprocess.Popen(sim_command(cfg, ns, n, offset, k == 0), env=env,
                                            stdout=log, stderr=subprocess.STDOUT,
                                            preexec_fn=_detached_child))
        if record:
            path = Path(recording_path or new_recording_path(run_dir)).resolve()
            meta_file = run_dir / "run_metadata.json"
            meta_file.write_text(json.dumps(run_metadata(cfg, "ros", sys.argv)))
            log = open(run_dir / "recorder.log", "w")
            logs.append(log)
            recorder = subprocess.Popen(recorder_command(path, namespaces, meta_file),
                                        env=env, stdout=log, stderr=subprocess.STDOUT,
                                        preexec_fn=_detached_child)
            helpers.append(recorder)
            print(f"espo: recording to {path}", flush=True)
            # No wait here: the learner (wait_for_recorder) starts stepping only once the
            # recorder has subscribed to every run topic, and gives up after its timeout.
        learner = subprocess.Popen(
            learner_command(config_file, run_dir, namespaces, step_timeout, resume,
                            wait_for_recorder=record), env=env,
            preexec_fn=_foreground_child)
        code = learner.wait()
    except KeyboardInterrupt:
        # The terminal sent SIGINT to the whole group; give the learner time to finish.
        code = EXIT_INTERRUPTED
        if learner is not None:
            stop([learner], already_interrupted=True)
    finally:
        stop(helpers)
        for log in logs:
            log.close()
    if record:
        print(recording_outcome(path), flush=True)
    if code not in (EXIT_OK, EXIT_INTERRUPTED):
        print(f"espo: learner exited with status {code}; sim logs in {run_dir}",
              file=sys.stderr)
    return code


def train_ros(cfg: TrainConfig, out: str | Path | None = None,
              resume: str | Path | None = None, sim_nodes: int = 1, record: bool = True,
              step_timeout: float = 10.0) -> int:
    run_dir = run_folder_for(cfg, out, resume)
    mcap = new_recording_path(run_dir) if record else None
    code = launch_training(cfg, run_dir=run_dir, resume=resume, sim_nodes=sim_nodes,
                           record=record, step_timeout=step_timeout, recording_path=mcap)
    print_run_summary(run_dir, mcap)
    return code
