"""The same seed gives the same run on any x86-64 CPU: espo_ros pins the float kernels that
torch and MKL would otherwise pick by the CPU (espo_ros/__init__.py)."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from espo_ros import FLOAT_KERNELS
from espo_ros.config import build_config
from espo_ros.record.metadata import cpu_model, run_metadata


def metrics(env: dict[str, str], out: Path) -> list[dict[str, str]]:
    done = subprocess.run(
        [sys.executable, "-m", "espo_ros.cli", "train", "--inprocess", "--no-record",
         "--epochs", "1", "--steps-per-epoch", "800", "--num-envs", "4", "--set",
         "critic_iters=1", "--out", str(out)], env=env, capture_output=True, text=True,
        timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    with open(out / "progress.csv", newline="") as f:
        return [{k: v for k, v in row.items() if not k.startswith("Time/")}
                for row in csv.DictReader(f)]


@pytest.mark.skipif(not torch.backends.mkl.is_available(), reason="an MKL build of torch (x86-64)")
def test_a_run_uses_the_pinned_kernels_unless_told_otherwise(tmp_path: Path) -> None:
    unset = {k: v for k, v in os.environ.items() if k not in FLOAT_KERNELS}
    pinned = metrics(unset, tmp_path / "unset")
    assert pinned == metrics({**unset, **FLOAT_KERNELS}, tmp_path / "by_hand")
    # The pin is not idle: MKL's own choice for this CPU gives other floats (so would an
    # AVX-512 machine's), and a value the user set is kept.
    assert pinned != metrics({**unset, "MKL_CBWR": "AUTO"}, tmp_path / "auto")


def test_the_record_says_which_kernels_the_run_asked_for_and_on_which_cpu() -> None:
    meta = run_metadata(build_config(), "inprocess", ["espo", "train"])
    assert json.loads(meta["float_kernels"]) == {k: os.environ[k] for k in FLOAT_KERNELS}
    assert meta["cpu"] == cpu_model() and meta["cpu"] not in ("", "unknown")
    assert set(FLOAT_KERNELS) == {"ATEN_CPU_CAPABILITY", "MKL_CBWR"}
