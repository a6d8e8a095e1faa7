"""``espo sweep --status OUT``: each trial's state, updates, samples, time and ETA.

Read from files only (OUT/sweep.yaml, the run folders and Tune's experiment state), so it
works while the sweep runs, after it was killed, and on a machine without Ray running.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

from espo_ros.record.report_tables import format_table
from espo_ros.run.run_lock import LOCK_NAME
from espo_ros.sweep.spec import read_resolved
from espo_ros.sweep.trial_folder import checkpoint_epoch, number, progress_rows

EXPERIMENT = "tune"


@dataclass(frozen=True)
class TrialStatus:
    name: str
    state: str
    updates: int
    epochs: int
    samples: int
    seconds: float
    eta_seconds: float | None


def tune_states(out: Path) -> dict[str, tuple[str, int]]:
    """Trial name -> (Tune's status, failures so far) from the newest experiment state."""
    found: dict[str, tuple[str, int]] = {}
    states = sorted((out / EXPERIMENT).glob("experiment_state-*.json"))
    if not states:
        return found
    try:
        data = json.loads(states[-1].read_text())
        for entry in data.get("trial_data", []):
            trial = json.loads(entry[0]) if isinstance(entry[0], str) else entry[0]
            name = trial["config"]["trial"]["name"]
            run = json.loads(entry[1]) if len(entry) > 1 and isinstance(entry[1], str) else {}
            found[name] = (str(trial.get("status", "?")), int(run.get("num_failures", 0)))
    except (OSError, ValueError, KeyError, TypeError, IndexError):
        return {}  # being rewritten, or another Ray's format: the folders still tell
    return found


def held_here(lock_file: Path) -> bool | None:
    """Whether a process of this machine holds an flock on ``lock_file`` (/proc/locks), or
    None when that cannot be told (no such file, no /proc)."""
    try:
        st = lock_file.stat()
        table = Path("/proc/locks").read_text()
    except OSError:
        return None
    dev = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    return any(line.split()[5] == dev for line in table.splitlines()
               if len(line.split()) > 5 and line.split()[1] == "FLOCK")


def sweep_status(out: Path) -> list[TrialStatus]:
    spec = read_resolved(out)
    tune = tune_states(out)
    epochs = int(spec["epochs"])
    found = []
    for trial in spec["trials"]:
        run_dir = out / "runs" / trial["name"]
        rows = progress_rows(run_dir)
        done = checkpoint_epoch(run_dir) or 0
        seconds = number(rows[-1], "Time/Total") if rows else 0.0
        per_update = seconds / len(rows) if rows else math.nan
        state = tune.get(trial["name"], ("", 0))[0]
        if done >= epochs:
            state = "finished"
        elif state.upper() == "RUNNING" and held_here(run_dir / LOCK_NAME) is False:
            # Tune's last saved state of a sweep that was stopped: no training holds the
            # run folder's lock on this machine (trials on other hosts keep Tune's word).
            state = "stopped"
        elif not state:
            state = "started" if rows else "pending"
        eta = None if math.isnan(per_update) else per_update * (epochs - done)
        found.append(TrialStatus(trial["name"], state.lower(), done, epochs,
                                 int(number(rows[-1], "TotalEnvSteps")) if rows else 0,
                                 seconds, eta))
    return found


def _clock(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    minutes, secs = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}"


def status_text(out: Path) -> str:
    found = sweep_status(out)
    columns = ["trial", "state", "updates", "samples", "training time", "ETA (this trial)"]
    rows = [dict(zip(columns, [s.name, s.state, f"{s.updates}/{s.epochs}", s.samples,
                               _clock(s.seconds),
                               _clock(0.0 if s.state == "finished" else s.eta_seconds)]))
            for s in found]
    table = format_table(rows, columns, {"samples": ","})
    finished = sum(s.state == "finished" for s in found)
    return f"{out}: {finished} of {len(found)} trials finished\n{table}"
