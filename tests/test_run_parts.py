"""A run killed and resumed reads back, over its records, as the run that never stopped."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from espo_ros.record.reader import inspect
from espo_ros.record.report_data import load_run
from espo_ros.record.run_parts import load_part, load_run_parts

TRAIN = [sys.executable, "-m", "espo_ros.cli", "train", "--inprocess", "--steps-per-epoch",
         "400", "--num-envs", "2", "--set", "critic_iters=1", "--set", "checkpoint_every=2"]
EPOCHS = 5


def metrics(rows: list[dict]) -> list[dict]:
    """The rows without wall-clock columns (the only ones a resume may change)."""
    return [{k: v for k, v in r.items() if not k.startswith("Time/")} for r in rows]


@pytest.mark.slow  # three short trainings, one killed
def test_a_killed_and_resumed_run_reads_as_the_run_that_never_stopped(tmp_path: Path) -> None:
    whole = tmp_path / "whole"
    done = subprocess.run([*TRAIN, "--epochs", str(EPOCHS), "--out", str(whole)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    cut = tmp_path / "cut"
    proc = subprocess.Popen([*TRAIN, "--epochs", str(EPOCHS), "--out", str(cut)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        deadline = time.monotonic() + 200
        for line in proc.stdout:
            if line.startswith(f"epoch    3/{EPOCHS}"):
                proc.send_signal(signal.SIGKILL)  # no handler, no finished record
                break
            assert time.monotonic() < deadline, "no progress line of update 3 in time"
        proc.wait(timeout=30)
    finally:
        proc.kill()
    part0 = cut / "cut_0.mcap"
    assert not inspect(part0).complete
    resumed = subprocess.run([*TRAIN[:4], "--inprocess", "--resume", str(cut)],
                             capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr

    run, finished = load_run_parts(cut)
    assert finished == [False, True]
    reference = load_run(whole / "whole_0.mcap")
    assert metrics(run.rows) == metrics(reference.rows)
    assert [r["Train/Epoch"] for r in run.rows] == list(range(EPOCHS))
    assert run.meta["parts"] == "2" and run.meta["epochs"] == str(EPOCHS)
    assert "missing_updates" not in run.meta
    # Training time continues across the parts instead of restarting.
    times = [r["Time/Total"] for r in run.rows]
    assert times == sorted(times) and times[-1] > load_run(cut / "cut_1.mcap").rows[-1][
        "Time/Total"]
    # Killed after update 3 with the checkpoint of update 2: the second part trained update
    # 3 again, and the whole run keeps the second part's (the first part is left as it was).
    assert [r["Train/Epoch"] for r in load_part(part0)[0].rows] == [0, 1, 2]
    assert load_run(cut / "cut_1.mcap").rows[0]["Train/Epoch"] == 2
    assert not inspect(part0).complete
    # espo report of the folder reads the whole run too.
    report = subprocess.run([*TRAIN[:3], "report", str(cut), "--out", str(tmp_path / "rep"),
                             "--no-filmstrip"], capture_output=True, text=True, timeout=120)
    assert report.returncode == 0, report.stderr
    csv_rows = (tmp_path / "rep" / "cut" / "progress.csv").read_text().splitlines()
    assert len(csv_rows) == 1 + EPOCHS


def test_a_folder_without_records_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="holds no run record"):
        load_run_parts(tmp_path)
