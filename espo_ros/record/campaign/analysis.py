"""The numbers of a campaign: per task and group (algo, variant), over its seeds.

"Final" is :func:`espo_ros.record.run_stats.run_final` (the episodes of the last 10% of
updates, :func:`espo_ros.record.report_data.episode_final`), and the statistics over seeds
(IQM and mean with stratified-bootstrap intervals, ESPO's probability of improvement, seeds
within b) are run_stats's, so that ``espo report RUN...`` and a campaign's report say the
same of the same runs.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from espo_ros.record.report_data import EPISODES, RunData, summary
from espo_ros.record.run_stats import COST, RET, add_improvements, finals_stats, run_final

from .folder import Campaign, CampaignRun
from .grid import ALGO_ORDER
from .paired import REFERENCE, paired_views
from .paper import PAPER_TARGETS
from .targets import (
    SMOOTH,
    TARGET_FRACTIONS,
    first_finite,
    fresh,
    ms,
    target_hit,
    time_per_sample,
    trailing_mean,
)

STEP_MODES = ("reward", "soft", "cost", "lagrangian", "projection")
"""The policy step's modes: the trainer's four, and PCPO's projection step."""
Groups = dict[str, dict[str, list[CampaignRun]]]


def group_runs(runs: list[CampaignRun]) -> Groups:
    """task -> group -> its finished runs in seed order; groups in ALGO_ORDER, a variant
    after its algorithm, other algorithms after those, as first seen."""
    by_task: Groups = {}
    for r in runs:
        if r.finished and r.run is not None:
            by_task.setdefault(r.trial.task, {}).setdefault(r.trial.group, []).append(r)
    order = {a: i for i, a in enumerate(ALGO_ORDER)}
    for task, groups in by_task.items():
        for members in groups.values():
            members.sort(key=lambda r: r.trial.seed)
        keys = sorted(enumerate(groups), key=lambda kv: (
            order.get(groups[kv[1]][0].trial.algo, len(order)),
            bool(groups[kv[1]][0].trial.variant), kv[0]))
        by_task[task] = {g: groups[g] for _, g in keys}
    return by_task


def _count(run: RunData, test: Any) -> int:
    return sum(1 for row in run.rows if test(row))


def group_numbers(members: list[CampaignRun]) -> dict[str, Any]:
    """One group's per-seed numbers on one task (lists in seed order)."""
    runs = [m.run for m in members]
    assert all(r is not None for r in runs)
    sums = [summary(r) for r in runs]
    algo = members[0].trial.algo
    rcfg = json.loads(runs[0].meta.get("config", "{}") or "{}")
    return {
        "algo": algo, "variant": members[0].trial.variant,
        "seeds": [m.trial.seed for m in members],
        "runs": [s["run"] for s in sums],
        "epochs_done": [s["epochs_done"] for s in sums],
        "total_env_steps": [s["total_env_steps"] for s in sums],
        "samples_used": [s["samples_used"] for s in sums],
        "final_ep_ret": [run_final(r, RET) for r in runs],
        "final_ep_cost": [run_final(r, COST) for r in runs],
        "cost_ok": [run_final(r, COST) <= r.cost_limit for r in runs],
        "mode_counts": {m: [s["mode_counts"].get(m, 0) for s in sums] for m in STEP_MODES},
        "top_ups": [s["top_ups"] for s in sums],
        "soft_and_conflict": [_count(r, lambda row: row.get("ESPO/SoftRegion")
                                     and row.get("ESPO/Conflict")) for r in runs],
        "cost_steps_on_stale_window": [_count(r, lambda row: row.get("ESPO/Mode") == "cost"
                                              and not row.get(EPISODES)) for r in runs],
        "episodes_per_update": [float(np.nanmean(r.column(EPISODES))) for r in runs],
        "updates_without_finished_episode": [int(np.sum(r.column(EPISODES) == 0))
                                             for r in runs],
        "wall_time_s": [s["wall_time_s"] for s in sums],
        "time_per_sample": [time_per_sample(r) for r in runs],
        "initial_ep_ret": [first_finite(r.column(RET)) for r in runs],
        "safety_start_epoch": rcfg.get("safety_start_epoch"),
        "zeta_effective": [rcfg.get("zeta_plus"), rcfg.get("zeta_minus")]
        if algo.startswith("espo") else [0.0, 0.0],
    }


def _add_finals_at_budget(A: dict[str, Any], groups: dict[str, list[CampaignRun]],
                          budget: float) -> None:
    """Every run cut at ESPO's mean total samples: "final" over the updates up to there."""
    for g, members in groups.items():
        keeps = [(m.run, m.run.column("TotalEnvSteps") <= budget + 1e-9) for m in members]
        A[g]["ep_ret_at_espo_budget"] = [run_final(r, RET, keep) for r, keep in keeps]
        A[g]["ep_cost_at_espo_budget"] = [run_final(r, COST, keep) for r, keep in keeps]


def _split_hits(hits: list[tuple[int, float] | None]) -> tuple[list, list]:
    """Per run (samples, seconds) to a target -> the samples and the seconds, None: a miss."""
    return ([None if h is None else h[0] for h in hits],
            [None if h is None else h[1] for h in hits])


