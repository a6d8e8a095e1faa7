"""A campaign folder as data: its finished runs (from records or digests) and unfinished ones.

OUT holds ``runs/NAME/`` (``espo train --out`` run folders: ``NAME_0.mcap``, ``NAME_1.mcap``
... for a resumed run, ``config.json``), ``digests/NAME.json`` (a finished run whose records
are not on this machine) and, from a sweep, ``sweep.yaml`` (:mod:`.grid`). A run is finished
when its newest record is complete and the records hold every update of the budget; it is
then read from its records and its digest written (or confirmed unchanged). Whatever trained
the runs, this reads only what the folder holds.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError

from espo_ros.record.bag import bag_files
from espo_ros.record.report_data import RunData
from espo_ros.record.run_parts import load_run_parts

from .digests import FOLDER, digest_path, read_digest, write_digest
from .grid import SWEEP_FILE, SweepSpec, Trial, read_sweep, variant_settings

RECORDS, DIGEST, UNFINISHED, NOT_STARTED = "records", "digest", "unfinished", "not started"
EPOCH = "Train/Epoch"


@dataclass
class CampaignRun:
    """One run of the grid and what the folder holds of it."""

    trial: Trial
    state: str
    """:data:`RECORDS` or :data:`DIGEST` (finished), :data:`UNFINISHED` or :data:`NOT_STARTED`."""
    run: RunData | None = None
    """Its rows so far (None: no readable update)."""
    epochs: int = 0
    """The updates of its budget."""
    note: str = ""
    """Why an unfinished run has no rows (its records did not read)."""

    @property
    def finished(self) -> bool:
        return self.state in (RECORDS, DIGEST)


@dataclass
class Campaign:
    """The runs of a campaign folder, in the grid's order."""

    folder: Path
    runs: list[CampaignRun]
    spec: SweepSpec | None = None
    variants: dict[tuple[str, str], list[str]] = field(default_factory=dict)
    """(task, group) -> the settings that variant changes (from sweep.yaml)."""

    @property
    def finished(self) -> list[CampaignRun]:
        return [r for r in self.runs if r.finished]

    @property
    def unfinished(self) -> list[CampaignRun]:
        return [r for r in self.runs if not r.finished]

    @property
    def from_digests(self) -> list[str]:
        return [r.trial.name for r in self.runs if r.state == DIGEST]


def is_campaign_folder(path: Path) -> bool:
    """Whether ``path`` is a campaign folder (it has runs/, digests/ or sweep.yaml)."""
    p = Path(path)
    return p.is_dir() and any((p / n).exists() for n in ("runs", FOLDER, SWEEP_FILE))


def _config(run_dir: Path) -> dict[str, Any]:
    try:
        return dict(json.loads((run_dir / "config.json").read_text()))
    except (OSError, ValueError, TypeError):
        return {}


def _trial_of(name: str, meta: dict[str, str], cfg: dict[str, Any]) -> Trial:
    """The trial a run without sweep.yaml is: what its metadata (else config.json) says."""
    def get(key: str) -> str:
        return str(meta.get(key) or cfg.get(key) or "")

    seed, envs = get("seed"), get("num_envs")
    return Trial(name, get("task") or "unknown-task", get("algo") or "unknown-algo",
                 int(seed) if seed.isdigit() else 0, int(envs) if envs.isdigit() else 0)


def _check_trial(where: Path, trial: Trial, meta: dict[str, str]) -> None:
    """A run is the trial sweep.yaml names it for, or the folder is not that sweep's."""
    held = (meta.get("task"), meta.get("algo"), meta.get("seed"))
    if held != (trial.task, trial.algo, str(trial.seed)):
        raise ValueError(f"{where} holds task/algo/seed {'/'.join(map(str, held))}, but "
                         f"{SWEEP_FILE}'s trial {trial.name} is {trial.task}/{trial.algo}/"
                         f"{trial.seed}; expected the runs of that sweep")


def _epochs(spec: SweepSpec | None, meta: dict[str, str], cfg: dict[str, Any]) -> int:
    if spec is not None:
        return spec.epochs
    text = str(meta.get("epochs") or cfg.get("epochs") or "0")
    return int(text) if text.isdigit() else 0


def _load_run(out: Path, name: str, trial: Trial | None, spec: SweepSpec | None
              ) -> CampaignRun | None:
    """Run NAME of OUT: finished from its records (its digest written), else from its
    digest, else unfinished with its rows so far; None when OUT has nothing of it and no
    trial names it."""
    run_dir, digest = out / "runs" / name, digest_path(out, name)
    cfg = _config(run_dir)
    run, note, done = None, "", False
    if bag_files(run_dir):
        try:
            run, parts = load_run_parts(run_dir)
            done = parts[-1]
        except (ValueError, McapError) as e:  # killed before its first update, say
            note = str(e)
    if run is not None:
        t = trial or _trial_of(name, run.meta, cfg)
        if trial is not None:
            _check_trial(run_dir, trial, run.meta)
        epochs = _epochs(spec, run.meta, cfg)
        if (done and "missing_updates" not in run.meta
                and int(run.rows[-1][EPOCH]) == epochs - 1):
            write_digest(digest, run, bag_files(run_dir), cfg)
            return CampaignRun(t, RECORDS, run, epochs)
    if digest.exists():
        held, _ = read_digest(digest, name)
        t = trial or _trial_of(name, held.meta, {})
        if trial is not None:
            _check_trial(digest, trial, held.meta)
        planned = _epochs(spec, held.meta, {})
        if int(held.rows[-1][EPOCH]) == planned - 1:
            return CampaignRun(t, DIGEST, held, planned)
        if run is None:  # a digest of another budget than the sweep's
            return CampaignRun(t, UNFINISHED, held, planned,
                               f"{digest.name} holds {len(held.rows)} of {planned} updates")
    if run is not None:
        return CampaignRun(t, UNFINISHED, run, epochs)
    if trial is None and not cfg:
        return None
    t = trial or _trial_of(name, {}, cfg)
    return CampaignRun(t, UNFINISHED if run_dir.is_dir() else NOT_STARTED, None,
                       _epochs(spec, {}, cfg), note)


def _names(out: Path) -> list[str]:
    """Without sweep.yaml: every run folder and digest of OUT, by name."""
    folders = {p.name for p in (out / "runs").glob("*") if p.is_dir()}
    # A run name has no dot (grid.run_name); other files there are a scheduler's own.
    digests = {p.stem for p in (out / FOLDER).glob("*.json") if "." not in p.stem}
    return sorted(folders | digests)


def load_campaign(out: Path) -> Campaign:
    """The campaign in folder OUT, every finished run's digest written or confirmed;
    ValueError, in one line, when OUT holds no run or a file that does not read."""
    out = Path(out)
    if not out.is_dir():
        raise ValueError(f"{out}: no such campaign folder (expected a folder with runs/, "
                         f"{FOLDER}/ or {SWEEP_FILE})")
    spec = read_sweep(out / SWEEP_FILE) if (out / SWEEP_FILE).exists() else None
    if spec is not None:
        runs = [_load_run(out, t.name, t, spec) for t in spec.trials]
    else:
        runs = [_load_run(out, name, None, None) for name in _names(out)]
    found = [r for r in runs if r is not None]
    if not any(r.run is not None for r in found):
        raise ValueError(f"{out}: no run with recorded updates; expected run folders "
                         f"runs/NAME/ (espo train --out) with their records, or "
                         f"{FOLDER}/NAME.json digests of finished runs")
    return Campaign(out, found, spec, variant_settings(spec.trials) if spec else {})
