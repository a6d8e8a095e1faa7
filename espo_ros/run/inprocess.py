"""``espo train --inprocess``: the trainer with envs in this process, recorded like a ROS run.

The MCAP record holds the same topics, schemas, QoS, type hashes and message bytes as a ROS-mode
record: the field values come from the builders the nodes use (:mod:`espo_ros.record.fields`)
and are CDR-encoded by the codec the nodes publish with (:mod:`espo_ros.wire.cdr`), exactly
as Fast DDS puts them on the wire. No rclpy, no espo_msgs, no DDS. As in ROS mode, steps and
the spec are stamped with sim time (dt per vector step, across resets) and each step has its
``/clock``; the run's metadata is on learner/run_info too, with session 0 (an in-process
run has none).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from espo_ros.algo.state import FORMAT, policy_payload
from espo_ros.algo.trainer import Metrics, Trainer
from espo_ros.config import TrainConfig
from espo_ros.contract import (
    CLOCK,
    DEFAULT_NAMESPACE,
    LEARNER_COMMAND,
    LEARNER_POLICY,
    LEARNER_RUN_INFO,
    LEARNER_STATS,
    RECORDING_REPORT,
    RUN_METADATA,
    SIM_SPEC,
    SIM_TRANSITIONS,
    Topic,
    in_namespace,
    run_topics,
)
from espo_ros.envs.checked_env import CheckedVectorEnv
from espo_ros.envs.groups import describe_groups
from espo_ros.envs.vector_env import SafeVectorEnv, VectorStep
from espo_ros.record.bag import finish_record
from espo_ros.record.fields import (
    clock_fields,
    command_fields,
    policy_fields,
    run_info_fields,
    spec_fields,
    stats_fields,
    step_fields,
)
from espo_ros.record.loss_report import report_line
from espo_ros.record.metadata import run_metadata
from espo_ros.record.qos import qos_profiles_yaml
from espo_ros.record.type_hash import type_hash
from espo_ros.record.writer import RunRecorder
from espo_ros.run.folder import RunFolder, new_recording_path, print_run_summary, run_folder_for
from espo_ros.run.run_lock import hold_run_folder
from espo_ros.run.session import run_training
from espo_ros.wire.cdr import CODEC

NAMESPACE = DEFAULT_NAMESPACE
SIM_ID = in_namespace(NAMESPACE, "sim_node")
"""The sim_id a ROS-mode run's single sim node has."""
LEARNER_ID = in_namespace(NAMESPACE, "learner_node")
"""The learner_id a ROS-mode run's learner has."""
FLUSH_PERIOD_S = 1.0
"""Same flush period as the recorder node."""


class RecordingVectorEnv:
    """Wraps the in-process env; writes every command and step as ROS mode's topics would."""

    def __init__(self, env: SafeVectorEnv, recorder: InprocessRecorder):
        self.env = env
        self.recorder = recorder
        self.num_envs, self.obs_dim, self.act_dim = env.num_envs, env.obs_dim, env.act_dim
        self.action_low, self.action_high = env.action_low, env.action_high
        self.max_episode_steps = env.max_episode_steps
        self.objectives = env.objectives  # a multi-objective task's reward names
        self.step_index = 0
        self.sim_id = SIM_ID
        self.sim_time_ns = 0  # advances by dt per vector step, across resets (as the sim node)
        self._dt_ns = round(env.dt * 1e9)

    def reset(self, seed: int) -> np.ndarray:
        obs = self.env.reset(seed)
        self.recorder.write(SIM_SPEC, spec_fields(self.env, seed, self.sim_id, self.sim_time_ns))
        return obs

    def step(self, actions: np.ndarray) -> VectorStep:
        return self.step_range(0, self.num_envs, actions)

    def step_range(self, first: int, count: int, actions: np.ndarray) -> VectorStep:
        """One group step, recorded as the sim node records it: one command and one StepBatch
        per group step in one sequence; sim time (and /clock) advance with the group of env 0."""
        actions = np.asarray(actions, dtype=np.float64).reshape(count, self.act_dim)
        self.recorder.write(LEARNER_COMMAND, command_fields(actions, self.step_index,
                                                            first_env=first))
        step = self.env.step_range(first, count, actions)
        if first == 0:
            self.sim_time_ns += self._dt_ns
        self.recorder.write(SIM_TRANSITIONS, step_fields(step, self.step_index, self.sim_id,
                                                         self.sim_time_ns, first_env=first))
        if first == 0:
            self.recorder.write(CLOCK, clock_fields(self.sim_time_ns))
        self.step_index += 1
        return step

    def close(self) -> None:
        self.env.close()


