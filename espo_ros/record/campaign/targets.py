"""Per run: samples (and seconds) to a reward target within the cost limit, time per sample.

Only fresh updates count (those that finished an episode: the trainer reports the window of
the last 100 finished episodes when an update finishes none), and a target is reached at the
first fresh update whose last :data:`SMOOTH` fresh updates' mean EpRet is at or above it and
mean EpCost at or below the limit.
"""

from __future__ import annotations

import math

import numpy as np

from espo_ros.record.report_data import EPISODES, RunData

SMOOTH = 3
"""Trailing fresh updates averaged for the samples-to-target test."""
TARGET_FRACTIONS = (0.5, 0.8)
"""Targets between the initial and the best final EpRet of a task (initial + f x span)."""
RET, COST = "Metrics/EpRet", "Metrics/EpCost"


def trailing_mean(values: np.ndarray, k: int) -> np.ndarray:
    """Per position the mean of the finite values among the last ``k`` (NaN when none)."""
    out = np.full(values.shape, np.nan)
    for i in range(values.size):
        window = values[max(0, i - k + 1):i + 1]
        window = window[np.isfinite(window)]
        if window.size:
            out[i] = window.mean()
    return out


def fresh(run: RunData) -> np.ndarray:
    """Updates whose EpRet/EpCost come from episodes finished in that update."""
    return run.column(EPISODES) > 0


def target_hit(run: RunData, target: float, limit: float) -> tuple[int, float] | None:
    """(TotalEnvSteps, Time/Total) at the first fresh update at which the mean of the last
    SMOOTH fresh updates' EpRet is >= target and of their EpCost <= limit; None when never."""
    mask = fresh(run)
    ret = trailing_mean(run.column(RET)[mask], SMOOTH)
    cost = trailing_mean(run.column(COST)[mask], SMOOTH)
    ok = np.isfinite(ret) & np.isfinite(cost) & (ret >= target) & (cost <= limit)
    idx = np.flatnonzero(ok)
    if not idx.size:
        return None
    return (int(run.column("TotalEnvSteps")[mask][idx[0]]),
            float(run.column("Time/Total")[mask][idx[0]]))


def samples_to_target(run: RunData, target: float, limit: float) -> int | None:
    hit = target_hit(run, target, limit)
    return None if hit is None else hit[0]


def time_per_sample(run: RunData) -> dict[str, float]:
    """Where a run's training time went, per sample: the rollout's seconds per env step and
    the update's seconds per sample of its batch, over all updates and over ESPO's topped-up
    and other updates apart (a top-up computes both directions twice: once on the first
    batch to decide, once on the whole batch). NaN where no update of the kind ran."""
    steps = np.diff(run.column("TotalEnvSteps"), prepend=0.0)
    rollout, update = run.column("Time/Rollout"), run.column("Time/Update")
    topped = np.asarray([bool(row.get("ESPO/ToppedUp")) for row in run.rows])

    def per_sample(seconds: np.ndarray, mask: np.ndarray) -> float:
        n = float(steps[mask].sum())
        return float(seconds[mask].sum()) / n if n else math.nan

    every = np.ones(steps.shape, dtype=bool)
    return {"rollout_s_per_step": per_sample(rollout, every),
            "update_s_per_sample": per_sample(update, every),
            "update_s_per_sample_topped_up": per_sample(update, topped),
            "update_s_per_sample_not_topped_up": per_sample(update, ~topped)}


def first_finite(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite[0]) if finite.size else math.nan


def ms(values: list[float | None]) -> tuple[float, float]:
    """(mean, population std) of the finite values; NaN, NaN when there is none."""
    arr = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if not arr.size:
        return math.nan, math.nan
    return float(arr.mean()), float(arr.std())
