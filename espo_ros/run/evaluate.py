"""``espo eval``: episodes of a record's task with the record's last policy.

ROS-free: the policy message is decoded by mcap_ros2 (not rclpy) and its
safetensors payload is parsed as data, never unpickled.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from espo_ros.algo.checkpoint import CheckpointError, decode_checkpoint
from espo_ros.algo.networks import GaussianPolicy, RunningNormalizer
from espo_ros.config import build_config
from espo_ros.contract import POLICY_CHECKPOINT_TYPE
from espo_ros.envs.vector_env import SafeVectorEnv
from espo_ros.record.reader import require_complete, topics_of_type


def last_policy(path: str | Path) -> tuple[dict[str, torch.Tensor], dict]:
    """The last PolicyCheckpoint of a record: (tensors, metadata with the run config)."""
    require_complete(path)
    topics = topics_of_type(path, POLICY_CHECKPOINT_TYPE)
    data, topic = None, None
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(topics=topics,
                                                               log_time_order=True):
            data, topic = bytes(msg.data), channel.topic
    if data is None:
        raise CheckpointError(f"{path} holds no {POLICY_CHECKPOINT_TYPE} message: "
                              "nothing to evaluate")
    return decode_checkpoint(data, source=f"{path}:{topic}")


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
