"""`espo train --restarts N`: a learner killed by a signal is started again by the launcher.

Real processes over DDS: the launcher's sims and recorder stay up while the learner is
killed with SIGKILL twice; each restart resumes from the run folder's checkpoint, in a new
session and a new record file. The finished run must equal one resumed by hand (Ctrl-C,
then `espo train --resume`) after the same updates.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from test_hostile_peers import rows
from test_launcher_faults import child_pid

from espo_ros.record.reader import require_complete

pytestmark = [pytest.mark.ros, pytest.mark.slow]

EPOCHS = 6
SETTINGS = ["--epochs", str(EPOCHS), "--steps-per-epoch", "1600", "--num-envs", "2",
            "--set", "critic_iters=1", "--set", "checkpoint_every=1"]
RESUMED = re.compile(r"espo: resuming from \S+ after update (\d+)")


def espo_train(procs, out: Path, *extra: str):
    return procs([sys.executable, "-m", "espo_ros.cli", "train", *SETTINGS, "--out", str(out),
                  *extra])


def test_a_killed_learner_restarts_and_the_run_equals_one_resumed_by_hand(
        procs, launcher_picks_the_domain, tmp_path) -> None:
    run = espo_train(procs, tmp_path / "run", "--restarts", "2")
    for k in (2, 4):
        learner = child_pid(run.popen.pid, "learner_node")
        run.wait_for(f"epoch    {k}/{EPOCHS}", timeout=180)
        os.kill(learner, signal.SIGKILL)
        run.wait_for(f"restarting it (restart {k // 2} of 2) from the checkpoint", timeout=60)
    assert run.wait(timeout=300) == 0, run.output
    assert run.output.count("espo: learner_node was killed by SIGKILL (status 137)") == 2
    assert "espo: learner restarts: 2 of 2" in run.output
    assert "Traceback" not in run.output
    # Each learner session has its own finished record file; the summary names the bag.
    for part in range(3):
        require_complete(tmp_path / "run" / f"run_{part}.mcap")
    assert f"record {tmp_path / 'run'}\n" in run.output + "\n"
    # Resumed after update 2 and 4, or one earlier where the kill came before that
    # update's checkpoint was written (it follows the progress line).
    resumed = [int(k) for k in RESUMED.findall(run.output)]
    assert len(resumed) == 2 and resumed[0] in (1, 2) and resumed[1] in (3, 4), run.output

    # By hand: stopped with Ctrl-C after the same updates, resumed with --resume.
    ref = tmp_path / "by_hand"
    for k, extra in zip([*resumed, None], ([], ["--resume", str(ref)], ["--resume", str(ref)])):
        part = espo_train(procs, ref, *extra)
        if k is None:
            assert part.wait(timeout=300) == 0, part.output
            break
        part.wait_for(f"epoch    {k}/{EPOCHS}", timeout=180)
        part.popen.send_signal(signal.SIGINT)
        assert part.wait(timeout=120) == 130, part.output
        assert f"checkpoint of update {k} in" in part.output, part.output
    assert rows(tmp_path / "run" / "progress.csv") == rows(ref / "progress.csv")


@pytest.mark.parametrize("extra", [["--restarts", "-1"], ["--restarts", "1", "--inprocess"]])
def test_restarts_outside_ros_mode_or_below_zero_are_refused(extra, tmp_path) -> None:
    done = subprocess.run([sys.executable, "-m", "espo_ros.cli", "train", *SETTINGS,
                           "--out", str(tmp_path / "run"), *extra],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stdout + done.stderr
    assert done.stderr.strip().splitlines()[-1].startswith(
        f"espo: error: --restarts {extra[1]} is invalid; expected a count >= 0"), done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "run").exists()
