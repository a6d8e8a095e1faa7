"""The launcher's child processes: how they are started, watched, stopped and reported.

Every child runs in its own session, so a terminal's Ctrl-C reaches only ``espo train``,
which forwards it in order (learner first, so the recorder still gets its last messages);
PR_SET_PDEATHSIG signals each child if the launcher dies, so nothing is left running.

Children are stopped with SIGTERM, which every node handles exactly like SIGINT (a clean
stop, file finished, exit 0): a child still importing when the run is stopped then ends
quietly instead of printing a KeyboardInterrupt traceback.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from espo_ros.contract import EXIT_SIGNAL_BASE

STOP_TIMEOUT = 15.0
ESCALATE_TIMEOUT = 5.0
PR_SET_PDEATHSIG = 1


def own_session() -> None:
    """preexec_fn of every child: its own session (no terminal signals) and SIGTERM when the
    launcher dies."""
    os.setsid()
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


@dataclass
class Child:
    name: str
    """How messages name it: ``sim_node /espo``, ``recorder_node``, ``learner_node``."""
    popen: subprocess.Popen
    log: Path | None = None

    def poll(self) -> int | None:
        return self.popen.poll()

    def status(self) -> int:
        """The exit status as a shell reports it: 128 + N for a child killed by signal N."""
        return exit_status(self.popen.returncode)

    def ended(self) -> str:
        """``exited with status 2`` or ``was killed by SIGKILL (status 137)``."""
        return describe_exit(self.popen.returncode)

    def last_lines(self, n: int = 5) -> str:
        if self.log is None or not self.log.exists():
            return ""
        with open(self.log, errors="replace") as f:
            lines = [line.rstrip() for line in deque(f, maxlen=n) if line.strip()]
        return f"; last lines of {self.log.name}:\n  " + "\n  ".join(lines) if lines else ""


def exit_status(returncode: int) -> int:
    return EXIT_SIGNAL_BASE - returncode if returncode < 0 else returncode


def describe_exit(returncode: int) -> str:
    if returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = f"signal {-returncode}"
        return f"was killed by {name} (status {exit_status(returncode)})"
    return f"exited with status {returncode}"


def stop(children: list[Child], timeout: float = STOP_TIMEOUT) -> list[Child]:
    """SIGTERM (clean shutdown, files finished), then SIGKILL; both bounded.

    Returns the children that did not stop within ``timeout`` of the SIGTERM.
    """
    late: list[Child] = []
    steps = ((signal.SIGTERM, timeout), (signal.SIGKILL, ESCALATE_TIMEOUT))
    for i, (sig, wait) in enumerate(steps):
        alive = [c for c in children if c.poll() is None]
        if not alive:
            break
        if i == 1:
            late = alive
        for c in alive:
            c.popen.send_signal(sig)
        deadline = time.monotonic() + wait
        for c in alive:
            try:
                c.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
    return late


class StopSignals:
    """SIGINT and SIGTERM to the launcher, remembered for the watch loop to forward.

    Only in the main thread (Python's rule for handlers); elsewhere signals act as before.
    """

    def __init__(self) -> None:
        self.received: list[signal.Signals] = []
        self._old: dict[int, object] = {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._on_signal)
        return self

    def _on_signal(self, signum: int, _frame) -> None:
        self.received.append(signal.Signals(signum))

    def __exit__(self, *_exc) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)

    @property
    def first(self) -> signal.Signals | None:
        return self.received[0] if self.received else None


class Heartbeat:
    """The recorder renews the mtime of this file every flush period; a stale one means the
    recorder has stopped making progress (stopped, deadlocked, stuck in a write)."""

    def __init__(self, path: Path, stall_timeout: float):
        self.path = path
        self.stall_timeout = stall_timeout
        path.unlink(missing_ok=True)

    def stale_for(self) -> float | None:
        """Seconds since the last beat when over the stall timeout; None before the first."""
        try:
            age = time.time() - self.path.stat().st_mtime
        except FileNotFoundError:
            return None  # not started yet: the learner's wait_for_recorder bounds that
        return age if age > self.stall_timeout else None

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)


class Progress:
    """Whether the learner has trained: progress.csv has grown since the launch (the learner
    creates it empty before its first reset and writes a row per update)."""

    def __init__(self, path: Path):
        self.path = path
        self._initial = self._size()

    def _size(self) -> int:
        try:
            return self.path.stat().st_size
        except FileNotFoundError:
            return 0

    def started(self) -> bool:
        return self._size() > self._initial