class InprocessRecorder:
    """Owns the RunRecorder of an in-process run (a context manager: always finished).

    Channels are registered on their first message, with the contract's QoS and type hash.
    """

    def __init__(self, path: Path, metadata: dict[str, str]):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.topics: dict[str, Topic] = {t.name: t for t in run_topics([NAMESPACE])}
        self.channels: dict[str, int] = {}
        self.writer = RunRecorder(self.path, metadata={RUN_METADATA: {
            **metadata, "session_id": f"{0:016x}", "learner_id": LEARNER_ID}})
        self._last_flush = time.monotonic()
        self.write(LEARNER_RUN_INFO, run_info_fields(metadata, 0, LEARNER_ID, False,
                                                     time.time_ns()))

    def _channel(self, topic: Topic) -> int:
        cid = self.channels.get(topic.name)
        if cid is None:
            cid = self.writer.add_channel(topic.name, topic.type_name,
                                          qos_profiles_yaml([topic.qos]),
                                          type_hash(topic.type_name))
            self.channels[topic.name] = cid
        return cid

    def write(self, relative: str, fields: dict[str, Any]) -> None:
        """Encode ``fields`` as the message type of topic ``relative`` and append it."""
        topic = self.topics[in_namespace(NAMESPACE, relative)]
        data = CODEC.encode(topic.type_name, fields)
        now = time.time_ns()
        self.writer.write(self._channel(topic), data, now, now)
        if time.monotonic() - self._last_flush > FLUSH_PERIOD_S:
            self.writer.flush()
            self._last_flush = time.monotonic()

    def write_update(self, row: Metrics, trainer: Trainer) -> None:
        """The update's stats and the latched policy (stamped with wall time, as the
        learner node does); fsync'd, so a crash keeps every finished update."""
        self.write(LEARNER_STATS, stats_fields(row, time.time_ns()))
        self.write(LEARNER_POLICY, policy_fields(trainer.epoch, FORMAT, policy_payload(trainer),
                                                 time.time_ns()))
        self.writer.flush_and_fsync()

    def __enter__(self) -> InprocessRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish()

    def finish(self) -> None:
        if not self.writer.finished:
            counts = self.writer.message_counts
            self.writer.add_metadata(RECORDING_REPORT, {
                t: report_line(n, n, 0) for t, n in counts.items()})
            finish_record(self.writer)  # and the run folder's metadata.yaml


def train_inprocess(cfg: TrainConfig, out: str | Path | None = None,
                    resume: str | Path | None = None, record: bool = True) -> int:
    path = run_folder_for(cfg, out, resume)
    lock = hold_run_folder(path)  # before anything is written into the folder
    try:
        return _train_locked(cfg, path, resume, record)
    finally:
        os.close(lock)


def _train_locked(cfg: TrainConfig, path: Path, resume: str | Path | None,
                  record: bool) -> int:
    # Checked as a sim's answers are over ROS: a NaN from the env stops the run in one line.
    env = CheckedVectorEnv(SafeVectorEnv(cfg.task, cfg.num_envs, env_module=cfg.env_module,
                                         model=cfg.model))
    folder = RunFolder(path, cfg, resume=resume is not None)
    print(f"espo: training {cfg.algo} on {cfg.task} in-process ({cfg.num_envs} envs, "
          f"{describe_groups(cfg.groups, cfg.num_envs)}); run folder {path}", flush=True)
    if not record:
        trainer = Trainer(cfg, env)
        try:
            run_training(trainer, folder, resume)
        finally:
            env.close()
    else:
        mcap = new_recording_path(path)
        print(f"espo: recording to {mcap}", flush=True)
        with InprocessRecorder(mcap, run_metadata(cfg, "inprocess")) as recorder:
            recorded_env = RecordingVectorEnv(env, recorder)
            trainer = Trainer(cfg, recorded_env)
            try:
                run_training(trainer, folder, resume,
                             [lambda row: recorder.write_update(row, trainer)])
            finally:
                recorded_env.close()
    print_run_summary(path, mcap if record else None)
    return 0
