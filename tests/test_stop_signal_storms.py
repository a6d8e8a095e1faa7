"""A storm of stop signals at any moment of a node's life is a clean stop, never a death.

Ctrl-C held down, or `ros2 launch` sending SIGTERM after SIGINT, reaches a node executable
wherever it is: importing torch and rclpy, inside ``rclpy.init``, building its node, serving,
or in its teardown. Each must end with exit 0, no traceback, and a recorder's file either
never created or finished (a 51-byte MCAP without footer is the failure this guards
against). The storm starts once the executable has reached its first line (its SIGTERM
handler is in place, read from /proc), at delays that fall into each phase of start-up.
"""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import pytest
from conftest import Proc, node_executable

from espo_ros.contract import EXIT_INTERRUPTED, EXIT_OK
from espo_ros.record.reader import require_complete

pytestmark = pytest.mark.ros

STORM_SECONDS = 30


def catches(pid: int, sig: signal.Signals) -> bool:
    """Whether the process has a handler for ``sig`` (its SigCgt mask in /proc)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    caught = next(int(line.split()[1], 16) for line in status.splitlines()
                  if line.startswith("SigCgt:"))
    return bool(caught >> (sig - 1) & 1)


def storm(proc: Proc, delay: float) -> int:
    """SIGINT and SIGTERM, 2 ms apart, from ``delay`` s after the executable's first line
    until it exits; its exit code."""
    deadline = time.monotonic() + 60
    while not catches(proc.popen.pid, signal.SIGTERM):
        assert proc.popen.poll() is None, f"exited before its first line:\n{proc.output}"
        assert time.monotonic() < deadline, "no SIGTERM handler within 60 s"
        time.sleep(0.001)
    time.sleep(delay)
    end = time.monotonic() + STORM_SECONDS
    while proc.popen.poll() is None and time.monotonic() < end:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                proc.popen.send_signal(sig)
            except ProcessLookupError:
                break
            time.sleep(0.002)
    try:
        return proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        pytest.fail(f"still running after {STORM_SECONDS} s of signals:\n{proc.output}")


# 0: the imports; 1.5: rclpy.init and the node's construction (on a quiet machine: the
# imports take about 1 s); 4: serving, so the storm runs into the teardown.
@pytest.mark.parametrize("delay", [0.0, 0.5, 1.0, 1.5, 2.0, 4.0])
def test_a_recorder_stormed_from_its_first_line_finishes_or_never_starts_its_file(
        procs, tmp_path: Path, delay: float) -> None:
    out = tmp_path / "storm.mcap"
    recorder = procs([node_executable("recorder_node"), "--ros-args", "-r",
                      "__ns:=/t_storm", "-p", f"output:={out}"])
    assert storm(recorder, delay) == EXIT_OK, recorder.output
    assert "Traceback" not in recorder.output
    if out.exists():
        require_complete(out)


@pytest.mark.parametrize("executable", ["sim_node", "learner_node"])
@pytest.mark.parametrize("delay", [0.0, 1.5])
def test_a_node_stormed_from_its_first_line_exits_0(procs, executable: str,
                                                     delay: float) -> None:
    node = procs([node_executable(executable), "--ros-args", "-r", "__ns:=/t_storm",
                  "-p", "connect_timeout:=60.0"] if executable == "learner_node" else
                 [node_executable(executable), "--ros-args", "-r", "__ns:=/t_storm"])
    assert storm(node, delay) == EXIT_OK, node.output
    assert "Traceback" not in node.output



def espo_train(procs, out: Path, ignore_sigint: bool = False) -> Proc:
    """`espo train` over ROS 2 from its installed executable (it holds stops from its first
    line); with SIGINT inherited as ignored, as under `cmd &` in a script."""
    def inherit_ignored() -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    return procs([node_executable("espo"), "train", "--epochs", "2", "--steps-per-epoch",
                  "400", "--num-envs", "2", "--out", str(out)],
                 preexec_fn=inherit_ignored if ignore_sigint else None)


def test_a_ctrl_c_while_espo_imports_stops_it_before_it_writes_anything(
        procs, launcher_picks_the_domain, tmp_path: Path) -> None:
    # Inherited as ignored, Python would have left SIGINT ignored until espo's main set its
    # handler: a Ctrl-C (or launch's SIGINT) in those seconds was lost and the run trained.
    out = tmp_path / "run"
    run = espo_train(procs, out, ignore_sigint=True)
    deadline = time.monotonic() + 60
    while not catches(run.popen.pid, signal.SIGTERM):  # its first line: the hold
        assert run.popen.poll() is None and time.monotonic() < deadline, run.output
        time.sleep(0.001)
    run.popen.send_signal(signal.SIGINT)
    assert run.wait(timeout=60) == EXIT_INTERRUPTED, run.output
    assert "Traceback" not in run.output
    assert not out.exists(), sorted(p.name for p in out.iterdir())


def test_a_stop_before_the_first_step_is_not_called_a_damaged_record(
        procs, launcher_picks_the_domain, tmp_path: Path) -> None:
    run = espo_train(procs, tmp_path / "run")
    run.wait_for("espo: recording to", timeout=120)  # the recorder is starting
    run.popen.send_signal(signal.SIGINT)
    assert run.wait(timeout=120) == EXIT_INTERRUPTED, run.output
    assert "Traceback" not in run.output
    assert "espo recover" not in run.output and "damaged" not in run.output, run.output
    assert "espo: stopped before the run's first step; " in run.output, run.output
