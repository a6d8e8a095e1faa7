"""What a run's MCAP record holds: topics, their types and QoS, and the run metadata.

Shared by the recorder node (ROS mode) and the in-process recorder, so both modes give
files that `espo info/report/replay/eval` read alike.
"""

from __future__ import annotations

import json
import platform
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from importlib import metadata as importlib_metadata
from pathlib import Path

from espo_ros.config import TrainConfig
from espo_ros.recording import QosProfile, qos_profiles_yaml

RUN_METADATA = "espo_run"
RECORDING_REPORT = "espo_recording"
STATS_TOPIC = "/espo/learner/stats"
POLICY_TOPIC = "/espo/learner/policy"

RELIABLE = QosProfile(reliability="reliable", durability="volatile", depth=1000)
LATCHED = QosProfile(reliability="reliable", durability="transient_local", depth=1)
STATS = QosProfile(reliability="reliable", durability="volatile", depth=1000)


@dataclass(frozen=True)
class RecordedTopic:
    name: str
    type_name: str  # pkg/msg/Type
    qos: QosProfile

    @property
    def qos_yaml(self) -> str:
        return qos_profiles_yaml([self.qos])


def message_class(type_name: str):
    """``espo_msgs/msg/StepBatch`` -> the generated class (imported on demand)."""
    import importlib

    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def run_topics(sim_namespaces: list[str]) -> list[RecordedTopic]:
    """The topics of a run with sims in ``sim_namespaces`` (learner in /espo)."""
    topics = []
    for ns in sim_namespaces:
        ns = ns.rstrip("/")
        topics += [RecordedTopic(f"{ns}/sim/spec", "espo_msgs/msg/EnvSpec", LATCHED),
                   RecordedTopic(f"{ns}/sim/transitions", "espo_msgs/msg/StepBatch", RELIABLE),
                   RecordedTopic(f"{ns}/learner/command", "espo_msgs/msg/CommandBatch",
                                 RELIABLE)]
    topics += [RecordedTopic(STATS_TOPIC, "espo_msgs/msg/UpdateStats", STATS),
               RecordedTopic(POLICY_TOPIC, "espo_msgs/msg/PolicyCheckpoint", LATCHED),
               RecordedTopic("/clock", "rosgraph_msgs/msg/Clock", RELIABLE),
               RecordedTopic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", RELIABLE)]
    return topics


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
        "command_line": shlex.join(command_line if command_line is not None else sys.argv),
        "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        **(extra or {}),
    }


class GapTracker:
    """Counts messages per topic and gaps in their sequence numbers (step index, epoch)."""

    def __init__(self) -> None:
        self.received: dict[str, int] = {}
        self.last: dict[str, int] = {}
        self.missing: dict[str, int] = {}

    def count(self, topic: str) -> None:
        self.received[topic] = self.received.get(topic, 0) + 1

    def sequence(self, topic: str, index: int) -> None:
        last = self.last.get(topic)
        if last is not None and index > last + 1:
            self.missing[topic] = self.missing.get(topic, 0) + index - last - 1
        self.last[topic] = index if last is None else max(last, index)

    def report(self, written: dict[str, int]) -> dict[str, str]:
        out = {}
        for topic in sorted(set(self.received) | set(written)):
            out[topic] = (f"received={self.received.get(topic, 0)} "
                          f"written={written.get(topic, 0)} "
                          f"missing_in_sequence={self.missing.get(topic, 0)}")
        return out
