"""The MCAP record of an in-process run: the same topics and messages as in ROS mode.

No DDS is involved: the messages are built with the same converters as the nodes and
serialised by rclpy's CDR serialiser, so the files are byte-compatible with ROS-mode ones.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import espo_ros.ros  # noqa: F401  (AMENT_PREFIX_PATH for the .msg definitions)
from espo_msgs.msg import EnvSpec
from rclpy.serialization import serialize_message

from espo_ros.config import TrainConfig
from espo_ros.recording import RunRecorder
from espo_ros.ros.convert import command_msg, f64, policy_msg, stats_msg, step_to_msg
from espo_ros.run_record import (POLICY_TOPIC, RECORDING_REPORT, RUN_METADATA, STATS_TOPIC,
                                 run_topics)
from espo_ros.trainer import Metrics, Trainer
from espo_ros.vector_env import SafeVectorEnv, VectorStep

NAMESPACE = "/espo"


class RecordingVectorEnv:
    """Wraps the in-process env; writes every command and step as ROS mode's topics would."""

    def __init__(self, env: SafeVectorEnv, recorder: "InprocessRecorder"):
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
        self.recorder.write("learner/command", command_msg(actions, self.step_index))
        step = self.env.step(actions)
        msg = step_to_msg(step, self.step_index, self.sim_id)
        self.recorder.write("sim/transitions", msg)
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
            cid = self.writer.add_channel(topic.name, topic.type_name, topic.qos_yaml)
            self.channels[name] = (topic, cid)
        return cid

    def write(self, relative: str, msg) -> None:
        name = relative if relative.startswith("/") else f"{NAMESPACE}/{relative}"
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
        self.write("sim/spec", msg)

    def write_update(self, row: Metrics, trainer: Trainer) -> None:
        self.write(STATS_TOPIC, stats_msg(row))
        self.write(POLICY_TOPIC, policy_msg(trainer))
        self.writer.flush_and_fsync()

    def __enter__(self) -> "InprocessRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.finish()

    def finish(self) -> None:
        if not self.writer.finished:
            counts = self.writer.message_counts
            self.writer.add_metadata(RECORDING_REPORT, {
                t: f"received={n} written={n} missing_in_sequence=0" for t, n in counts.items()})
            self.writer.finish()
