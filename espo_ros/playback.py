"""Using a run's MCAP record: evaluate its last policy, replay it on ROS 2.

Evaluation is ROS-free: the policy message is decoded by mcap_ros2 (not rclpy) and its
safetensors payload is parsed as data, never unpickled.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from espo_ros.checkpoint import CheckpointError, decode_checkpoint
from espo_ros.config import build_config
from espo_ros.networks import GaussianPolicy, RunningNormalizer
from espo_ros.recording import IncompleteRecordingError, inspect
from espo_ros.run_record import POLICY_TOPIC, message_class
from espo_ros.vector_env import SafeVectorEnv


def require_complete(path: str | Path) -> None:
    info = inspect(path)
    if not info.complete:
        raise IncompleteRecordingError(
            f"{path} is incomplete (the recorder was killed?): run "
            f"`espo recover {path} -o FIXED.mcap` first")


def last_policy(path: str | Path) -> tuple[dict[str, torch.Tensor], dict]:
    """The last PolicyCheckpoint of a record: (tensors, metadata with the run config)."""
    require_complete(path)
    data = None
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=[POLICY_TOPIC]):
            data = bytes(msg.data)
    if data is None:
        raise CheckpointError(f"{path} holds no {POLICY_TOPIC} message: nothing to evaluate")
    return decode_checkpoint(data, source=f"{path}:{POLICY_TOPIC}")


@dataclass
class EvalResult:
    returns: list[float]
    costs: list[float]
    lengths: list[int]
    cost_limit: float

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.returns))

    @property
    def mean_cost(self) -> float:
        return float(np.mean(self.costs))


def evaluate(path: str | Path, episodes: int = 5, seed: int = 10_000,
             deterministic: bool = True) -> EvalResult:
    """Runs ``episodes`` episodes of the record's task with its last policy (mean action)."""
    if episodes < 1:
        raise ValueError(f"--episodes {episodes} is invalid: expected >= 1")
    tensors, meta = last_policy(path)
    stored = dict(meta["config"])
    stored.pop("preset", None)
    cfg = build_config(stored["task"], overrides=stored)
    env = SafeVectorEnv(cfg.task, 1)
    policy = GaussianPolicy(env.obs_dim, env.act_dim, cfg.hidden_sizes, cfg.activation,
                            cfg.log_std_init)
    policy.load_state_dict({k[len("policy."):]: v for k, v in tensors.items()
                            if k.startswith("policy.")})
    norm = RunningNormalizer(env.obs_dim, cfg.obs_clip, cfg.obs_normalize)
    norm.load_state({k: tensors[f"normalizer.{k}"].numpy() for k in ("mean", "var", "count")})
    gen = torch.Generator().manual_seed(seed)
    result = EvalResult([], [], [], cfg.cost_limit)
    obs = env.reset(seed)
    ep_ret = ep_cost = 0.0
    ep_len = 0
    while len(result.returns) < episodes:
        with torch.no_grad():
            obs_t = torch.as_tensor(norm.normalize(obs), dtype=torch.float32)
            if deterministic:
                act = policy.mean(obs_t)
            else:
                dist = policy.distribution(obs_t)
                act = dist.loc + dist.scale * torch.randn(dist.loc.shape, generator=gen)
        step = env.step(act.double().numpy())
        ep_ret += float(step.rewards[0])
        ep_cost += float(step.costs[0])
        ep_len += 1
        obs = step.observations
        if step.terminated[0] or step.truncated[0]:
            result.returns.append(ep_ret)
            result.costs.append(ep_cost)
            result.lengths.append(ep_len)
            ep_ret = ep_cost = 0.0
            ep_len = 0
    env.close()
    return result


# ------------------------------------------------------------------------------- replay
def qos_from_metadata(qos_yaml: str):
    """rclpy QoSProfile of the first offered profile (rosbag2's offered_qos_profiles)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    profiles = yaml.safe_load(qos_yaml) if qos_yaml else None
    if not profiles:
        return QoSProfile(depth=10)  # rosbag2's fallback: reliable, volatile, depth 10
    p = profiles[0]
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if p.get("history") == "keep_all"
        else HistoryPolicy.KEEP_LAST,
        # Depth is not part of QoS matching; a deep history keeps a fast replay from
        # overwriting samples a reliable subscriber has not acknowledged yet.
        depth=max(int(p.get("depth", 10)), 1000),
        reliability=ReliabilityPolicy.BEST_EFFORT if p.get("reliability") == "best_effort"
        else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if p.get("durability") == "transient_local"
        else DurabilityPolicy.VOLATILE)


def replay(path: str | Path, rate: float = 1.0, topics: list[str] | None = None,
           loop: bool = False, wait_for_subscribers: float = 0.0, log=print) -> int:
    """Publishes the recorded messages in log-time order, like `ros2 bag play`.

    Returns the number of messages published. ``rate`` scales time (2 = twice as fast;
    0 = as fast as possible). ``wait_for_subscribers`` waits (bounded) until every
    publisher is matched before the first message.
    """
    import espo_ros.ros  # noqa: F401
    import rclpy

    if rate < 0 or math.isnan(rate):
        raise ValueError(f"--rate {rate} is invalid: expected >= 0 (0 = as fast as possible)")
    require_complete(path)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    channels = {c.id: c for c in summary.channels.values()
                if topics is None or c.topic in topics}
    if topics:
        unknown = set(topics) - {c.topic for c in summary.channels.values()}
        if unknown:
            raise ValueError(f"topic(s) not in {path}: {', '.join(sorted(unknown))}; recorded: "
                             f"{', '.join(sorted(c.topic for c in summary.channels.values()))}")
    rclpy.init()
    node = rclpy.create_node("espo_replay")
    published = 0
    try:
        pubs = {}
        for cid, ch in channels.items():
            type_name = summary.schemas[ch.schema_id].name
            pubs[cid] = node.create_publisher(message_class(type_name), ch.topic,
                                              qos_from_metadata(ch.metadata.get(
                                                  "offered_qos_profiles", "")))
        deadline = time.monotonic() + wait_for_subscribers
        while wait_for_subscribers and time.monotonic() < deadline and not all(
                p.get_subscription_count() > 0 for p in pubs.values()):
            time.sleep(0.05)
        while True:
            start_wall, first_log = time.monotonic(), None
            with open(path, "rb") as f:
                for _, channel, message in make_reader(f).iter_messages(
                        topics=[c.topic for c in channels.values()], log_time_order=True):
                    if first_log is None:
                        first_log = message.log_time
                    if rate > 0:
                        due = start_wall + (message.log_time - first_log) / 1e9 / rate
                        pause = due - time.monotonic()
                        if pause > 0:
                            time.sleep(pause)
                    pubs[channel.id].publish(bytes(message.data))
                    published += 1
            if not loop:
                break
        # Give reliable subscribers a bounded moment to take the last messages.
        from rclpy.duration import Duration
        for pub in pubs.values():
            pub.wait_for_all_acked(Duration(seconds=5))
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    log(f"espo replay: published {published} messages from {path}")
    return published