def _add_targets(A: dict[str, Any], groups: dict[str, list[CampaignRun]], limit: float,
                 initial: float, best: float, task: str) -> dict[str, Any]:
    """Each run's samples and seconds to every target of TARGET_FRACTIONS and to the
    rebuttal's target of the task; returns the fractions' targets."""
    targets = {}
    for frac in TARGET_FRACTIONS:
        target, key = initial + frac * (best - initial), f"{frac:g}"
        targets[key] = {"fraction": frac, "target_ep_ret": target}
        for g, members in groups.items():
            samples, seconds = _split_hits([target_hit(m.run, target, limit) for m in members])
            A[g].setdefault("samples_to_target", {})[key] = samples
            A[g].setdefault("time_to_target_s", {})[key] = seconds
    rebuttal = PAPER_TARGETS.get(task)
    for g, members in groups.items():
        samples, seconds = _split_hits(
            [target_hit(m.run, rebuttal["target"], limit) for m in members] if rebuttal else [])
        A[g]["samples_to_rebuttal_target"] = samples
        A[g]["time_to_rebuttal_target_s"] = seconds
    return targets


def baselines(A: dict[str, Any]) -> list[str]:
    """The baselines among the groups: not ESPO, and not a variant (an ablation of ESPO is
    no baseline to save samples against)."""
    return [g for g, a in A.items() if g != REFERENCE and not a.get("variant")]


def task_numbers(task: str, groups: dict[str, list[CampaignRun]]) -> dict[str, Any]:
    """One task's results: per-group numbers, their statistics and the task-wide ones."""
    first = next(iter(groups.values()))[0].run
    limit = first.cost_limit
    A = {g: group_numbers(members) for g, members in groups.items()}
    budget = ms(A[REFERENCE]["total_env_steps"])[0] if REFERENCE in A else math.nan
    _add_finals_at_budget(A, groups, budget)
    best_group = max(A, key=lambda g: (math.isfinite(ms(A[g]["final_ep_ret"])[0]),
                                       ms(A[g]["final_ep_ret"])[0]))
    best = ms(A[best_group]["final_ep_ret"])[0]
    initial = ms([v for a in A.values() for v in a["initial_ep_ret"]])[0]
    targets = _add_targets(A, groups, limit, initial, best, task)
    n_updates = sum(len(m.run.rows) for ms_ in groups.values() for m in ms_)
    n_stale = sum(v for a in A.values() for v in a["updates_without_finished_episode"])
    envs = sorted({int(m.run.meta.get("num_envs", 0) or 0)
                   for ms_ in groups.values() for m in ms_})
    stats = {g: finals_stats(task, g, [str(s) for s in a["seeds"]], limit,
                             a["final_ep_ret"], a["final_ep_cost"]) for g, a in A.items()}
    add_improvements(list(stats.values()), REFERENCE)
    return {"cost_limit": limit, "config": json.loads(first.meta.get("config", "{}") or "{}"),
            "algos": A, "num_envs": envs[0] if len(envs) == 1 else envs,
            "updates_total": n_updates, "updates_without_finished_episode": n_stale,
            "stale_share": n_stale / n_updates if n_updates else math.nan,
            "stats": stats, "espo_budget": budget,
            "best_final_algo": best_group, "best_final_ep_ret": best,
            "initial_ep_ret": initial, "targets": targets, "paired": paired_views(A)}


def unfinished_numbers(r: CampaignRun) -> dict[str, Any]:
    """What an unfinished run has shown so far (it is in no other table)."""
    run, t = r.run, r.trial
    base = {"run": t.name, "task": t.task, "group": t.group, "seed": t.seed,
            "state": r.state, "epochs": r.epochs, "note": r.note}
    if run is None or not run.rows:
        return {**base, "updates_done": 0, "total_env_steps": 0, "last_ep_ret": math.nan,
                "last_ep_cost": math.nan, "rebuttal_target": None,
                "samples_to_rebuttal_target": None}
    ret = trailing_mean(run.column(RET)[fresh(run)], SMOOTH)
    cost = trailing_mean(run.column(COST)[fresh(run)], SMOOTH)
    rebuttal = PAPER_TARGETS.get(t.task)
    hit = target_hit(run, rebuttal["target"], run.cost_limit) if rebuttal else None
    return {**base, "updates_done": len(run.rows),
            "total_env_steps": int(run.rows[-1].get("TotalEnvSteps", 0)),
            "last_ep_ret": float(ret[-1]) if ret.size else math.nan,
            "last_ep_cost": float(cost[-1]) if cost.size else math.nan,
            "rebuttal_target": rebuttal["target"] if rebuttal else None,
            "samples_to_rebuttal_target": None if hit is None else hit[0]}


def analyse(campaign: Campaign) -> dict[str, Any]:
    """task -> :func:`task_numbers` over the campaign's finished runs."""
    return {task: task_numbers(task, groups)
            for task, groups in group_runs(campaign.runs).items()}
