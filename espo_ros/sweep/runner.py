"""Runs a sweep's trials with Ray Tune, on this machine or on a Ray cluster.

Tune schedules the trials (``max_concurrent_trials``, one trial's CPUs each), retries a
trial whose worker or training died (``FailureConfig.max_failures``: the trainable continues
from the run folder's checkpoint) and keeps the experiment's state under OUT/tune, from
which ``--resume`` restores it (``Tuner.restore``) without training finished trials again.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import Any

import ray
from ray import tune
from ray.tune import Callback

from espo_ros.sweep.spec import SweepSpec
from espo_ros.sweep.trial import run_trial

EXPERIMENT = "tune"


def _trial_name(trial: Any) -> str:
    return trial.config["trial"]["name"]


class ProgressLines(Callback):
    """One line per update of each trial, and one when a trial ends, errs or is retried."""

    def __init__(self, stream=sys.stdout):
        self.stream = stream

    def _say(self, text: str) -> None:
        print(f"espo sweep: {text}", file=self.stream, flush=True)

    def on_trial_result(self, iteration, trials, trial, result, **info):
        epochs = trial.config["trial"]["epochs"]
        episodes = ("no episode finished" if math.isnan(result["ep_ret"]) else
                    f"EpRet {result['ep_ret']:.2f}, EpCost {result['ep_cost']:.2f}")
        self._say(f"{_trial_name(trial)}: update {int(result['epoch']) + 1}/{epochs}, "
                  f"{int(result['samples']):,} samples, {episodes}")

    def on_trial_complete(self, iteration, trials, trial, **info):
        self._say(f"{_trial_name(trial)}: finished")

    def on_trial_recover(self, iteration, trials, trial, **info):
        self._say(f"{_trial_name(trial)}: its training or worker died; Tune retries it "
                  "from its checkpoint")

    def on_trial_error(self, iteration, trials, trial, **info):
        self._say(f"{_trial_name(trial)}: failed, no retry left (its error: "
                  f"{trial.path}/error.txt)")


def start_ray(address: str | None, cpus: float | None) -> None:
    """Ray in this process (``cpus`` CPUs) or a connection to the cluster at ``address``."""
    # Ray's own progress tables would drown the per-update lines (verbose=0 keeps them off).
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    if address:
        ray.init(address=address, log_to_driver=False)
    else:
        # "local": a new instance even where `ray start` left a cluster on this machine
        # (plain ray.init() would join that one).
        ray.init(address="local", num_cpus=cpus, include_dashboard=False,
                 log_to_driver=False)


def tuner_for(spec: SweepSpec, out: Path, jobs: int | None, cpus_per_trial: float,
              max_failures: int, resume: bool) -> tune.Tuner:
    trainable = tune.with_resources(run_trial, {"cpu": cpus_per_trial})
    state = out / EXPERIMENT
    if resume and tune.Tuner.can_restore(state):
        return tune.Tuner.restore(str(state), trainable, resume_unfinished=True,
                                  resume_errored=True)
    trials = [{**t.as_dict(), "epochs": t.epochs, "steps_per_epoch": t.steps_per_epoch,
               "transport": t.transport} for t in spec.trials()]
    return tune.Tuner(
        trainable,
        param_space={"out": str(out), "trial": tune.grid_search(trials)},
        tune_config=tune.TuneConfig(max_concurrent_trials=jobs, trial_name_creator=_trial_name,
                                    trial_dirname_creator=_trial_name),
        run_config=tune.RunConfig(storage_path=str(out), name=EXPERIMENT, verbose=0,
                                  failure_config=tune.FailureConfig(max_failures=max_failures),
                                  callbacks=[ProgressLines()]))


def run_sweep(spec: SweepSpec, out: Path, jobs: int | None, cpus_per_trial: float,
              address: str | None, max_failures: int, resume: bool) -> list[str]:
    """Runs every trial to its end (or its last retry); the names of the failed trials."""
    start_ray(address, None if address else (jobs or 1) * cpus_per_trial)
    try:
        results = tuner_for(spec, out, jobs, cpus_per_trial, max_failures, resume).fit()
        return sorted(r.path.rsplit("/", 1)[-1] for r in results if r.error is not None)
    finally:
        ray.shutdown()
