"""A trained policy as a function from one observation to one action, ROS-free.

Loaded from a checkpoint (``checkpoint.safetensors`` of a run folder, or any espo
safetensors file holding ``policy.*`` and ``normalizer.*`` tensors) or from a record's
PolicyCheckpoint messages (the last, or the one of a chosen epoch). Safetensors are parsed
as data, never unpickled. Acting is what ``espo eval`` does: the run's observation
normaliser, then the mean action (or a sample from the seeded generator), then the action
clipped to the task's bounds (the bounds the sim clips to).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from espo_ros.algo.checkpoint import CheckpointError, decode_checkpoint, load_checkpoint
from espo_ros.algo.networks import GaussianPolicy
from espo_ros.algo.normalizer import RunningNormalizer
from espo_ros.config import TrainConfig
from espo_ros.envs.tasks import make_safe_env
from espo_ros.record.bag import resolve_record
from espo_ros.record.policies import LAST, run_policies
from espo_ros.record.reader import RecordError
from espo_ros.run.evaluate import stored_config


def _record_policy(path: Path, epoch: int) -> tuple[dict[str, torch.Tensor], dict, str]:
    """The run's own PolicyCheckpoint of ``epoch`` (LAST: the last one) of a finished record."""
    found = run_policies(path, epoch)
    if found.chosen is None:
        raise CheckpointError(found.missing(epoch) + ": no policy to deploy")
    data, topic, got = found.chosen
    source = f"{path}:{topic} epoch {got}"
    tensors, meta = decode_checkpoint(data, source=source)
    return tensors, meta, source


def read_policy(path: str | Path, epoch: int = LAST
                ) -> tuple[dict[str, torch.Tensor], dict, str]:
    """(tensors, metadata, a description of where they came from) for ``path``.

    ``path``: a record (``.mcap``), a checkpoint file, or a run folder: its
    ``checkpoint.safetensors``, or its record (the folder is a rosbag2 bag) for a chosen
    ``epoch`` or when it has no checkpoint. ``epoch`` chooses a record's PolicyCheckpoint.
    """
    path = Path(path)
    if path.is_dir():
        folder, path = path, path / "checkpoint.safetensors"
        if epoch != LAST or not path.is_file():
            try:
                path = resolve_record(folder)
            except RecordError:
                raise CheckpointError(
                    f"{folder} is a folder without checkpoint.safetensors or a record; "
                    "expected a run folder, a checkpoint or a record (.mcap)") from None
    if not path.exists():
        raise CheckpointError(f"{path} does not exist; expected a checkpoint "
                              "(.safetensors) or a record (.mcap)")
    with open(path, "rb") as f:
        magic = f.read(5)
    if magic == b"\x89MCAP":
        return _record_policy(path, epoch)
    if epoch != LAST:
        raise CheckpointError(f"policy_epoch {epoch} needs a record (.mcap); {path} is one "
                              "checkpoint (use policy_epoch -1)")
    tensors, meta = load_checkpoint(path)
    epoch_note = f" epoch {meta['epoch']}" if isinstance(meta.get("epoch"), int) else ""
    return tensors, meta, f"{path}{epoch_note}"


@dataclass
class Policy:
    """One loaded policy: sizes, bounds, the run's cost limit, and ``act``."""

    cfg: TrainConfig
    network: GaussianPolicy
    normalizer: RunningNormalizer
    action_low: np.ndarray
    action_high: np.ndarray
    source: str

    @property
    def task(self) -> str:
        return self.cfg.task

    @property
    def obs_dim(self) -> int:
        return int(self.normalizer.mean.shape[0])

    @property
    def act_dim(self) -> int:
        return int(self.action_low.shape[0])

    @property
    def cost_limit(self) -> float:
        return float(self.cfg.cost_limit)

    def clip(self, action: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(action, dtype=np.float64), self.action_low, self.action_high)

    def act(self, obs: np.ndarray, generator: torch.Generator | None = None) -> np.ndarray:
        """The clipped action for one observation: the mean, or a sample with ``generator``.

        The same arithmetic as ``espo eval`` (float64 normaliser, float32 network), so the
        same observation gives the same action bit for bit.
        """
        with torch.no_grad():
            obs_t = torch.as_tensor(self.normalizer.normalize(obs), dtype=torch.float32)
            if generator is None:
                act = self.network.mean(obs_t)
            else:
                dist = self.network.distribution(obs_t)
                act = dist.loc + dist.scale * torch.randn(dist.loc.shape, generator=generator)
        return self.clip(act.double().numpy())


def task_bounds(task: str) -> tuple[int, np.ndarray, np.ndarray]:
    """(obs_dim, action low, action high) of a task, from its env (built and closed)."""
    env = make_safe_env(task)
    try:
        obs_dim = int(np.prod(env.observation_space.shape))
        return (obs_dim, env.action_space.low.astype(np.float64),
                env.action_space.high.astype(np.float64))
    finally:
        env.close()


def load_policy(path: str | Path, epoch: int = LAST) -> Policy:
    """The policy of ``path`` (see ``read_policy``), checked against its run's settings."""
    tensors, meta, source = read_policy(path, epoch)
    cfg = stored_config(meta, source)
    obs_dim, low, high = task_bounds(cfg.task)
    network = GaussianPolicy(obs_dim, low.shape[0], cfg.hidden_sizes, cfg.activation,
                             cfg.log_std_init)
    normalizer = RunningNormalizer(obs_dim, cfg.obs_clip, cfg.obs_normalize)
    try:
        network.load_state_dict({k[len("policy."):]: v for k, v in tensors.items()
                                 if k.startswith("policy.")})
        normalizer.load_state({k: tensors[f"normalizer.{k}"].numpy()
                               for k in ("mean", "var", "count")})
        if normalizer.mean.shape != (obs_dim,):
            raise ValueError(f"normalizer of {normalizer.mean.shape[0]} values, expected "
                             f"{obs_dim}")
    except (RuntimeError, KeyError, ValueError) as err:  # missing or mis-shaped tensors
        problem = " ".join(str(err).split())  # torch's size-mismatch message spans lines
        raise CheckpointError(f"{source}: the policy does not fit its run config "
                              f"({cfg.task}, hidden_sizes {list(cfg.hidden_sizes)}): "
                              f"{problem}") from None
    network.eval()
    return Policy(cfg, network, normalizer, low, high, source)


def check_sizes(policy: Policy, obs_dim: int, act_dim: int, what: str = "policy") -> None:
    """Refuses a policy whose sizes differ from the declared ones (0: not declared)."""
    for name, declared, actual in (("obs_dim", obs_dim, policy.obs_dim),
                                   ("act_dim", act_dim, policy.act_dim)):
        if declared and declared != actual:
            raise CheckpointError(f"the {what} {policy.source} ({policy.task}) has {name} "
                                  f"{actual}, but {name} is declared as {declared}")
