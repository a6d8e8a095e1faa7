"""``espo train --inprocess``: the trainer with envs in this process, recorded like a ROS run.

The MCAP record holds the same topics and messages as in ROS mode.

No DDS is involved: the messages are built with the same converters as the nodes and
serialised by rclpy's CDR serialiser, so the files are byte-compatible with ROS-mode ones.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from espo_msgs.msg import EnvSpec
from rclpy.serialization import serialize_message

from espo_ros.algo.trainer import Metrics, Trainer
from espo_ros.config import TrainConfig
from espo_ros.contract import (
    DEFAULT_NAMESPACE,
    LEARNER_COMMAND,
    LEARNER_POLICY,
    LEARNER_STATS,
    RECORDING_REPORT,
    RUN_METADATA,
    SIM_SPEC,
    SIM_TRANSITIONS,
    in_namespace,
    run_topics,
)
from espo_ros.envs.vector_env import SafeVectorEnv, VectorStep
from espo_ros.record.metadata import run_metadata
from espo_ros.record.qos import qos_profiles_yaml
from espo_ros.record.writer import RunRecorder
from espo_ros.ros.convert import command_msg, f64, policy_msg, stats_msg, step_to_msg
from espo_ros.run.folder import RunFolder, new_recording_path, print_run_summary, run_folder_for
from espo_ros.run.session import run_training

NAMESPACE = DEFAULT_NAMESPACE


class RecordingVectorEnv:
    """Wraps the in-process env; writes every command and step as ROS mode's topics would."""

    def __init__(self, env: SafeVectorEnv, recorder: InprocessRecorder):
        self.env = env
        self.recorder = recorder
        self.num_envs, self.obs_dim, self.act_dim = env.num_envs, env.obs_dim, env.act_dim
        self.action_low, self.action_high = env.action_low, env.action_high
        self.max_episode_steps = env.max_episode_steps
        self.step_index = 0
        self.sim_id = f"{NAMESPACE}/sim_node"

    def reset(self, seed: int) -> np.ndarray:
        obs = self.env.reset(seed)
        self.recorder.write_spec(self.env, seed)
        return obs

    def step(self, actions: np.ndarray) -> VectorStep:
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, self.act_dim)
        self.recorder.write(LEARNER_COMMAND, command_msg(actions, self.step_index))
        step = self.env.step(actions)
        msg = step_to_msg(step, self.step_index, self.sim_id)
        self.recorder.write(SIM_TRANSITIONS, msg)
        self.step_index += 1
        return step

    def close(self) -> None:
        self.env.close()


class InprocessRecorder:
    """Owns the RunRecorder of an in-process run (a context manager: always finished)."""

    def __init__(self, path: Path, cfg: TrainConfig, metadata: dict[str, str]):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.writer = RunRecorder(self.path, metadata={RUN_METADATA: metadata})
        self.channels = {}
        for topic in run_topics([NAMESPACE]):
            self.channels[topic.name] = (topic, None)
        self._last_flush = time.monotonic()

    def _channel(self, name: str) -> int:
        topic, cid = self.channels[name]
        if cid is None:
            cid = self.writer.add_channel(topic.name, topic.type_name,
                                          qos_profiles_yaml([topic.qos]))
            self.channels[name] = (topic, cid)
        return cid

    def write(self, relative: str, msg) -> None:
        name = in_namespace(NAMESPACE, relative)
        now = time.time_ns()
        self.writer.write(self._channel(name), serialize_message(msg), now, now)
        if time.monotonic() - self._last_flush > 1.0:  # same flush period as the node
            self.writer.flush()
            self._last_flush = time.monotonic()

    def write_spec(self, env: SafeVectorEnv, seed: int) -> None:
        msg = EnvSpec(task=env.task, sim_id=f"{NAMESPACE}/sim_node", num_envs=env.num_envs,
                      obs_dim=env.obs_dim, act_dim=env.act_dim, dt=env.dt,
                      max_episode_steps=env.max_episode_steps,
                      cost_limit_hint=env.spec.default_cost_limit, seed=seed,
                      env_index_offset=env.env_index_offset,
                      cost_description=env.spec.cost_description)
        msg.action_low, msg.action_high = f64(env.action_low), f64(env.action_high)
        self.write(SIM_SPEC, msg)

    def write_update(self, row: Metrics, trainer: Trainer) -> None:
        self.write(LEARNER_STATS, stats_msg(row))
        self.write(LEARNER_POLICY, policy_msg(trainer))
        self.writer.flush_and_fsync()

    def __enter__(self) -> InprocessRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.finish()

    def finish(self) -> None:
        if not self.writer.finished:
            counts = self.writer.message_counts
            self.writer.add_metadata(RECORDING_REPORT, {
                t: f"received={n} written={n} missing_in_sequence=0" for t, n in counts.items()})
            self.writer.finish()


def train_inprocess(cfg: TrainConfig, out: str | Path | None = None,
                    resume: str | Path | None = None, record: bool = True) -> int:
    path = run_folder_for(cfg, out, resume)
    env = SafeVectorEnv(cfg.task, cfg.num_envs)
    folder = RunFolder(path, cfg, resume=resume is not None)
    print(f"espo: training {cfg.algo} on {cfg.task} in-process, run folder {path}",
          flush=True)
    if not record:
        trainer = Trainer(cfg, env)
        try:
            run_training(trainer, folder, resume)
        finally:
            env.close()
    else:
        mcap = new_recording_path(path)
        print(f"espo: recording to {mcap}", flush=True)
        with InprocessRecorder(mcap, cfg, run_metadata(cfg, "inprocess")) as recorder:
            recorded_env = RecordingVectorEnv(env, recorder)
            trainer = Trainer(cfg, recorded_env)
            try:
                run_training(trainer, folder, resume,
                             [lambda row: recorder.write_update(row, trainer)])
            finally:
                recorded_env.close()
    print_run_summary(path, mcap if record else None)
    return 0
