"""A sample-efficiency campaign killed mid-run continues where it stopped (--continue) and
reports what a campaign that never stopped reports."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from espo_ros.record.run_parts import load_run_parts

REPO = Path(__file__).resolve().parent.parent
BENCH = [sys.executable, str(REPO / "bench" / "sample_efficiency.py"), "--tasks",
         "SafetyHopperVelocity-v1", "--algos", "pcrpo", "--seeds", "0", "--epochs", "4",
         "--steps-per-epoch", "400", "--num-envs", "SafetyHopperVelocity-v1=2", "--jobs", "1"]
NAME = "SafetyHopperVelocity-v1-pcrpo-s0-e2"
PER_ALGO = ("total_env_steps", "final_ep_ret", "final_ep_cost", "mode_counts",
            "samples_to_target", "epochs_done")


def bench(out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([*BENCH, "--out", str(out), *extra], capture_output=True, text=True,
                          timeout=400)


def metrics(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if not k.startswith("Time/")} for r in rows]


@pytest.mark.slow  # three small trainings and two reports
def test_a_killed_campaign_continues_and_reports_as_one_that_never_stopped(tmp_path):
    cut = tmp_path / "cut"
    proc = subprocess.Popen([*BENCH, "--out", str(cut)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    progress = cut / "runs" / NAME / "progress.csv"
    try:
        deadline = time.monotonic() + 300
        while not (progress.exists() and len(progress.read_text().splitlines()) >= 3):
            assert proc.poll() is None and time.monotonic() < deadline, "no 2 updates in time"
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the benchmark and its training, at once
        proc.wait(timeout=30)

    status = bench(cut, "--status")
    assert status.returncode == 0, status.stderr
    line = next(x for x in status.stdout.splitlines() if NAME in x)
    assert "| resumable |" in line and "/4 |" in line, status.stdout

    resumed = bench(cut, "--continue")
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert f"continue {NAME} from its checkpoint of update" in resumed.stdout
    whole = tmp_path / "whole"
    done = bench(whole)
    assert done.returncode == 0, done.stdout + done.stderr

    run, finished = load_run_parts(cut / "runs" / NAME)
    reference, _ = load_run_parts(whole / "runs" / NAME)
    assert len(finished) == 2 and finished[-1]
    assert metrics(run.rows) == metrics(reference.rows) and len(run.rows) == 4
    got, want = (json.loads((d / "results.json").read_text())["tasks"]
                 ["SafetyHopperVelocity-v1"]["algos"]["pcrpo"] for d in (cut, whole))
    for key in PER_ALGO:
        assert got[key] == want[key], key
    # Complete now: a second --continue trains nothing.
    again = bench(cut, "--continue", "--status")
    assert "| complete |" in next(x for x in again.stdout.splitlines() if NAME in x)
