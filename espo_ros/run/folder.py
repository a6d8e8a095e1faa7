"""A run folder: progress.csv (OmniSafe's layout), config.json, checkpoint and record paths,
the progress line per update and the summary at the end."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import TextIO

import numpy as np

from espo_ros.algo.metrics import Metrics
from espo_ros.config import TrainConfig
from espo_ros.envs.tasks import FIXED_LENGTH_TASKS
from espo_ros.record.bag import bag_file_name, bag_files, bag_index
from espo_ros.record.metadata import omnisafe_config
from espo_ros.record.report_data import EPISODES, episode_final
from espo_ros.run.hints import CLI_HINTS, SettingHints


def default_run_name(cfg: TrainConfig) -> str:
    return f"{cfg.task}-{cfg.algo}-s{cfg.seed}-{time.strftime('%Y%m%d-%H%M%S')}"


def format_progress(row: Metrics, cfg: TrainConfig) -> str:
    """One terminal line per epoch: epoch, samples, EpRet, EpCost vs limit, mode, time."""
    def num(v: float | int | str | bool, fmt: str) -> str:
        return "nan" if isinstance(v, float) and math.isnan(v) else format(v, fmt)

    top = "+" if row["ESPO/ToppedUp"] else " "
    return (f"epoch {int(row['Train/Epoch']) + 1:4d}/{cfg.epochs} | samples "
            f"{int(row['ESPO/SamplesUsed']):6d}{top} total {int(row['TotalEnvSteps']):8d} | "
            f"EpRet {num(row['Metrics/EpRet'], '9.2f')} | EpCost "
            f"{num(row['Metrics/EpCost'], '8.2f')}/{cfg.cost_limit:g} | "
            f"{str(row['ESPO/Mode']):10s} | cos {num(row['ESPO/ConflictCosine'], '+.2f')} | "
            f"{num(row['Time/Epoch'], '.2f')}s")


def column_difference(header: list[str], keys: list[str]) -> str:
    """What a row's keys add to a header and what they no longer have (or: the order)."""
    extra = [k for k in keys if k not in header]
    missing = [k for k in header if k not in keys]
    if not extra and not missing:
        return "the same columns in another order"
    return "; ".join(part for part in (f"new columns {extra}" if extra else "",
                                       f"rows no longer have {missing}" if missing else "")
                     if part)


class RunFolder:
    """Writes a run's progress.csv row by row (flushed), its config and its checkpoints.

    The header is the first row's keys (the trainer's metrics, in the order its parts report
    them); every later row must have the same keys. A resumed run appends to an existing
    progress.csv only when that file's header equals its rows' keys.
    """

    def __init__(self, path: str | Path, cfg: TrainConfig, resume: bool = False):
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.cfg = cfg
        self.csv_path = self.path / "progress.csv"
        self._header: list[str] | None = None
        if resume and self.csv_path.exists():
            with open(self.csv_path, newline="") as f:
                self._header = next(csv.reader(f), None)
            self._file = self.csv_path.open("a", newline="")
        else:
            self._file = self.csv_path.open("w", newline="")
        self._writer: csv.DictWriter | None = None

    def write_config(self) -> None:
        """config.json: written once the run is sure to train (a resume refused by its
        checkpoint leaves the folder's config as it was)."""
        (self.path / "config.json").write_text(json.dumps(omnisafe_config(self.cfg.to_dict()),
                                                          indent=2, default=str))

    def write_row(self, row: Metrics) -> None:
        keys = list(row)
        if self._writer is None:
            if self._header is not None and self._header != keys:
                raise ValueError(
                    f"cannot append to {self.csv_path}: its header differs from this run's "
                    f"metrics ({column_difference(self._header, keys)}); resume into a new "
                    "run folder (--out)")
            self._writer = csv.DictWriter(self._file, fieldnames=keys)
            if self._header is None:
                self._writer.writeheader()
            self._header = keys
        elif keys != self._header:
            raise ValueError(
                f"update {row.get('Train/Epoch')} reports other metrics than the first row of "
                f"{self.csv_path} ({column_difference(self._header, keys)}): progress.csv "
                "has one header")
        self._writer.writerow(row)
        self._file.flush()

    def cut_rows(self, epoch: int) -> int:
        """Drops the rows of updates ``epoch`` and later (and a torn last row): a resumed
        run continues from an older checkpoint than the file's last row. Train/Epoch is the
        0-based index of the update, so a checkpoint after ``epoch`` updates keeps rows
        0..epoch-1. The file is rewritten atomically; returns the number of rows dropped."""
        if self._writer is not None or not self.csv_path.exists():
            return 0
        text = self.csv_path.read_text()
        rows = list(csv.reader(io.StringIO(text)))
        if not rows or "Train/Epoch" not in rows[0]:
            return 0
        header, body = rows[0], rows[1:]
        col = header.index("Train/Epoch")
        keep = [r for r in body if len(r) == len(header) and _epoch_of(r[col]) < epoch]
        if len(keep) == len(body) and text.endswith("\n"):
            return 0
        self._file.close()
        out = io.StringIO()
        csv.writer(out).writerows([header, *keep])
        atomic_write_text(self.csv_path, out.getvalue())
        self._file = self.csv_path.open("a", newline="")
        return len(body) - len(keep)

    def checkpoint_path(self) -> Path:
        return self.path / "checkpoint.safetensors"

    def close(self) -> None:
        self._file.close()


