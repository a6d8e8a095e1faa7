"""Checkpoints as safetensors: parsed as data on load, never unpickled.

A checkpoint holds the policy, both critics, the observation normaliser, each part's own
state (the Lagrange multiplier for Lagrangian algorithms, PPO's optimiser for PPO),
optimiser moments and generator states as tensors, and in its string metadata
the resolved config (JSON), the epoch, the sample counters and the optimisers' layouts.
What goes in is decided by espo_ros/algo/state.py; this module only encodes and decodes.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load as load_bytes
from safetensors.torch import save as save_bytes

FORMAT = "espo-safetensors-v1"
# Leading bytes of formats that execute code when loaded with pickle / torch.load.
_PICKLE_MAGIC = (b"PK\x03\x04", b"\x80\x02", b"\x80\x03", b"\x80\x04", b"\x80\x05")


class CheckpointError(ValueError):
    """A checkpoint is not a safetensors file of this project."""


def encode_checkpoint(tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> bytes:
    """Serialises tensors plus JSON-able metadata into safetensors bytes."""
    metadata = {"format": FORMAT, **{k: json.dumps(v) for k, v in meta.items()}}
    return save_bytes({k: v.contiguous() for k, v in tensors.items()}, metadata=metadata)


def decode_checkpoint(data: bytes, source: str = "checkpoint"
                      ) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Parses safetensors bytes; anything else (pickle, torch.save zip) is refused."""
    if data[:4] in _PICKLE_MAGIC or data[:2] in _PICKLE_MAGIC:
        raise CheckpointError(
            f"{source} is a pickle / torch.save file, which can run code when loaded; "
            "espo only loads safetensors checkpoints (written by `espo train`)")
    try:
        tensors = load_bytes(data)
        header_len = int.from_bytes(data[:8], "little")
        header = json.loads(data[8:8 + header_len])
    except Exception as err:  # safetensors raises its own SafetensorError
        raise CheckpointError(f"{source} is not a valid safetensors file: {err}") from None
    raw_meta = header.get("__metadata__", {})
    if raw_meta.get("format") != FORMAT:
        raise CheckpointError(f"{source} is safetensors but not an espo checkpoint "
                              f"(format {raw_meta.get('format')!r}, expected {FORMAT!r})")
    try:
        meta = {k: json.loads(v) for k, v in raw_meta.items() if k != "format"}
    except (TypeError, ValueError) as err:
        raise CheckpointError(f"{source}: its metadata is not the JSON espo writes ({err})"
                              ) from None
    check_contents(tensors, meta, source)
    return tensors, meta


WEIGHTS = ("policy.", "normalizer.", "critic_r.", "critic_c.")
"""The tensors an action or a value is computed from: finite in every checkpoint espo
writes (a diverged update is skipped, never saved)."""
COUNTERS = ("epoch", "total_steps", "next_samples", "skipped_updates")


def check_contents(tensors: dict[str, torch.Tensor], meta: dict[str, Any], source: str
                   ) -> None:
    """Refuses crafted or damaged contents before anything is built from them: metadata of
    the wrong kind (a config that is no object, an epoch that is no count) and non-finite
    weights, which would load and then fail, or act on NaN, at the first action."""
    config = meta.get("config", {})
    if not isinstance(config, dict):
        raise CheckpointError(f"{source}: its metadata 'config' is a JSON "
                              f"{type(config).__name__}; expected an object of settings")
    for name in COUNTERS:
        value = meta.get(name, 0)
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise CheckpointError(f"{source}: its metadata {name!r} is {value!r}; expected a "
                                  "count >= 0")
    for name, tensor in tensors.items():
        if (name.startswith(WEIGHTS) and tensor.is_floating_point()
                and not bool(torch.isfinite(tensor).all())):
            raise CheckpointError(f"{source}: tensor {name} holds non-finite values (NaN or "
                                  "inf); expected the finite weights of a trained policy")


def save_checkpoint(path: str | Path, tensors: dict[str, torch.Tensor],
                    meta: dict[str, Any]) -> Path:
    """Writes atomically (temp file + rename) so a crash never leaves half a checkpoint."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(encode_checkpoint(tensors, meta))
    tmp.replace(path)
    return path


def load_checkpoint(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    return decode_checkpoint(path.read_bytes(), source=str(path))
