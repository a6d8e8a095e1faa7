"""A trainer's whole state as safetensors (checkpoints, resume) and its policy payload.

The trainer names what it holds (``Trainer.stateful()``); this module turns each kind of
object into tensors and back: modules and optimisers through their own ``state_dict()`` /
``load_state_dict()`` (an optimiser's nested dict is flattened generically: tensors become
tensors named by their path, everything else goes to the JSON metadata), generators through
their state, the multiplier as a tensor, the normaliser through its arrays.

A checkpoint also holds where the envs are, so that a resumed run continues exactly where the
saved one was (the same metrics, bit for bit, as a run that never stopped): the running
episodes' sums, the window of finished episodes behind J_c, the last normalised observation
and, for in-process envs, their physics and generator states (espo_ros/envs/snapshot.py).
Envs in other processes (ROS mode) restart from a seeded reset instead.

A resumed run is the same run continued, so the settings in ``FIXED_ON_RESUME`` (what is
trained, on what, with which networks and envs, from which seed and initial values) must
equal the checkpoint's; any other setting (``epochs``, ``checkpoint_every``,
``torch_threads``, step sizes and other hyperparameters) may change and is reported.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from espo_ros.algo.checkpoint import (
    FORMAT,
    CheckpointError,
    encode_checkpoint,
    load_checkpoint,
)
from espo_ros.algo.normalizer import RunningNormalizer
from espo_ros.algo.trainer import Trainer
from espo_ros.config import ConfigError
from espo_ros.envs import snapshot
from espo_ros.envs.groups import resolve_groups

__all__ = ["FIXED_ON_RESUME", "FORMAT", "PREDATED", "changed_settings", "check_resumable",
           "load_state", "policy_payload", "policy_tensors", "resume_trainer", "save_state",
           "save_trainer", "trainer_state"]

FIXED_ON_RESUME = ("task", "algo", "hidden_sizes", "activation", "num_envs", "groups",
                   "obs_normalize", "seed", "log_std_init", "lagrange_init", "env_module",
                   "model")
"""Settings a resumed run must share with its checkpoint: the tensors' shapes, the problem,
the algorithm's parts, the saved envs and random streams, and initial values (which a resumed
run never uses, so a change would be silently ignored)."""

PREDATED = {"jc_window": "epoch", "pcpo_step": "paper"}
"""Settings older checkpoints predate, with what their runs did: a resumed run goes on so."""

_TENSOR = "__tensor__"  # the placeholder of a tensor in a flattened structure's skeleton


def module_tensors(prefix: str, module: nn.Module) -> dict[str, torch.Tensor]:
    return {f"{prefix}.{k}": v.detach().clone() for k, v in module.state_dict().items()}


def normalizer_tensors(prefix: str, normalizer: RunningNormalizer) -> dict[str, torch.Tensor]:
    return {f"{prefix}.{k}": torch.as_tensor(v, dtype=torch.float64)
            for k, v in normalizer.state().items()}


def policy_tensors(trainer: Trainer) -> dict[str, torch.Tensor]:
    """What acting needs (deployment, `espo eval`): the policy and the normaliser."""
    return {**module_tensors("policy", trainer.policy),
            **normalizer_tensors("normalizer", trainer.normalizer)}


def policy_payload(trainer: Trainer) -> bytes:
    """Safetensors bytes of policy + normaliser, meta {config, epoch, total_steps}."""
    meta = {"config": trainer.cfg.to_dict(), "epoch": trainer.epoch,
            "total_steps": trainer.total_steps}
    return encode_checkpoint(policy_tensors(trainer), meta)


def flatten(prefix: str, value: Any, tensors: dict[str, torch.Tensor]) -> Any:
    """The JSON skeleton of ``value``; its tensors go to ``tensors`` under dotted paths."""
    if isinstance(value, torch.Tensor):
        tensors[prefix] = value.detach().clone()
        return _TENSOR
    if isinstance(value, dict):
        # JSON keys are strings: keep the original key types (an optimiser's int ids).
        return {"__dict__": [[k, flatten(f"{prefix}.{k}", v, tensors)]
                             for k, v in value.items()]}
    if isinstance(value, list | tuple):
        return {"__tuple__" if isinstance(value, tuple) else "__list__":
                [flatten(f"{prefix}.{i}", v, tensors) for i, v in enumerate(value)]}
    return value


def unflatten(prefix: str, skeleton: Any, tensors: dict[str, torch.Tensor]) -> Any:
    """The inverse of ``flatten``."""
    if skeleton == _TENSOR:
        return tensors[prefix]
    if isinstance(skeleton, dict) and "__dict__" in skeleton:
        return {k: unflatten(f"{prefix}.{k}", v, tensors) for k, v in skeleton["__dict__"]}
    if isinstance(skeleton, dict) and ("__list__" in skeleton or "__tuple__" in skeleton):
        items = [unflatten(f"{prefix}.{i}", v, tensors)
                 for i, v in enumerate(skeleton.get("__list__", skeleton.get("__tuple__")))]
        return tuple(items) if "__tuple__" in skeleton else items
    return skeleton


def _settings(config: dict[str, Any], names: tuple[str, ...] | None = None) -> dict[str, Any]:
    # hidden_sizes is a list in JSON and may be a tuple in a live config.
    return {k: list(v) if isinstance(v, tuple) else v for k, v in config.items()
            if k != "preset" and (names is None or k in names)}


def _groups_as_run(settings: dict[str, Any]) -> dict[str, Any]:
    """``groups`` as the number of groups the run used: 0 (auto) resolved for its num_envs,
    and absent (a checkpoint from before env groups) 1, plain lockstep."""
    groups = settings.get("groups")
    try:
        groups = 1 if groups is None else resolve_groups(int(groups), int(settings["num_envs"]))
    except (KeyError, TypeError, ValueError):
        return settings  # an invalid value stays as it is, to be named as it is
    return {**settings, "groups": groups}


def changed_settings(stored: dict[str, Any], config: dict[str, Any]) -> dict[str, tuple]:
    """{setting: (checkpoint's value, new value)} for every setting that differs."""
    old = _groups_as_run(_settings({**PREDATED, **stored}))
    new = _groups_as_run(_settings(config))
    return {k: (old.get(k), new.get(k)) for k in sorted(old.keys() | new.keys())
            if old.get(k) != new.get(k)}


def check_resumable(stored: dict[str, Any], config: dict[str, Any]) -> None:
    """Refuses, in one line naming each setting and both values, a change of a fixed one."""
    # (None, ""): a setting older checkpoints predate, at its empty default (env_module, model).
    fixed = {k: v for k, v in changed_settings(stored, config).items()
             if k in FIXED_ON_RESUME and v != (None, "")}
    if fixed:
        diffs = ", ".join(f"{k} {a!r} in the checkpoint, {b!r} now" for k, (a, b) in fixed.items())
        raise ConfigError(
            f"cannot resume: {diffs}; these settings are fixed for a run's life "
            f"({', '.join(FIXED_ON_RESUME)}); start a new run to train with other ones")


def trainer_state(trainer: Trainer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Everything needed to resume: (tensors, metadata) for ``encode_checkpoint``.

    All tensors are copies: the result is a snapshot that later updates do not change.
    """
    tensors: dict[str, torch.Tensor] = {}
    skeletons: dict[str, Any] = {}
    for name, obj in trainer.stateful().items():
        if isinstance(obj, nn.Module):
            tensors.update(module_tensors(name, obj))
        elif isinstance(obj, RunningNormalizer):
            tensors.update(normalizer_tensors(name, obj))
        elif isinstance(obj, torch.optim.Optimizer):
            skeletons[name] = flatten(name, obj.state_dict(), tensors)
        elif isinstance(obj, torch.Generator):
            tensors[name] = obj.get_state()
        elif isinstance(obj, torch.Tensor):
            tensors[name] = obj.detach().clone()
        else:
            raise TypeError(f"cannot save {name!r}: a {type(obj).__name__}")
    meta = {"config": trainer.cfg.to_dict(), **trainer.counters(), "optimizers": skeletons}
    tensors.update(episode_tensors(trainer))
    envs = snapshot.capture(trainer.env)
    if envs is not None:
        arrays, meta["envs"] = envs
        tensors.update({f"envs.{k}": torch.from_numpy(v.copy()) for k, v in arrays.items()})
    return tensors, meta


def episode_tensors(trainer: Trainer) -> dict[str, torch.Tensor]:
    """The running episodes, the finished-episode window (J_c's fallback), the last obs."""
    ep = trainer.episodes
    out = {"episodes.ret": torch.from_numpy(ep.ret.copy()),
           "episodes.cost": torch.from_numpy(ep.cost.copy()),
           "episodes.len": torch.from_numpy(ep.len.copy()),
           "episodes.recent": torch.tensor(list(ep.recent), dtype=torch.float64).reshape(-1, 3)}
    if trainer._obs_norm is not None:
        out["obs_norm"] = torch.from_numpy(np.array(trainer._obs_norm, dtype=np.float64))
    return out


def load_episodes(trainer: Trainer, tensors: dict[str, torch.Tensor]) -> None:
    ep = trainer.episodes
    ep.ret = tensors["episodes.ret"].numpy().copy()
    ep.cost = tensors["episodes.cost"].numpy().copy()
    ep.len = tensors["episodes.len"].numpy().copy()
    ep.recent.clear()
    ep.recent.extend((float(r), float(c), int(n))
                     for r, c, n in tensors["episodes.recent"].tolist())
    trainer._obs_norm = tensors["obs_norm"].numpy().copy()


def load_state(trainer: Trainer, tensors: dict[str, torch.Tensor],
               meta: dict[str, Any]) -> bool:
    """Loads ``trainer_state`` output into a trainer with the same fixed settings.

    Returns whether the envs continue exactly (their state was saved and they are in this
    process); otherwise they restart from a reset seeded by the epoch.
    """
    load_weights(trainer, tensors, meta)
    normalizer = normalizer_states(trainer)
    trainer.reset_at_epoch()
    return restore_envs(trainer, tensors, meta, normalizer)


def load_weights(trainer: Trainer, tensors: dict[str, torch.Tensor],
                 meta: dict[str, Any]) -> None:
    """The networks, normalisers, optimisers, generators and counters of a checkpoint."""
    skeletons = meta.get("optimizers")
    if skeletons is None:
        raise CheckpointError("the checkpoint was written by an older espo without optimiser "
                              "layouts: it can be evaluated but not resumed")
    check_resumable(meta["config"], trainer.cfg.to_dict())

    def under(prefix: str) -> dict[str, torch.Tensor]:
        return {k[len(prefix) + 1:]: v for k, v in tensors.items()
                if k.startswith(prefix + ".")}

    for name, obj in trainer.stateful().items():
        if isinstance(obj, nn.Module):
            obj.load_state_dict(under(name))
        elif isinstance(obj, RunningNormalizer):
            obj.load_state({k: v.numpy() for k, v in under(name).items()})
        elif isinstance(obj, torch.optim.Optimizer):
            obj.load_state_dict(unflatten(name, skeletons[name], tensors))
        elif isinstance(obj, torch.Generator):
            obj.set_state(tensors[name])
        elif isinstance(obj, torch.Tensor):
            with torch.no_grad():
                obj.copy_(tensors[name].reshape(obj.shape))
    trainer.set_counters({k: meta[k] for k in trainer.counters() if k in meta})


def normalizer_states(trainer: Trainer) -> dict[str, Any]:
    return {name: obj.state() for name, obj in trainer.stateful().items()
            if isinstance(obj, RunningNormalizer)}


def restore_envs(trainer: Trainer, tensors: dict[str, torch.Tensor], meta: dict[str, Any],
                 normalizer: dict[str, Any]) -> bool:
    """After the seeded reset, where the envs were saved, everything it touched put back:
    envs, running episodes, the normaliser it updated (``normalizer``: as loaded), the last
    observation. Whether the envs continue exactly."""
    envs = {k[len("envs."):]: v.numpy() for k, v in tensors.items() if k.startswith("envs.")}
    if "obs_norm" not in tensors or not snapshot.restore(trainer.env, envs,
                                                         meta.get("envs") or {}):
        return False
    for name, obj in trainer.stateful().items():
        if name in normalizer:
            obj.load_state(normalizer[name])
    load_episodes(trainer, tensors)
    return True


def save_state(path: str | Path, state: tuple[dict[str, torch.Tensor], dict[str, Any]]
               ) -> Path:
    """Writes a ``trainer_state`` snapshot atomically: a temp file in the same folder,
    fsync'd, then renamed over the old checkpoint, so a crash leaves the old or the new."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(encode_checkpoint(*state))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError:  # a full disk, a file size limit: no half-written temp file stays
        tmp.unlink(missing_ok=True)
        raise
    return path


def save_trainer(trainer: Trainer, path: str | Path) -> Path:
    """Writes the trainer's checkpoint (atomically) and returns its path."""
    return save_state(path, trainer_state(trainer))


def resume_trainer(trainer: Trainer, path: str | Path) -> bool:
    """Loads weights, optimisers, generators, counters and envs (see ``load_state``)."""
    tensors, meta = load_checkpoint(path)
    if "config" not in meta:
        raise CheckpointError(f"{path}: its metadata has no 'config'; expected a checkpoint "
                              "of `espo train` (checkpoint.safetensors of a run folder)")
    with not_fitting(path):
        load_weights(trainer, tensors, meta)
    normalizer = normalizer_states(trainer)
    # Outside the checks of the checkpoint: what the envs raise (a sim that refuses its
    # reset, one that does not answer) is theirs to say, not the checkpoint's.
    trainer.reset_at_epoch()
    with not_fitting(path):
        return restore_envs(trainer, tensors, meta, normalizer)


@contextlib.contextmanager
def not_fitting(path: str | Path):
    """What a checkpoint that does not fit this trainer raises, as one CheckpointError."""
    try:
        yield
    except (KeyError, RuntimeError, TypeError, ValueError) as err:
        if isinstance(err, (CheckpointError, ConfigError)):
            raise
        problem = " ".join(str(err).split())  # torch's size-mismatch message spans lines
        raise CheckpointError(f"{path} does not fit this run's trainer ({type(err).__name__}: "
                              f"{problem}); expected the checkpoint of a run with these "
                              "settings") from None
