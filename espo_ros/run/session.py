"""The epoch loop of a run, in both modes: rows, progress lines, checkpoints, resume."""

from __future__ import annotations

from pathlib import Path

from espo_ros.algo.checkpoint import load_checkpoint, save_checkpoint
from espo_ros.algo.trainer import Trainer
from espo_ros.config import TrainConfig, build_config
from espo_ros.run.folder import (
    RunFolder,
    progress_printer,
    resolve_checkpoint,
    short_epoch_warning,
)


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


def run_training(trainer: Trainer, folder: RunFolder, resume: str | Path | None,
                 extra_callbacks: list | None = None) -> None:
    """The epoch loop with the run folder's outputs: rows, progress lines, checkpoints."""
    cfg = trainer.cfg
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
            if trainer.epoch % cfg.checkpoint_every == 0 or trainer.epoch == cfg.epochs:
                save_trainer(trainer, folder.checkpoint_path())
    finally:
        folder.close()


