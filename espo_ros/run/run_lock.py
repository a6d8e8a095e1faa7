"""One training per run folder: an exclusive flock on RUN/run.lock for as long as it trains.

Whoever trains into a folder holds the lock: ``espo train --inprocess``, and over ROS the
launcher, which hands its locked file on to the learner node it starts (an inherited file
descriptor named by ESPO_RUN_LOCK_FD), so the lock lives as long as either of them. A
learner node started by hand takes the lock itself. A second training of the same folder,
e.g. a second ``--resume`` of one run at once, is refused in one line before it writes
anything. The kernel drops a flock when its holder dies, kill -9 too: no stale locks.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

LOCK_NAME = "run.lock"
LOCK_FD_ENV = "ESPO_RUN_LOCK_FD"


class RunFolderBusy(ValueError):
    """Another process trains into the run folder."""


def _holder(fd: int) -> str:
    try:
        text = os.pread(fd, 64, 0).decode(errors="replace").strip()
    except OSError:
        return ""
    return f" (pid {text})" if text.isdigit() else ""


def lock_run_folder(run_dir: Path) -> int:
    """The locked descriptor of RUN/run.lock (close it to release), or RunFolderBusy."""
    fd = os.open(Path(run_dir) / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _holder(fd)
        os.close(fd)
        raise RunFolderBusy(f"run folder {run_dir} is in use by another training{holder}; "
                            "wait for it to end, or train into another folder") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def inherited_lock(run_dir: Path) -> int | None:
    """The launcher's locked descriptor of this folder's lock file, when it passed one: the
    same file (device and inode) and a flock this process may take again (it shares the
    launcher's lock, so the call succeeds; anyone else's lock makes it fail)."""
    raw = os.environ.get(LOCK_FD_ENV, "")
    if not raw.isdigit():
        return None
    fd = int(raw)
    try:
        held, here = os.fstat(fd), os.stat(Path(run_dir) / LOCK_NAME)
        if (held.st_dev, held.st_ino) != (here.st_dev, here.st_ino):
            return None
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return None
    return fd


def hold_run_folder(run_dir: Path) -> int:
    """The lock for a training of ``run_dir``: the launcher's, or one taken here."""
    fd = inherited_lock(run_dir)
    return fd if fd is not None else lock_run_folder(run_dir)
