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
import time
from pathlib import Path

import pytest
from conftest import Proc, node_executable
from test_hostile_peers import rows
from test_launcher_faults import child_pid

from espo_ros.protocol import write_key_file
from espo_ros.record.reader import require_complete

pytestmark = [pytest.mark.ros, pytest.mark.slow]

EPOCHS = 6
SETTINGS = ["--epochs", str(EPOCHS), "--steps-per-epoch", "800", "--num-envs", "2",
            "--set", "critic_iters=1", "--set", "checkpoint_every=1"]
RESUMED = re.compile(r"espo: resuming from \S+ after update (\d+)")


def espo_info(path: Path) -> str:
    done = subprocess.run([sys.executable, "-m", "espo_ros.cli", "info", str(path)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    return done.stdout


def espo_train(procs, out: Path, *extra: str):
    return procs([sys.executable, "-m", "espo_ros.cli", "train", *SETTINGS, "--out", str(out),
                  *extra])


def test_a_killed_learner_restarts_and_the_run_equals_one_resumed_by_hand(
        procs, launcher_picks_the_domain, by_hand, tmp_path) -> None:
    run = espo_train(procs, tmp_path / "run", "--restarts", "2")
    for k in (2, 4):
        learner = child_pid(run.popen.pid, "learner_node")
        run.wait_for(f"epoch    {k}/{EPOCHS}", timeout=180)
        os.kill(learner, signal.SIGKILL)
        run.wait_for(f"restarting the learner (restart {k // 2} of 2) from the checkpoint",
                     timeout=60)
    assert run.wait(timeout=300) == 0, run.output
    assert run.output.count("espo: learner_node was killed by SIGKILL (status 137)") == 2
    assert "espo: restarts: 2 of 2: 0 sims lost, 0 rejoined; 2 learners lost" in run.output
    assert "Traceback" not in run.output
    # Each learner session has its own finished record file; the summary names the bag.
    for part in range(3):
        require_complete(tmp_path / "run" / f"run_{part}.mcap")
    assert f"record {tmp_path / 'run'}\n" in run.output + "\n"
    assert "Restarted:         restart 2 of 2: learner_node was killed by SIGKILL (status " \
        "137)" in espo_info(tmp_path / "run" / "run_2.mcap")
    # Resumed after update 2 and 4, or one earlier where the kill came before that
    # update's checkpoint was written (it follows the progress line).
    resumed = [int(k) for k in RESUMED.findall(run.output)]
    assert len(resumed) == 2 and resumed[0] in (1, 2) and resumed[1] in (3, 4), run.output

    assert rows(tmp_path / "run" / "progress.csv") == by_hand(resumed)


def test_a_killed_sim_is_started_again_and_the_run_equals_one_resumed_by_hand(
        procs, launcher_picks_the_domain, by_hand, tmp_path) -> None:
    """The launcher stops the learner (it checkpoints its last finished update), starts the
    sim again with its parameters and the learner from that checkpoint."""
    run = espo_train(procs, tmp_path / "run", "--restarts", "2")
    for k in (2, 4):
        run.wait_for(f"epoch    {k}/{EPOCHS}", timeout=180)
        os.kill(child_pid(run.popen.pid, "sim_node"), signal.SIGKILL)
        run.wait_for(f"restarting the learner (restart {k // 2} of 2) from the checkpoint",
                     timeout=60)
    assert run.wait(timeout=300) == 0, run.output
    assert run.output.count("espo: sim_node /espo was killed by SIGKILL (status 137) during "
                            "training") == 2
    assert "espo: restarts: 2 of 2: 2 sims lost, 2 rejoined; 0 learners lost" in run.output
    assert "continue it with" not in run.output  # the launcher does, not the user
    # Each restarted session's record says why it began (espo info reads /diagnostics).
    for part, why in ((0, None), (1, "restart 1 of 2"), (2, "restart 2 of 2")):
        info = espo_info(tmp_path / "run" / f"run_{part}.mcap")
        restarted = [ln for ln in info.splitlines() if ln.startswith("Restarted:")]
        assert restarted == ([] if why is None else [
            f"Restarted:         {why}: sim_node /espo was killed by SIGKILL (status 137) "
            "during training"]), info
    assert "Traceback" not in run.output
    for part in range(3):
        require_complete(tmp_path / "run" / f"run_{part}.mcap")
    assert (tmp_path / "run" / "sim0-3.log").exists()  # the third sim process's own log
    # A stopped learner checkpoints its last finished update: no update is redone.
    resumed = [int(k) for k in RESUMED.findall(run.output)]
    assert resumed == [2, 4], run.output
    assert rows(tmp_path / "run" / "progress.csv") == by_hand(resumed)


def test_a_learner_that_lost_its_remote_sim_is_started_again_and_it_rejoins(
        procs, tmp_path) -> None:
    """--remote-sims: a sim paused longer than the step timeout and its lease makes the
    learner end with status 3; the new learner finds the sim once it goes on."""
    ns = "/t_rejoin"
    key = write_key_file(tmp_path / "run.key")
    sim = procs([node_executable("sim_node"), "--ros-args", "-r", f"__ns:={ns}",
                 "-p", "num_envs:=2", "-p", f"key_file:={key}"])
    sim.wait_for("ready", timeout=60)
    run = espo_train(procs, tmp_path / "run", "--remote-sims", ns, "--key-file", str(key),
                     "--step-timeout", "3", "--restarts", "1")
    run.wait_for(f"epoch    2/{EPOCHS}", timeout=180)
    sim.popen.send_signal(signal.SIGSTOP)
    try:
        run.wait_for("espo: learner_node lost its sims: sim node(s) stopped answering",
                     timeout=60)
        time.sleep(11)  # past the sim's lease of the lost session (lease_timeout 10 s)
    finally:
        sim.popen.send_signal(signal.SIGCONT)
    assert run.wait(timeout=300) == 0, run.output
    assert "restarting the learner (restart 1 of 1) from the checkpoint" in run.output
    assert "espo: restarts: 1 of 1: 0 sims lost, 0 rejoined; 1 learner lost" in run.output
    assert RESUMED.findall(run.output) == ["2"], run.output
    assert len(rows(tmp_path / "run" / "progress.csv")) == EPOCHS


@pytest.fixture(scope="module")
def by_hand(tmp_path_factory):
    """The progress rows of a run stopped with Ctrl-C after each update of ``stops`` and
    resumed with --resume, to the end; one run per list of stops in this module. Called
    from a test that has launcher_picks_the_domain (the launcher picks its domain)."""

    made: dict[tuple[int, ...], list[dict[str, str]]] = {}

    def rows_for(stops: list[int]) -> list[dict[str, str]]:
        if tuple(stops) not in made:
            ref = tmp_path_factory.mktemp("by_hand") / "run"
            for k, extra in zip([*stops, None], [[], *(["--resume", str(ref)] for _ in stops)]):
                part = Proc([sys.executable, "-m", "espo_ros.cli", "train", *SETTINGS,
                             "--out", str(ref), *extra])
                try:
                    if k is None:
                        assert part.wait(timeout=300) == 0, part.output
                        break
                    part.wait_for(f"epoch    {k}/{EPOCHS}", timeout=180)
                    part.popen.send_signal(signal.SIGINT)
                    assert part.wait(timeout=120) == 130, part.output
                    assert f"checkpoint of update {k} in" in part.output, part.output
                finally:
                    part.stop()
            made[tuple(stops)] = rows(ref / "progress.csv")
        return made[tuple(stops)]
    return rows_for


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
