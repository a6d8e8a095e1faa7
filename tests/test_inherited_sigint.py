"""SIGINT stops every command and node even when it was inherited as ignored.

A process started in the background of a non-interactive shell (`espo train ... &` in a
script, nohup, many CI runners) inherits SIGINT as SIG_IGN, and Python keeps it ignored
unless told otherwise: a learner then trained on through the SIGINT of ros2 launch or
`kill -INT` (seen when this suite itself ran in a script's background). Each child here
is exec'd with SIGINT ignored first, as such a shell does.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import Proc, node_executable

from espo_ros.contract import EXIT_INTERRUPTED, EXIT_OK

IGNORING_SIGINT = [sys.executable, "-c",
                   "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_IGN); "
                   "os.execv(sys.argv[1], sys.argv[1:])"]


def ignoring_sigint(cmd: list[str]) -> list[str]:
    return [*IGNORING_SIGINT, *cmd]


def sigint_ignored(pid: int) -> bool:
    """Whether the kernel shows SIGINT ignored for the process (SigIgn bit of signal 2)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigIgn:"):
            return bool(int(line.split()[1], 16) & (1 << (signal.SIGINT - 1)))
    raise AssertionError("no SigIgn line")


def test_the_wrapper_really_starts_a_child_with_sigint_ignored() -> None:
    child = subprocess.Popen(ignoring_sigint(["/bin/sleep", "30"]))
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:  # until the exec of sleep has happened
            if Path(f"/proc/{child.pid}/cmdline").read_bytes().startswith(b"/bin/sleep"):
                break
            time.sleep(0.01)
        assert sigint_ignored(child.pid)
        child.send_signal(signal.SIGINT)
        with pytest.raises(subprocess.TimeoutExpired):  # sleep does ignore it
            child.wait(timeout=1)
    finally:
        child.kill()
        child.wait(timeout=10)


@pytest.mark.slow
def test_inprocess_espo_train_stops_on_sigint_inherited_as_ignored(tmp_path: Path) -> None:
    proc = Proc(ignoring_sigint([sys.executable, "-m", "espo_ros.cli", "train", "--inprocess",
                                 "--no-record", "--epochs", "100", "--steps-per-epoch", "400",
                                 "--num-envs", "2", "--set", "critic_iters=1",
                                 "--out", str(tmp_path / "run")]))
    try:
        proc.wait_for("epoch    1/100", timeout=120)
        proc.popen.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == EXIT_INTERRUPTED, proc.output
        assert "checkpoint of update" in proc.output and "Traceback" not in proc.output
    finally:
        proc.stop()


@pytest.mark.ros
def test_every_node_stops_on_sigint_inherited_as_ignored(procs, tmp_path: Path) -> None:
    ns = "/t_ignint"
    sim = procs(ignoring_sigint([node_executable("sim_node"), "--ros-args", "-r",
                                 f"__ns:={ns}", "-p", "num_envs:=2"]))
    recorder = procs(ignoring_sigint([node_executable("recorder_node"), "--ros-args", "-r",
                                      f"__ns:={ns}", "-p", f"output:={tmp_path / 'r.mcap'}",
                                      "-p", f"sim_namespaces:=['{ns}']"]))
    learner = procs(ignoring_sigint([
        node_executable("learner_node"), "--ros-args", "-r", f"__ns:={ns}",
        "-p", f"sim_namespaces:=['{ns}']", "-p", "num_envs:=2", "-p", "epochs:=100",
        "-p", "steps_per_epoch:=200", "-p", "critic_iters:=1",
        "-p", f"run_dir:={tmp_path / 'run'}", "-p", "wait_for_recorder:=true"]))
    learner.wait_for("epoch    2/100", timeout=120)
    for proc in (learner, recorder, sim):  # the order ros2 launch would not guarantee either
        proc.popen.send_signal(signal.SIGINT)
        try:
            code = proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{proc.cmd[3]} still runs 30 s after SIGINT:\n{proc.output[-3000:]}")
        assert code == EXIT_OK, proc.output
        assert "Traceback" not in proc.output
