"""The ``espo_run`` metadata record: what a run was (settings, versions, commit, machine).

Shared by the recorder node (ROS mode) and the in-process recorder, so both modes give
files that `espo info/report/replay/eval` read alike. The topics themselves are the
contract's (:func:`espo_ros.contract.run_topics`).
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import subprocess
import sys
import time
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

from espo_ros.config import TrainConfig
from espo_ros.float_kernels import FLOAT_KERNELS


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo on Linux), else what platform says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=5, cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() if out.returncode == 0 else "unknown"
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for dist in ("espo_ros", "torch", "mujoco", "gymnasium", "numpy", "mcap", "safetensors",
                 "ros-jazzy-rclpy"):
        try:
            out[dist] = importlib_metadata.version(dist)
        except importlib_metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def run_metadata(cfg: TrainConfig, transport: str, command_line: list[str] | None = None,
                 extra: dict[str, str] | None = None) -> dict[str, str]:
    """The ``espo_run`` metadata record: everything needed to know what this run was."""
    settings = cfg.to_dict()
    return {
        "task": cfg.task, "algo": cfg.algo, "seed": str(cfg.seed),
        "cost_limit": repr(cfg.cost_limit), "epochs": str(cfg.epochs),
        "steps_per_epoch": str(cfg.steps_per_epoch), "num_envs": str(cfg.num_envs),
        "sample_timing": cfg.sample_timing, "transport": transport,
        "config": json.dumps(settings, default=str),
        "versions": json.dumps(versions()),
        "git_commit": _git_commit(),
        # What decides the floats beyond the seed (espo_ros/__init__.py): the kernels asked for.
        "float_kernels": json.dumps({k: os.environ.get(k, "") for k in FLOAT_KERNELS}),
        "cpu": cpu_model(),
        "command_line": shlex.join(command_line if command_line is not None else sys.argv),
        "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        **(extra or {}),
    }


def omnisafe_config(settings: dict) -> dict:
    """config.json as OmniSafe's plotter reads it (exp_name, algo, algo_cfgs.steps_per_epoch)
    next to every espo setting. Its plotter puts epoch * steps_per_epoch on the x axis, which
    ignores ESPO's varying sample counts: plot against TotalEnvSteps for those."""
    return {**settings, "exp_name": f"{settings.get('algo')}-{settings.get('task')}",
            "env_id": settings.get("task"),
            "algo_cfgs": {"steps_per_epoch": settings.get("steps_per_epoch")}}


def metadata_of_run_info(metadata_json: str, session_id: int, learner_id: str,
                         base: dict[str, str] | None = None) -> dict[str, str]:
    """The ``espo_run`` record of a RunInfo: its metadata (or ``base``, a launcher's file,
    which knows the run better) with the session and learner added.

    Raises:
        ValueError: ``metadata_json`` is not a JSON object.
    """
    try:
        meta = json.loads(metadata_json)
    except json.JSONDecodeError as err:
        raise ValueError(f"run info metadata_json is not JSON: {err}") from None
    if not isinstance(meta, dict):
        raise ValueError("run info metadata_json is not a JSON object: expected "
                         "{\"task\": ..., ...}")
    out = {str(k): str(v) for k, v in (base if base is not None else meta).items()}
    out.update(session_id=f"{session_id:016x}", learner_id=learner_id)
    return out


def run_session(meta: dict[str, str]) -> int | None:
    """The run's session id of an ``espo_run`` record (None: a record that names none)."""
    try:
        return int(meta["session_id"], 16)
    except (KeyError, TypeError, ValueError):
        return None


def of_the_run(msg: Any, session: int | None) -> bool:
    """Whether a decoded learner output (UpdateStats, PolicyCheckpoint) is the run's own by
    its session id. True where either side names none: a record that names no session, or
    a message of a definition from before the outputs carried one (older records)."""
    got = getattr(msg, "session_id", None)
    return session is None or got is None or int(got) == session
