"""What a trial's run folder says: updates done, the checkpoint's epoch, progress rows.

Pure file reading, no Ray: ``espo sweep --status`` and the Tune trainable both use it. A run
folder is the one ``espo train --out`` writes (progress.csv, checkpoint.safetensors, the
record's parts); a trial is finished when its checkpoint holds all of its updates.
"""

from __future__ import annotations

import csv
import shutil
import time
from pathlib import Path

from safetensors import safe_open

CHECKPOINT = "checkpoint.safetensors"
ABANDONED = ".abandoned"


def checkpoint_epoch(run_dir: Path) -> int | None:
    """Updates done at the folder's checkpoint, or None when it has no readable one."""
    path = run_dir / CHECKPOINT
    if not path.is_file():
        return None
    try:
        with safe_open(str(path), "np") as f:  # the metadata only, no tensors
            return int(f.metadata()["epoch"])
    except Exception:  # half-written or foreign: no update to continue from
        return None


def progress_rows(run_dir: Path) -> list[dict[str, str]]:
    """progress.csv's rows (rewritten after each update, resumed runs too); [] if none."""
    try:
        with (run_dir / "progress.csv").open(newline="") as f:
            return list(csv.DictReader(f))
    except OSError:
        return []


def number(row: dict[str, str], key: str) -> float:
    try:
        return float(row.get(key, "nan"))
    except ValueError:
        return float("nan")


def set_aside(run_dir: Path) -> Path:
    """Moves a run folder that never finished an update out of the trial's way (it may
    hold a record of that attempt: nothing recorded is deleted) and returns where it went."""
    dest_dir = run_dir.parent / ABANDONED
    dest_dir.mkdir(exist_ok=True)
    dest = dest_dir / f"{run_dir.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    k = 1
    while dest.exists():
        k += 1
        dest = dest.with_name(f"{dest.name.rsplit('~', 1)[0]}~{k}")
    shutil.move(str(run_dir), str(dest))
    return dest
