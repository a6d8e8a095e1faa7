"""``espo eval``: episodes of a record's task with the record's last policy.

ROS-free: the policy message is decoded by mcap_ros2 (not rclpy) and its
safetensors payload is parsed as data, never unpickled.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from espo_ros.algo.checkpoint import CheckpointError, decode_checkpoint
from espo_ros.algo.networks import GaussianPolicy
from espo_ros.algo.normalizer import RunningNormalizer
from espo_ros.config import ConfigError, TrainConfig, build_config
from espo_ros.config_ranges import SEED_LIMIT
from espo_ros.envs.vector_env import SafeVectorEnv
from espo_ros.record.policies import LAST, run_policies


def last_policy(path: str | Path) -> tuple[dict[str, torch.Tensor], dict]:
    """The run's own last PolicyCheckpoint of a record: (tensors, metadata with the run
    config)."""
    found = run_policies(path, LAST)
    if found.chosen is None:
        raise CheckpointError(found.missing(LAST) + ": nothing to evaluate")
    data, topic, _ = found.chosen
    return decode_checkpoint(data, source=f"{path}:{topic}")


def stored_config(meta: dict, path: str | Path) -> TrainConfig:
    """The run's settings from the checkpoint's metadata, checked like any other config."""
    stored = meta.get("config") if isinstance(meta, dict) else None
    if not isinstance(stored, dict) or not isinstance(stored.get("task"), str):
        raise CheckpointError(f"{path}: the policy checkpoint holds no run config with a task")
    stored = dict(stored)
    stored.pop("preset", None)
    try:
        return build_config(stored["task"], overrides=stored)
    except ConfigError as err:
        raise ConfigError(f"{path}: the run config stored with its policy is invalid: {err}"
                          ) from None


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
    if not 1 <= episodes <= 1_000_000:
        raise ValueError(f"--episodes {episodes} is invalid: expected 1 <= episodes <= 1000000")
    if not 0 <= seed < SEED_LIMIT:
        raise ValueError(f"--seed {seed} is invalid: expected 0 <= seed < 2**32")
    tensors, meta = last_policy(path)
    cfg = stored_config(meta, path)
    env = SafeVectorEnv(cfg.task, 1, env_module=cfg.env_module, model=cfg.model)
    policy = GaussianPolicy(env.obs_dim, env.act_dim, cfg.hidden_sizes, cfg.activation,
                            cfg.log_std_init)
    norm = RunningNormalizer(env.obs_dim, cfg.obs_clip, cfg.obs_normalize)
    try:
        policy.load_state_dict({k[len("policy."):]: v for k, v in tensors.items()
                                if k.startswith("policy.")})
        norm.load_state({k: tensors[f"normalizer.{k}"].numpy()
                         for k in ("mean", "var", "count")})
    except (RuntimeError, KeyError, ValueError) as err:  # missing or mis-shaped tensors
        env.close()
        problem = " ".join(str(err).split())  # torch's size-mismatch message spans lines
        raise CheckpointError(f"{path}: the recorded policy does not fit its run config "
                              f"({cfg.task}, hidden_sizes {list(cfg.hidden_sizes)}): "
                              f"{problem}") from None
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
