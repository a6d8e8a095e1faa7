"""Resume that always works: a checkpoint at every stop, exact continuation, clear refusals.

The central check is real: `espo train --inprocess` is stopped with SIGINT after the progress
line of update N, resumed, and must give the rows and final tensors of a run that never
stopped, bit for bit.
"""

from __future__ import annotations

import csv
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from espo_ros.algo.checkpoint import load_checkpoint
from espo_ros.algo.trainer import Trainer
from espo_ros.config import build_config
from espo_ros.envs.vector_env import SafeVectorEnv
from espo_ros.run.folder import RunFolder, claim_run_folder, new_log_path, run_folder_for
from espo_ros.run.session import run_training

TASK = "SafetyHopperVelocity-v1"
SMALL = {"steps_per_epoch": 600, "num_envs": 2, "critic_iters": 1, "checkpoint_every": 10}
CLI_SMALL = ["--steps-per-epoch", "1000", "--num-envs", "2", "--set", "critic_iters=1"]
ESPO = [sys.executable, "-m", "espo_ros.cli", "train", "--inprocess", "--no-record"]


def rows(folder: Path) -> list[dict[str, str]]:
    """progress.csv without the wall-clock columns (the only ones allowed to differ)."""
    with open(folder / "progress.csv", newline="") as f:
        return [{k: v for k, v in r.items() if not k.startswith("Time/")}
                for r in csv.DictReader(f)]


def assert_same_tensors(a: Path, b: Path) -> None:
    ta, ma = load_checkpoint(a)
    tb, mb = load_checkpoint(b)
    assert ta.keys() == tb.keys()
    for k in ta:
        assert torch.equal(ta[k], tb[k]), k
    assert {k: ma[k] for k in ("epoch", "total_steps", "next_samples")} == \
        {k: mb[k] for k in ("epoch", "total_steps", "next_samples")}


