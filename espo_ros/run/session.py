"""The epoch loop of a run, in both modes: rows, progress lines, checkpoints, resume."""

from __future__ import annotations

from pathlib import Path

import torch

from espo_ros.algo.checkpoint import load_checkpoint
from espo_ros.algo.state import resume_trainer, save_trainer
from espo_ros.algo.trainer import Callback, Trainer
from espo_ros.config import TrainConfig, build_config
from espo_ros.run.folder import (
    RunFolder,
    progress_printer,
    resolve_checkpoint,
    short_epoch_warning,
)


def config_from_checkpoint(path: str | Path, overrides: dict | None = None) -> TrainConfig:
    """The run's stored config, with overrides (typically a larger ``epochs``)."""
    _, meta = load_checkpoint(path)
    stored = dict(meta["config"])
    stored.pop("preset", None)
    task = stored.pop("task")
    stored.update(overrides or {})
    return build_config(task, overrides={**stored, "task": stored.get("task", task)})


def run_training(trainer: Trainer, folder: RunFolder, resume: str | Path | None,
                 extra_callbacks: list[Callback] | None = None) -> None:
    """The epoch loop with the run folder's outputs: rows, progress lines, checkpoints.

    Ends after ``cfg.epochs`` updates, or after the update whose callback returned False;
    either way the last update's checkpoint is written.
    """
    cfg = trainer.cfg
    # Process-wide, so it is set here by the run and not by the Trainer: 1 thread keeps
    # both modes bit-identical (float sums do not depend on a thread split) and leaves
    # cores to the sims.
    torch.set_num_threads(cfg.torch_threads)
    warning = short_epoch_warning(cfg, getattr(trainer.env, "max_episode_steps", 1000))
    if warning:
        print(warning, flush=True)
    if resume is not None:
        resume_trainer(trainer, resolve_checkpoint(resume))
    # The progress line comes last: once it shows, the update is in progress.csv and
    # published (or recorded).
    trainer.on_update += [folder.write_row, *(extra_callbacks or []), progress_printer(cfg)]
    try:
        while trainer.epoch < cfg.epochs:
            trainer.train_epoch()
            if (trainer.stop_requested or trainer.epoch % cfg.checkpoint_every == 0
                    or trainer.epoch == cfg.epochs):
                save_trainer(trainer, folder.checkpoint_path())
            if trainer.stop_requested:
                break
    finally:
        folder.close()
