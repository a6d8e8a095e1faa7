"""A trainer's whole state as safetensors (checkpoints, resume) and its policy payload.

The trainer names what it holds (``Trainer.stateful()``); this module turns each kind of
object into tensors and back: modules and optimisers through their own ``state_dict()`` /
``load_state_dict()`` (an optimiser's nested dict is flattened generically: tensors become
tensors named by their path, everything else goes to the JSON metadata), generators through
their state, the multiplier as a tensor, the normaliser through its arrays.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from espo_ros.algo.checkpoint import (
    FORMAT,
    CheckpointError,
    encode_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from espo_ros.algo.networks import RunningNormalizer
from espo_ros.algo.trainer import Trainer

__all__ = ["FORMAT", "load_state", "policy_payload", "policy_tensors", "resume_trainer",
           "save_trainer", "trainer_state"]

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


def trainer_state(trainer: Trainer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Everything needed to resume: (tensors, metadata) for ``encode_checkpoint``."""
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
    return tensors, meta


def load_state(trainer: Trainer, tensors: dict[str, torch.Tensor],
               meta: dict[str, Any]) -> None:
    """Loads ``trainer_state`` output into a trainer built with the same config."""
    skeletons = meta.get("optimizers")
    if skeletons is None:
        raise CheckpointError("the checkpoint was written by an older espo without optimiser "
                              "layouts: it can be evaluated but not resumed")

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
    trainer.resume_at({k: meta[k] for k in trainer.counters()})


def save_trainer(trainer: Trainer, path: str | Path) -> Path:
    """Writes the trainer's checkpoint (atomically) and returns its path."""
    tensors, meta = trainer_state(trainer)
    return save_checkpoint(path, tensors, meta)


def resume_trainer(trainer: Trainer, path: str | Path) -> None:
    """Loads weights, optimisers, generators and counters; the envs restart from a reset."""
    tensors, meta = load_checkpoint(path)
    load_state(trainer, tensors, meta)
