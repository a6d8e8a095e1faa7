"""The epoch loop of a run, in both modes: rows, progress lines, checkpoints, resume."""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from espo_ros.algo.checkpoint import CheckpointError, load_checkpoint
from espo_ros.algo.state import (
    PREDATED,
    changed_settings,
    check_resumable,
    resume_trainer,
    save_state,
    trainer_state,
)
from espo_ros.algo.trainer import Callback, Trainer
from espo_ros.config import DECAYING, ConfigError, TrainConfig, build_config
from espo_ros.run.folder import (
    CheckpointWriteError,
    RunFolder,
    format_progress,
    progress_printer,
    resolve_checkpoint,
    short_epoch_warning,
)
from espo_ros.run.hints import CLI_HINTS, SettingHints
from espo_ros.run.signals import raise_terminated


def nothing_to_do(done: int, epochs: int, hints: SettingHints = CLI_HINTS) -> str:
    return (f"nothing to do: the checkpoint has {done} epochs done and {hints.epochs(epochs)} "
            f"asks for no more; ask for more ({hints.epochs(done + 1)} or above) to continue "
            "the run")


def config_from_checkpoint(path: str | Path, overrides: dict | None = None,
                           hints: SettingHints = CLI_HINTS) -> TrainConfig:
    """The run's stored config with overrides (typically a larger ``epochs``), checked.

    Refused (ConfigError, before any file is touched): a change of a setting fixed for the
    run's life (espo_ros/algo/state.py FIXED_ON_RESUME), or ``epochs`` not above the
    checkpoint's updates done. Other changes are printed.
    """
    _, meta = load_checkpoint(path)
    if (not isinstance(meta.get("config"), dict) or "epoch" not in meta
            or not isinstance(meta["config"].get("task"), str)):
        raise CheckpointError(f"{path}: its metadata holds no run config with a task and "
                              "no epoch; expected the checkpoint of `espo train`")
    stored = {**PREDATED, **meta["config"]}
    stored.pop("preset", None)
    if "sample_decay" in stored:  # runs before Algorithm 1's four separate switches
        old_decay = stored.pop("sample_decay")
        stored.update({f"decay_{name}": old_decay for name in DECAYING
                       if f"decay_{name}" not in stored})
    stored.update(overrides or {})
    # Every setting is given, so the task's preset changes nothing; a new task is refused
    # by check_resumable with both values.
    cfg = build_config(stored.pop("task"), overrides=stored)
    check_resumable(meta["config"], cfg.to_dict())
    if cfg.epochs <= int(meta["epoch"]):
        raise ConfigError(nothing_to_do(int(meta["epoch"]), cfg.epochs, hints))
    changed = changed_settings(meta["config"], cfg.to_dict())
    if changed:
        print("espo: resuming with changed settings: " + ", ".join(
            f"{k} {a!r} -> {b!r}" for k, (a, b) in changed.items()), flush=True)
    return cfg


def _sigterm_as_interrupt() -> Callable[[], None]:
    """SIGTERM raises Terminated, a KeyboardInterrupt, in the loop (so it checkpoints like
    Ctrl-C) where
    nobody else handles it; returns what puts the old handler back."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    old = signal.getsignal(signal.SIGTERM)
    if old is not signal.SIG_DFL:  # the learner node has its own handler
        return lambda: None
    signal.signal(signal.SIGTERM, raise_terminated)
    return lambda: signal.signal(signal.SIGTERM, old)


def run_training(trainer: Trainer, folder: RunFolder, resume: str | Path | None,
                 extra_callbacks: list[Callback] | None = None,
                 progress_line: Callable[[str], object] | None = None,
                 hints: SettingHints = CLI_HINTS) -> None:
    """The epoch loop with the run folder's outputs: rows, progress lines, checkpoints.

    Ends after ``cfg.epochs`` updates, or after the update whose callback returned False.
    Every stop writes the checkpoint of the last finished update: the end, a callback's
    stop, and anything raised out of the loop (Ctrl-C, SIGTERM, a sim lost), which is then
    raised on. An update cut short has changed the trainer half-way, so its state is never
    saved: after each update the loop keeps a copy of the trainer's state (0.4-1.5 MB,
    tens of milliseconds with 16 envs) and writes that copy. A resumed run first drops the
    progress rows the checkpoint has not seen (a run that went on after it).
    ``progress_line`` takes each update's progress line (a node's logger); default stdout.
    ``hints``: how the messages name the settings (espo's flags, or a node's parameters).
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
        path = resolve_checkpoint(resume)
        exact = resume_trainer(trainer, path)
        if trainer.epoch >= cfg.epochs:
            raise ConfigError(nothing_to_do(trainer.epoch, cfg.epochs, hints))
        cut = folder.cut_rows(trainer.epoch)
        print(f"espo: resuming from {path} after update {trainer.epoch}"
              + (f"; dropped {cut} later progress rows" if cut else "")
              + ("" if exact else "; the envs restart from a seeded reset (their state is "
                 "not in this process)"), flush=True)
    folder.write_config()
    last: dict[str, Any] = {"state": None, "epoch": trainer.epoch, "saved": trainer.epoch}

    def keep(_: object) -> None:
        last["state"], last["epoch"] = trainer_state(trainer), trainer.epoch

    def save() -> None:
        if last["state"] is not None and last["saved"] != last["epoch"]:
            try:
                save_state(folder.checkpoint_path(), last["state"])
            except OSError as err:
                raise CheckpointWriteError(folder, last["epoch"], last["saved"], err,
                                           hints) from None
            last["saved"] = last["epoch"]

    # The progress line comes last: once it shows, the update is in progress.csv, published
    # (or recorded) and kept for the checkpoint.
    show = (progress_printer(cfg) if progress_line is None
            else lambda row: progress_line(format_progress(row, cfg)))
    trainer.on_update += [folder.write_row, *(extra_callbacks or []), keep, show]
    restore_sigterm = _sigterm_as_interrupt()
    try:
        while trainer.epoch < cfg.epochs:
            trainer.train_epoch()
            if (trainer.stop_requested or trainer.epoch % cfg.checkpoint_every == 0
                    or trainer.epoch == cfg.epochs):
                save()
            if trainer.stop_requested:
                break
    except CheckpointWriteError:
        raise  # its message says which checkpoint stays; writing again would fail again
    except BaseException as err:
        reason = "interrupted" if isinstance(err, KeyboardInterrupt) else type(err).__name__
        if last["state"] is None:
            print(f"espo: stopped ({reason}) before an update finished: no new checkpoint",
                  file=sys.stderr, flush=True)
        else:
            save()
            print(f"espo: stopped ({reason}); checkpoint of update {last['epoch']} in "
                  f"{folder.checkpoint_path()}; continue it with {hints.resume(folder.path)}",
                  file=sys.stderr, flush=True)
        raise
    finally:
        restore_sigterm()
        folder.close()