def _epoch_of(value: str) -> float:
    try:
        return float(value)
    except ValueError:
        return math.inf  # a torn row: dropped


class CheckpointWriteError(OSError):
    """The checkpoint could not be written (disk full, a file size limit, an I/O error).

    One line naming the file, the reason and what stays: the checkpoint of an earlier
    update (written atomically, so whole) or none; progress.csv and the record go on to the
    update that could not be kept."""

    def __init__(self, folder: RunFolder, epoch: int, saved: int, err: OSError,
                 hints: SettingHints = CLI_HINTS):
        reason = err.strerror or str(err)
        kept = (f"the checkpoint of update {saved} stays: continue with "
                f"{hints.resume(folder.path)}"
                if saved > 0 and folder.checkpoint_path().exists()
                else "no checkpoint of this run was written")
        super().__init__(f"cannot write the checkpoint of update {epoch} to "
                         f"{folder.checkpoint_path()}: {reason}; {kept}")


def atomic_write_text(path: Path, text: str) -> None:
    """A temp file in the same folder, fsync'd, renamed over ``path``: old or new, never
    half of one."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", newline="") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def short_epoch_warning(cfg: TrainConfig, max_episode_steps: int) -> str | None:
    """A warning when an update is shorter than one episode per env.

    Then some updates finish no episode, and J_c (and so the mode) comes from this update's
    cost per step times the horizon (ESPO/JcSource 1), an estimate, not a measured episode
    cost. Only for tasks whose episodes always run their full length: where episodes end
    early (a falling Hopper) they finish every update anyway.
    """
    if cfg.task not in FIXED_LENGTH_TASKS:
        return None
    zeta_minus = cfg.effective_zeta[1]
    per_env = cfg.steps_per_epoch * (1 + zeta_minus) / cfg.num_envs
    if per_env >= max_episode_steps:
        return None
    return (f"espo: warning: an update gives each of the {cfg.num_envs} envs about "
            f"{per_env:.0f} steps, fewer than one {max_episode_steps}-step episode; updates "
            "that finish no episode estimate J_c from their cost per step times the episode "
            "length (ESPO/JcSource 1). Fewer envs or a larger steps_per_epoch avoid it.")


def progress_printer(cfg: TrainConfig, stream: TextIO | None = None):
    def show(row: Metrics) -> None:
        print(format_progress(row, cfg), file=stream or sys.stdout, flush=True)
    return show


def resolve_checkpoint(resume: str | Path) -> Path:
    path = Path(resume)
    return path / "checkpoint.safetensors" if path.is_dir() else path


def claim_run_folder(path: Path, numbered: bool) -> Path:
    """Creates ``path`` for a new run, exclusively: a folder holds a run once it has a
    progress.csv, which is created here with O_EXCL, so two runs never share one. On a
    collision a ``numbered`` (default) name gets -2, -3, ...; an explicit one is refused."""
    for k in range(1, 1000):
        candidate = path if k == 1 else path.with_name(f"{path.name}-{k}")
        candidate.mkdir(parents=True, exist_ok=True)
        try:
            (candidate / "progress.csv").open("x").close()
            return candidate
        except FileExistsError:
            if not numbered:
                raise ValueError(
                    f"run folder {candidate} already holds a run (its progress.csv); give a "
                    f"new --out, or continue that run with --resume {candidate}") from None
    raise ValueError(f"no free run folder name after {path}-999")


def run_folder_for(cfg: TrainConfig, out: str | Path | None,
                   resume: str | Path | None) -> Path:
    """The run's folder, created for it: the checkpoint's own folder on --resume (the one
    legitimate reuse), else a new one (``claim_run_folder``)."""
    if resume is not None:
        own = resolve_checkpoint(resume).parent
        if out is None or Path(out).resolve() == own.resolve():
            return own
    if out is not None:
        return claim_run_folder(Path(out), numbered=False)
    return claim_run_folder(Path("runs") / default_run_name(cfg), numbered=True)


def new_log_path(run_dir: Path, name: str) -> Path:
    """``run_dir/name`` (e.g. sim0.log), or name-2.log, -3, ... when an earlier run of the
    folder (before a resume) left one: logs are never overwritten."""
    path = Path(run_dir) / name
    stem, suffix = path.stem, path.suffix
    k = 1
    while path.exists():
        k += 1
        path = path.with_name(f"{stem}-{k}{suffix}")
    return path


def new_recording_path(run_dir: Path) -> Path:
    """``<run folder>/<run folder name>_<N>.mcap``: rosbag2's name for the Nth file of the
    bag the run folder is (espo_ros/record/bag.py); 0 for a new run, the next free index
    for a resumed one, so an existing record is never overwritten."""
    run_dir = Path(run_dir).resolve()
    taken = [bag_index(p) for p in bag_files(run_dir)]
    return run_dir / bag_file_name(run_dir, max(taken, default=-1) + 1)


def print_run_summary(run_dir: Path, mcap: Path | None) -> None:
    """The end of a run at a glance, from its progress.csv (both modes write one);
    ``mcap`` names the record: one file, or the run folder (a bag of several)."""
    path = Path(run_dir) / "progress.csv"
    if not path.exists():
        return
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return

    def column(key: str) -> np.ndarray:
        return np.array([float(r[key]) if r.get(key) not in (None, "") else math.nan
                         for r in rows])

    def mean(key: str) -> float:  # the same "final" as espo info and espo report
        return episode_final(column(key), column(EPISODES))

    modes: dict[str, int] = {}
    for r in rows:
        modes[r["ESPO/Mode"]] = modes.get(r["ESPO/Mode"], 0) + 1
    top_ups = sum(r["ESPO/ToppedUp"] == "True" for r in rows)
    limit = float(rows[-1]["Metrics/CostLimit"])
    cost = mean("Metrics/EpCost")
    if math.isnan(cost):  # NaN is neither within nor above: say what happened
        final = f"no episode finished in the last 10% of updates (limit {limit:g})"
    else:
        final = (f"final EpRet {mean('Metrics/EpRet'):.2f}, final EpCost {cost:.2f} "
                 f"({'within' if cost <= limit else 'above'} the limit {limit:g})")
    print(f"espo: summary: {len(rows)} updates, {rows[-1]['TotalEnvSteps']} env steps, "
          f"{final}, update modes {modes}, top-ups {top_ups}"
          + (f"; record {mcap}" if mcap else ""), flush=True)
