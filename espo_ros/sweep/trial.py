"""The Tune trainable: one trial is one ``espo train`` process on its own run folder.

The run folder is the trial's checkpoint. A trial that starts (or is retried by Tune after
its worker or its training died) looks at OUT/runs/NAME first: finished, it reports and
returns; with a checkpoint, it continues with ``espo train --resume`` (bit for bit the run
that never stopped); else it starts the run anew. The training runs as a child process in
its own session that gets SIGTERM when the worker dies (PR_SET_PDEATHSIG), so a killed
worker leaves no training behind, and it holds the trial's lock file (an inherited flock)
for as long as it lives, so a retry never trains beside a training that is still stopping.
"""

from __future__ import annotations

import fcntl
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from ray import tune

from espo_ros.run.children import own_session
from espo_ros.sweep.spec import Trial
from espo_ros.sweep.trial_folder import checkpoint_epoch, number, progress_rows, set_aside

LOCK_TIMEOUT = 300.0  # a stopping training finishes its record within the launcher's 15+5 s
POLL_SECONDS = 1.0
REPORTED = {"epoch": "Train/Epoch", "samples": "TotalEnvSteps", "ep_ret": "Metrics/EpRet",
            "ep_cost": "Metrics/EpCost", "train_seconds": "Time/Total"}


class TrialFailed(RuntimeError):
    """The trial's training ended without finishing its updates (Tune retries it)."""


def _lock(path: Path) -> int:
    """An exclusive flock on ``path``; waits (at most LOCK_TIMEOUT) for a training of an
    earlier attempt that still holds it."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    deadline = time.monotonic() + LOCK_TIMEOUT
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return fd
        except BlockingIOError:
            if time.monotonic() > deadline:
                os.close(fd)
                raise TrialFailed(f"{path} is still held by an earlier attempt's training "
                                  f"after {LOCK_TIMEOUT:.0f} s") from None
            time.sleep(POLL_SECONDS)


def _report(row: dict[str, str], done: bool = False) -> None:
    tune.report({key: number(row, col) for key, col in REPORTED.items()} | {"done": done})


def run_trial(config: dict[str, Any]) -> None:
    """Tune's function trainable. ``config``: {"trial": Trial's fields, "out": OUT}."""
    trial = Trial(**{**config["trial"], "settings": tuple(config["trial"]["settings"])})
    runs = Path(config["out"]) / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    run_dir = runs / trial.name
    lock_fd = _lock(runs / f"{trial.name}.lock")
    try:
        done = checkpoint_epoch(run_dir)
        if done is not None and done >= trial.epochs:
            _report(progress_rows(run_dir)[-1], done=True)
            return
        if done is None and run_dir.exists():
            set_aside(run_dir)  # no update finished: start the run anew
        _train(trial, run_dir, resume=done is not None, lock_fd=lock_fd,
               log=runs / f"{trial.name}.log")
    finally:
        os.close(lock_fd)  # the child's inherited copy keeps the lock until it exits


def _train(trial: Trial, run_dir: Path, resume: bool, lock_fd: int, log: Path) -> None:
    command = [sys.executable, "-m", "espo_ros.cli", *trial.train_args(run_dir, resume)]
    with log.open("a") as out:
        out.write(f"\n== {time.strftime('%Y-%m-%dT%H:%M:%S')} {' '.join(command)}\n")
        out.flush()
        child = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL, preexec_fn=own_session,
                                 pass_fds=(lock_fd,), cwd=run_dir.parent)
    reported = 0
    try:
        while True:
            rc = child.poll()
            rows = progress_rows(run_dir)
            for row in rows[reported:]:
                _report(row)
            reported = max(reported, len(rows))
            if rc is not None:
                break
            time.sleep(POLL_SECONDS)
    finally:
        if child.poll() is None:  # Tune stops the trial: the training stops cleanly
            child.terminate()
    done = checkpoint_epoch(run_dir)
    if rc != 0 or done is None or done < trial.epochs:
        raise TrialFailed(f"espo train for {trial.name} exited {rc} after "
                          f"{done or 0} of {trial.epochs} updates (its log: {log})")