def files_of(folder: Path) -> dict[str, tuple[bytes, int]]:
    return {str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def train_in_process(folder: Path, epochs: int, resume: Path | None = None,
                     env_factory=SafeVectorEnv, **overrides) -> Trainer:
    cfg = build_config(TASK, overrides={**SMALL, "epochs": epochs, **overrides})
    trainer = Trainer(cfg, env_factory(cfg.task, cfg.num_envs))
    run_training(trainer, RunFolder(folder, cfg, resume=resume is not None), resume)
    return trainer


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """An uninterrupted 4-update run (in-process API: the same loop as the CLI)."""
    folder = tmp_path_factory.mktemp("reference") / "run"
    train_in_process(folder, epochs=4)
    return folder


N_STOP = 3
"""The CLI runs below stop after update N_STOP of 2 N_STOP and resume."""


@pytest.fixture(scope="module")
def whole(tmp_path_factory) -> Path:
    """`espo train` of 2 N_STOP updates that never stopped (one for both signals)."""
    folder = tmp_path_factory.mktemp("whole") / "run"
    done = subprocess.run([*ESPO, "--epochs", str(2 * N_STOP), *CLI_SMALL, "--out",
                           str(folder)], capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    return folder


# Ctrl-C; SIGTERM's exit code and clean stop: tests/test_launcher_faults.py (the same
# handler stops the epoch loop for both).
@pytest.mark.slow  # `espo train` stopped by a signal, then resumed
@pytest.mark.parametrize("sig", [signal.SIGINT])
def test_stopped_and_resumed_run_equals_a_run_that_never_stopped(tmp_path: Path, whole: Path,
                                                                 sig: int) -> None:
    n = N_STOP
    cut = tmp_path / "cut"
    proc = subprocess.Popen([*ESPO, "--epochs", str(2 * n), *CLI_SMALL, "--out", str(cut)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        for line in proc.stdout:  # ends when the process closes stdout
            if line.startswith(f"epoch {n:4d}/{2 * n}"):
                proc.send_signal(sig)  # lands in update n+1 or just before (n more remain)
                break
            assert time.monotonic() < deadline, "no progress line of update N in time"
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 128 + sig, err  # 130 for SIGINT, 143 for SIGTERM
    assert "Traceback" not in err
    _, meta = load_checkpoint(cut / "checkpoint.safetensors")
    assert n <= meta["epoch"] < 2 * n  # the last finished update, never a half one
    assert f"checkpoint of update {meta['epoch']}" in err

    resumed = subprocess.run([*ESPO, "--resume", str(cut)], capture_output=True, text=True,
                             timeout=180)
    assert resumed.returncode == 0, resumed.stderr
    assert f"resuming from {cut / 'checkpoint.safetensors'} after update {meta['epoch']}" \
        in resumed.stdout
    assert rows(cut) == rows(whole) and len(rows(whole)) == 2 * n
    assert_same_tensors(cut / "checkpoint.safetensors", whole / "checkpoint.safetensors")


class LosingEnv(SafeVectorEnv):
    """The real env, whose 'sim' is lost at a given vector step (as a remote sim times out)."""

    lose_at = 10**9

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.steps = 0

    def step(self, actions):
        self.steps += 1
        if self.steps == self.lose_at:
            raise TimeoutError("sim /espo stopped answering")
        return super().step(actions)


def test_lost_sim_mid_update_checkpoints_the_last_update_and_resumes_exactly(
        tmp_path: Path, reference: Path) -> None:
    # Inside update 3: 10 vector steps after the reference run's second update ended.
    LosingEnv.lose_at = int(rows(reference)[1]["TotalEnvSteps"]) // SMALL["num_envs"] + 10
    folder = tmp_path / "run"
    with pytest.raises(TimeoutError):
        train_in_process(folder, epochs=4, env_factory=LosingEnv)
    _, meta = load_checkpoint(folder / "checkpoint.safetensors")
    assert meta["epoch"] == 2  # checkpoint_every is 10: written because of the stop
    LosingEnv.lose_at = 10**9
    trainer = train_in_process(folder, epochs=4, resume=folder)
    assert trainer.epoch == 4
    assert rows(folder) == rows(reference)
    assert_same_tensors(folder / "checkpoint.safetensors", reference / "checkpoint.safetensors")


def test_resume_from_an_older_checkpoint_cuts_the_later_rows(tmp_path: Path) -> None:
    # The moving soft region's T is the run's planned epochs, which these resumes change
    # (2, 3, then 4, as the reference's 4): it stands still here, as it would for any T.
    still = {"decay_h_plus": False, "decay_h_minus": False}
    folder = tmp_path / "run"
    train_in_process(folder, epochs=2, **still)
    older = folder / "after-2.safetensors"
    shutil.copy(folder / "checkpoint.safetensors", older)
    train_in_process(folder, epochs=3, resume=folder, **still)  # the run went on to update 3
    with open(folder / "progress.csv", "a") as f:
        f.write("3,1234,torn")  # and was killed while writing a row
    trainer = train_in_process(folder, epochs=4, resume=older, **still)
    reference_still = tmp_path / "reference"
    train_in_process(reference_still, epochs=4, **still)
    assert trainer.epoch == 4
    assert [r["Train/Epoch"] for r in rows(folder)] == ["0", "1", "2", "3"]
    assert rows(folder) == rows(reference_still)  # the rows after update 2 are the redone ones


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("finished") / "run"
    train_in_process(folder, epochs=2)
    return folder


@pytest.mark.parametrize(("args", "setting", "old", "new"), [
    (["--set", "hidden_sizes=32,32"], "hidden_sizes", "[64, 64]", "[32, 32]"),
    (["--set", "activation=relu"], "activation", "'tanh'", "'relu'"),
    (["--task", "SafetyReacher-v4"], "task", "'SafetyHopperVelocity-v1'", "'SafetyReacher-v4'"),
    (["--algo", "pcrpo"], "algo", "'espo'", "'pcrpo'"),
])
def test_a_change_of_network_task_or_algorithm_is_refused(finished: Path, args: list[str],
                                                          setting: str, old: str,
                                                          new: str) -> None:
    before = files_of(finished.parent)
    done = subprocess.run([*ESPO, "--resume", str(finished), "--epochs", "5", *args],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert f"{setting} {old} in the checkpoint, {new} now" in lines[0]
    assert files_of(finished.parent) == before


def test_nothing_to_do_is_said_and_fails_before_any_file_changes(finished: Path) -> None:
    before = files_of(finished.parent)
    for epochs in ("2", "1"):
        done = subprocess.run([*ESPO, "--resume", str(finished), "--epochs", epochs],
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 2
        assert done.stderr.strip() == (
            f"espo: error: nothing to do: the checkpoint has 2 epochs done and --epochs "
            f"{epochs} asks for no more; ask for more (--epochs 3 or above) to continue the run")
    assert files_of(finished.parent) == before


def test_hyperparameter_changes_are_allowed_and_reported(finished: Path, tmp_path: Path
                                                         ) -> None:
    out = tmp_path / "continued"  # resuming into a new folder leaves the first one as it was
    done = subprocess.run([*ESPO, "--resume", str(finished), "--epochs", "3", "--out", str(out),
                           "--set", "critic_lr=0.0005"], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert "resuming with changed settings: critic_lr 0.001 -> 0.0005, epochs 2 -> 3" \
        in done.stdout
    assert [r["Train/Epoch"] for r in rows(out)] == ["2"]


def test_run_folders_are_claimed_exclusively(tmp_path: Path, monkeypatch, finished: Path
                                             ) -> None:
    monkeypatch.chdir(tmp_path)
    cfg = build_config(TASK, overrides={**SMALL, "epochs": 2})
    # The same task, algo, seed and second: each run gets a folder of its own.
    monkeypatch.setattr("espo_ros.run.folder.default_run_name", lambda _: "same-second")
    first, second = run_folder_for(cfg, None, None), run_folder_for(cfg, None, None)
    assert (first.name, second.name) == ("same-second", "same-second-2")
    assert (first / "progress.csv").exists() and (second / "progress.csv").exists()
    # An explicit folder that holds a run is refused; an empty existing one is taken.
    with pytest.raises(ValueError, match="already holds a run"):
        claim_run_folder(first, numbered=False)
    (tmp_path / "empty").mkdir()
    assert claim_run_folder(tmp_path / "empty", numbered=False) == tmp_path / "empty"
    # Resuming into the checkpoint's own folder is the one reuse.
    assert run_folder_for(cfg, None, finished) == finished
    assert run_folder_for(cfg, finished, finished) == finished
    done = subprocess.run([*ESPO, "--epochs", "2", *CLI_SMALL, "--out", str(finished)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "already holds a run" in done.stderr
    assert "Traceback" not in done.stderr


def test_log_paths_never_overwrite_an_earlier_runs_log(tmp_path: Path) -> None:
    first = new_log_path(tmp_path, "sim0.log")
    assert first == tmp_path / "sim0.log"
    first.write_text("first run")
    second = new_log_path(tmp_path, "sim0.log")
    assert second == tmp_path / "sim0-2.log"
    second.write_text("resumed")
    assert new_log_path(tmp_path, "sim0.log") == tmp_path / "sim0-3.log"


def test_checkpoint_writes_are_atomic_and_leave_no_temp_file(finished: Path) -> None:
    names = sorted(os.listdir(finished))
    assert "checkpoint.safetensors" in names
    assert not [n for n in names if n.endswith(".tmp")]
    tensors, _ = load_checkpoint(finished / "checkpoint.safetensors")
    assert any(k.startswith("envs.env0.") for k in tensors)  # in-process envs are saved
    assert np.isfinite(tensors["obs_norm"].numpy()).all()
