"""A crafted or damaged checkpoint is refused in one line before anything is built from it.

Each case takes the checkpoint of a real one-update run and changes one thing as a hostile
or broken file would: metadata of the wrong kind (config a list, epoch null, a counter
negative, no JSON), a part missing (the critics), non-finite weights. Before, these ended in
TypeError / RuntimeError tracebacks, or loaded and failed (or acted on NaN) at the first action.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from safetensors.torch import load as load_tensors
from safetensors.torch import save as save_tensors

from espo_ros.algo.checkpoint import CheckpointError

CHECKPOINT = "checkpoint.safetensors"


def espo(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "espo_ros.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("trained")
    done = espo("train", "--inprocess", "--no-record", "--task", "SafetyReacher-v4",
                "--epochs", "1", "--steps-per-epoch", "200", "--num-envs", "2",
                "--set", "checkpoint_every=1", "--out", "run", cwd=out)
    assert done.returncode == 0, done.stdout + done.stderr
    return out / "run"


def rewrite(path: Path, change: Callable[[dict, dict], None]) -> None:
    """Lets ``change`` edit (tensors, raw string metadata) and writes the file back."""
    data = path.read_bytes()
    header = json.loads(data[8:8 + int.from_bytes(data[:8], "little")])
    tensors, meta = load_tensors(data), dict(header["__metadata__"])
    change(tensors, meta)
    path.write_bytes(save_tensors(tensors, metadata=meta))


def set_meta(key: str, value: str) -> Callable[[dict, dict], None]:
    return lambda _tensors, meta: meta.__setitem__(key, value)


def drop(prefix: str) -> Callable[[dict, dict], None]:
    def change(tensors: dict, _meta: dict) -> None:
        for name in [n for n in tensors if n.startswith(prefix)]:
            del tensors[name]
    return change


def poison(name_part: str) -> Callable[[dict, dict], None]:
    def change(tensors: dict, _meta: dict) -> None:
        name = next(n for n in tensors if name_part in n)
        tensors[name] = torch.full_like(tensors[name], float("nan"))
    return change


CASES = [
    (set_meta("config", "[1, 2]"), "metadata 'config' is a JSON list; expected an object"),
    (set_meta("epoch", "null"), "metadata 'epoch' is None; expected a count >= 0"),
    (set_meta("total_steps", "-5"), "metadata 'total_steps' is -5; expected a count >= 0"),
    (set_meta("epoch", "{not json"), "its metadata is not the JSON espo writes"),
    (drop("critic_r."), "does not fit this run's trainer"),
    (poison("policy."), "holds non-finite values (NaN or inf)"),
    (poison("normalizer."), "holds non-finite values (NaN or inf)"),
]


@pytest.mark.parametrize(("change", "said"), CASES,
                         ids=["config-list", "epoch-null", "counter-negative", "not-json",
                              "critics-missing", "nan-policy", "nan-normalizer"])
def test_resuming_a_crafted_checkpoint_is_one_line_and_leaves_the_run(trained, tmp_path,
                                                                     change, said) -> None:
    run = tmp_path / "run"
    shutil.copytree(trained, run)
    rewrite(run / CHECKPOINT, change)
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    done = espo("train", "--inprocess", "--no-record", "--resume", "run", "--epochs", "2",
                cwd=tmp_path)
    assert done.returncode == 2, done.stdout + done.stderr
    assert done.stderr.count("\n") == 1 and said in done.stderr, done.stderr
    assert "Traceback" not in done.stderr
    after = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()
             if p.name != "run.lock"}
    assert after == {k: v for k, v in before.items() if k != "run.lock"}  # nothing changed


@pytest.mark.parametrize("part", ["policy.", "normalizer."])
def test_a_policy_with_non_finite_weights_is_not_deployed(trained, tmp_path, part) -> None:
    from espo_ros.deploy.policy import load_policy

    path = tmp_path / CHECKPOINT
    shutil.copy(trained / CHECKPOINT, path)
    rewrite(path, poison(part))
    with pytest.raises(CheckpointError, match="non-finite values"):
        load_policy(path)
    load_policy(trained / CHECKPOINT)  # the untouched one deploys
