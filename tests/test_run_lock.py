"""One training per run folder: a second one is refused in one line, the first goes on."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from espo_ros.record.writer import RunRecorder
from espo_ros.run.run_lock import LOCK_FD_ENV, RunFolderBusy, inherited_lock, lock_run_folder

ESPO = [sys.executable, "-m", "espo_ros.cli"]
TRAIN = ["train", "--task", "SafetyHopperVelocity-v1", "--epochs", "20",
         "--steps-per-epoch", "400", "--num-envs", "2", "--set", "checkpoint_every=1"]


def epochs(run_dir: Path) -> list[str]:
    try:
        with (run_dir / "progress.csv").open(newline="") as f:
            return [row["Train/Epoch"] for row in csv.DictReader(f)]
    except OSError:
        return []


def test_a_held_folder_is_refused_with_its_holder_and_freed_when_the_holder_dies(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c",
                               "import sys, time; from pathlib import Path\n"
                               "from espo_ros.run.run_lock import lock_run_folder\n"
                               f"lock_run_folder(Path({str(tmp_path)!r})); print('held')\n"
                               "sys.stdout.flush(); time.sleep(60)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RunFolderBusy) as err:
            lock_run_folder(tmp_path)
        assert f"is in use by another training (pid {holder.pid})" in str(err.value)
        assert "\n" not in str(err.value)
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=30)
    os.close(lock_run_folder(tmp_path))  # kill -9 leaves no stale lock


def test_only_a_descriptor_sharing_the_held_lock_counts_as_inherited(tmp_path, monkeypatch):
    mine = lock_run_folder(tmp_path)
    try:
        monkeypatch.setenv(LOCK_FD_ENV, str(mine))
        assert inherited_lock(tmp_path) == mine
        other = tmp_path / "other"
        other.mkdir()
        assert inherited_lock(other) is None  # another folder's lock file
        stranger = os.open(tmp_path / "run.lock", os.O_RDWR)  # the file, not the lock
        monkeypatch.setenv(LOCK_FD_ENV, str(stranger))
        assert inherited_lock(tmp_path) is None
        os.close(stranger)
    finally:
        os.close(mine)


def test_a_record_file_is_never_truncated_by_a_second_writer(tmp_path):
    path = tmp_path / "run_0.mcap"
    path.write_bytes(b"the first writer's bytes")
    with pytest.raises(FileExistsError):
        RunRecorder(path)
    assert path.read_bytes() == b"the first writer's bytes"


@pytest.mark.parametrize("mode", [["--inprocess"],
                                  pytest.param([], marks=[pytest.mark.ros, pytest.mark.slow])])
def test_a_second_resume_of_a_training_run_is_refused_and_the_run_goes_on(tmp_path, mode):
    run = tmp_path / "run"
    first = subprocess.Popen([*ESPO, *TRAIN, *mode, "--out", str(run)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while len(epochs(run)) < 1:
            assert first.poll() is None, first.stderr.read()
            assert time.monotonic() < deadline, "no first update in 240 s"
            time.sleep(0.1)
        second = subprocess.run([*ESPO, "train", *mode, "--resume", str(run)],
                                capture_output=True, text=True, timeout=120)
        assert first.wait(timeout=300) == 0, first.stderr.read()
    finally:
        if first.poll() is None:
            first.kill()
    assert second.returncode == 2, second.stdout + second.stderr
    assert second.stderr.strip().splitlines() == [
        f"espo: error: run folder {run} is in use by another training (pid {first.pid}); "
        "wait for it to end, or train into another folder"], second.stderr
    assert epochs(run) == [str(k) for k in range(20)]  # the first run, untouched
    assert sorted(p.name for p in run.glob("*.mcap")) == ["run_0.mcap"]
