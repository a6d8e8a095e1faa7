"""A run folder: progress.csv (OmniSafe's layout), config.json, checkpoints; progress lines."""

from __future__ import annotations

import csv
import json
import math
import sys
import time
from pathlib import Path
from typing import TextIO

from espo_ros.checkpoint import load_checkpoint, save_checkpoint
from espo_ros.config import TrainConfig, build_config
from espo_ros.trainer import METRIC_KEYS, Metrics, Trainer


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


def omnisafe_config(settings: dict) -> dict:
    """config.json as OmniSafe's plotter reads it (exp_name, algo, algo_cfgs.steps_per_epoch)
    next to every espo setting. Its plotter puts epoch * steps_per_epoch on the x axis, which
    ignores ESPO's varying sample counts: plot against TotalEnvSteps for those."""
    return {**settings, "exp_name": f"{settings.get('algo')}-{settings.get('task')}",
            "env_id": settings.get("task"),
            "algo_cfgs": {"steps_per_epoch": settings.get("steps_per_epoch")}}


class RunFolder:
    """Writes a run's progress.csv row by row (flushed), its config and its checkpoints."""

    def __init__(self, path: str | Path, cfg: TrainConfig, resume: bool = False):
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.cfg = cfg
        (self.path / "config.json").write_text(json.dumps(omnisafe_config(cfg.to_dict()),
                                                          indent=2, default=str))
        csv_path = self.path / "progress.csv"
        append = resume and csv_path.exists()
        self._file = csv_path.open("a" if append else "w", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=list(METRIC_KEYS),
                                      extrasaction="ignore")
        if not append:
            self._writer.writeheader()
            self._file.flush()

    def write_row(self, row: Metrics) -> None:
        self._writer.writerow(row)
        self._file.flush()

    def checkpoint_path(self) -> Path:
        return self.path / "checkpoint.safetensors"

    def close(self) -> None:
        self._file.close()


def checkpoint_meta(trainer: Trainer) -> dict:
    return {"config": trainer.cfg.to_dict(), "epoch": trainer.epoch,
            "total_steps": trainer.total_steps, "next_samples": trainer.next_samples}


def save_trainer(trainer: Trainer, path: Path) -> Path:
    return save_checkpoint(path, trainer.state_tensors(), checkpoint_meta(trainer))


def resume_trainer(trainer: Trainer, path: str | Path) -> None:
    """Loads weights, optimisers and counters; the envs restart from a fresh seeded reset."""
    tensors, meta = load_checkpoint(path)
    trainer.load_state_tensors(tensors)
    trainer.epoch = int(meta["epoch"])
    trainer.total_steps = int(meta["total_steps"])
    trainer.next_samples = int(meta["next_samples"])
    # A fresh reset seeded by the epoch, so resumed episodes differ from the first ones.
    trainer.reset_envs(trainer.cfg.seed + 7919 * trainer.epoch)


def config_from_checkpoint(path: str | Path, overrides: dict | None = None) -> TrainConfig:
    """The run's stored config, with overrides (typically a larger ``epochs``)."""
    _, meta = load_checkpoint(path)
    stored = dict(meta["config"])
    stored.pop("preset", None)
    task = stored.pop("task")
    stored.update(overrides or {})
    return build_config(task, overrides={**stored, "task": stored.get("task", task)})


def short_epoch_warning(cfg: TrainConfig, max_episode_steps: int) -> str | None:
    """A warning when an update is shorter than one episode per env.

    Then updates can finish no episode, and J_c (and so the mode) comes from the window of
    the last 100 finished episodes, which lags the policy (seen on SafetyReacher-v4 with
    X = 2000 and 8 envs). Only for tasks whose episodes always run their full length: where
    episodes end early (a falling Hopper) they finish every update anyway.
    """
    from espo_ros.tasks import FIXED_LENGTH_TASKS

    if cfg.task not in FIXED_LENGTH_TASKS:
        return None
    zeta_minus = cfg.effective_zeta[1]
    per_env = cfg.steps_per_epoch * (1 + zeta_minus) / cfg.num_envs
    if per_env >= max_episode_steps:
        return None
    return (f"espo: warning: an update gives each of the {cfg.num_envs} envs about "
            f"{per_env:.0f} steps, fewer than one {max_episode_steps}-step episode; updates "
            "that finish no episode take J_c from the last 100 finished episodes, which lags "
            "the policy. Fewer envs or a larger steps_per_epoch avoid it.")


def progress_printer(cfg: TrainConfig, stream: TextIO | None = None):
    def show(row: Metrics) -> None:
        print(format_progress(row, cfg), file=stream or sys.stdout, flush=True)
    return show
