"""Entry points of ``espo train``: in-process, and over ROS 2 (separate processes)."""

from __future__ import annotations

from pathlib import Path

from espo_ros.config import TrainConfig
from espo_ros.launcher import new_recording_path
from espo_ros.run import (RunFolder, default_run_name, progress_printer, resume_trainer,
                          short_epoch_warning,
                          save_trainer)
from espo_ros.trainer import Trainer
from espo_ros.vector_env import SafeVectorEnv


def print_run_summary(run_dir: Path, mcap: Path | None) -> None:
    """The end of a run at a glance, from its progress.csv (both modes write one)."""
    import csv
    import math

    path = Path(run_dir) / "progress.csv"
    if not path.exists():
        return
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    tail = rows[-max(1, math.ceil(len(rows) / 10)):]

    def mean(key: str) -> float:
        vals = [float(r[key]) for r in tail if r[key] not in ("", "nan")]
        return sum(vals) / len(vals) if vals else math.nan

    modes: dict[str, int] = {}
    for r in rows:
        modes[r["ESPO/Mode"]] = modes.get(r["ESPO/Mode"], 0) + 1
    top_ups = sum(r["ESPO/ToppedUp"] == "True" for r in rows)
    limit = float(rows[-1]["Metrics/CostLimit"])
    cost = mean("Metrics/EpCost")
    print(f"espo: summary: {len(rows)} updates, {rows[-1]['TotalEnvSteps']} env steps, "
          f"final EpRet {mean('Metrics/EpRet'):.2f}, final EpCost {cost:.2f} "
          f"({'within' if cost <= limit else 'above'} the limit {limit:g}), update modes "
          f"{modes}, top-ups {top_ups}" + (f"; record {mcap}" if mcap else ""), flush=True)


def resolve_checkpoint(resume: str | Path) -> Path:
    path = Path(resume)
    return path / "checkpoint.safetensors" if path.is_dir() else path


def run_folder_for(cfg: TrainConfig, out: str | Path | None,
                   resume: str | Path | None) -> Path:
    if out is not None:
        return Path(out)
    if resume is not None:
        return resolve_checkpoint(resume).parent
    return Path("runs") / default_run_name(cfg)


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


def train_inprocess(cfg: TrainConfig, out: str | Path | None = None,
                    resume: str | Path | None = None, record: bool = True) -> int:
    path = run_folder_for(cfg, out, resume)
    env = SafeVectorEnv(cfg.task, cfg.num_envs)
    folder = RunFolder(path, cfg, resume=resume is not None)
    print(f"espo: training {cfg.algo} on {cfg.task} in-process, run folder {path}",
          flush=True)
    if not record:
        trainer = Trainer(cfg, env)
        try:
            run_training(trainer, folder, resume)
        finally:
            env.close()
    else:
        from espo_ros.inprocess_record import InprocessRecorder, RecordingVectorEnv
        from espo_ros.run_record import run_metadata

        mcap = new_recording_path(path)
        print(f"espo: recording to {mcap}", flush=True)
        with InprocessRecorder(mcap, cfg, run_metadata(cfg, "inprocess")) as recorder:
            recorded_env = RecordingVectorEnv(env, recorder)
            trainer = Trainer(cfg, recorded_env)
            try:
                run_training(trainer, folder, resume,
                             [lambda row: recorder.write_update(row, trainer)])
            finally:
                recorded_env.close()
    print_run_summary(path, mcap if record else None)
    return 0


def train_ros(cfg: TrainConfig, out: str | Path | None = None,
              resume: str | Path | None = None, sim_nodes: int = 1, record: bool = True,
              step_timeout: float = 10.0) -> int:
    from espo_ros.launcher import launch_training

    run_dir = run_folder_for(cfg, out, resume)
    mcap = new_recording_path(run_dir) if record else None
    code = launch_training(cfg, run_dir=run_dir, resume=resume, sim_nodes=sim_nodes,
                           record=record, step_timeout=step_timeout, recording_path=mcap)
    print_run_summary(run_dir, mcap)
    return code
