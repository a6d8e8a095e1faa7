"""The campaign report: README.md, results.json and one PNG per task, from a campaign folder.

Everything in it is computed from the runs' records or digests; nothing is read from
progress.csv, and nothing depends on the machine or the time it is built on, so building it
again from the same runs gives the same files. Its tables say "within / above / not
resolved" and "better / worse / not resolved" where a 95% interval decides
(docs/statistics.md); what the numbers mean for a claim is written in the docs, by people.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from espo_ros.config import build_config
from espo_ros.record.run_stats import BOOTSTRAP_REPS, BOOTSTRAP_SEED, CONFIDENCE, RLIABLE_VERSION
from espo_ros.record.run_verdicts import STATS_HEADING, cost_verdict

from .analysis import analyse, baselines, group_runs, unfinished_numbers
from .digests import write_if_changed
from .folder import Campaign
from .grid import ALGO_NAMES
from .markdown import bullets, fmt, kilo, table
from .paper import PAPER, PAPER_TARGETS, TRUST_REGION, paper_cell
from .plots import plot_tasks
from .tables import task_caveats, task_section
from .targets import SMOOTH, TARGET_FRACTIONS, ms


def _title(res: dict[str, Any]) -> str:
    groups = list(dict.fromkeys(g for t in res.values() for g in t["algos"]))
    names = [ALGO_NAMES.get(g, g) for g in groups]
    return f"{names[0]} vs {', '.join(names[1:])}" if len(names) > 1 else names[0]


def _trained_on(c: Campaign) -> str:
    """The machines and float kernels the runs were trained with (digests: other machines)."""
    counts: dict[str, int] = {}
    for r in c.finished:
        kernels = r.run.meta.get("float_kernels", "")
        key = (f"{r.run.meta.get('cpu', 'a CPU not recorded')}, float kernels "
               f"{kernels or 'not pinned (a record from before the pin)'}")
        counts[key] = counts.get(key, 0) + 1
    return "; ".join(f"{k} ({n} run{'s' if n > 1 else ''})" for k, n in counts.items())


# Each ``_..._section`` returns README.md lines; write_report joins them with "\n".
def _intro_section(c: Campaign, res: dict[str, Any], command: str) -> list[str]:
    runs = [r.run for r in c.finished]
    first = next(iter(next(iter(group_runs(c.runs).values())).values()))[0].run  # ESPO's
    versions = json.loads(first.meta.get("versions", "{}") or "{}")
    commits = sorted({r.meta.get("git_commit", "?") for r in runs})
    md = [f"# Campaign: {_title(res)}\n",
          f"Built by `{command}` from the runs' MCAP records or their digests "
          "(`espo_ros.record.campaign`); nothing here is read from progress.csv.\n"]
    if c.from_digests:
        md.append("Runs whose records were not on the machine that built this report were "
                  "read from their digests (`digests/NAME.json`: the records' update rows, "
                  f"with each record's size and SHA-256): {', '.join(c.from_digests)}.\n")
    spec = (f"`{c.folder.name}/sweep.yaml`, {len(c.spec.trials)} trials of "
            f"{c.spec.epochs} x {c.spec.steps_per_epoch}" if c.spec else
            "the runs' own (no sweep.yaml: task, algo and seed from each run's metadata)")
    md += [f"- Grid: {spec}; {len(c.finished)} finished, {len(c.unfinished)} unfinished",
           f"- One run: `{first.meta.get('command_line', '')}` (every run's own command "
           "line is in its MCAP `espo_run` record)",
           f"- Runs started {min(r.meta.get('started_at', '') for r in runs)} .. "
           f"{max(r.meta.get('started_at', '') for r in runs)}",
           f"- Runs trained on: {_trained_on(c)}; torch {versions.get('torch', '?')}, "
           f"mujoco {versions.get('mujoco', '?')}; git {', '.join(commits)}",
           f"- Transport: {', '.join(sorted({r.meta.get('transport', '?') for r in runs}))}; "
           + ", ".join(f"{task} {t['num_envs']} env(s) per run" for task, t in res.items())
           + "\n"]
    return md


HEADLINE_HEADER = [
    "task", "samples ESPO vs baselines (mean)", "ESPO saving", "paper (500 epochs)",
    "ESPO final EpRet / EpCost: IQM [95% CI]", "ESPO's final EpCost against b",
    "best baseline by final EpRet IQM: EpRet / EpCost", "P(ESPO > it) in final EpRet [95% CI]",
    "b", "envs", "updates that finished no episode, all runs",
    "ESPO soft updates (top-ups)",
    "ESPO wall-time saving vs trust-region baselines (paper: 21-38%)"]


def headline_row(task: str, t: dict[str, Any]) -> list[str] | None:
    """The task's headline row; None when ESPO was not run on it."""
    A, S = t["algos"], t["stats"]
    if "espo" not in A:
        return None
    base = baselines(A)
    es = ms(A["espo"]["total_env_steps"])[0]
    bs = ms([v for a in base for v in A[a]["total_env_steps"]])[0] if base else math.nan
    trpo_like = [a for a in TRUST_REGION if a in A]
    et = ms(A["espo"]["wall_time_s"])[0]
    bt = ms([v for a in trpo_like for v in A[a]["wall_time_s"]])[0] if trpo_like \
        else math.nan
    ranked = [a for a in base if math.isfinite(S[a].ret_iqm.point)]
    best = max(ranked, key=lambda a: S[a].ret_iqm.point) if ranked else None
    e = S["espo"]
    return [
        task, f"{es:,.0f} vs {bs:,.0f}", f"{fmt((bs - es) / bs * 100)}%",
        paper_cell(task, PAPER.get(task, {})),
        f"{e.ret_iqm.text('.1f')} / {e.cost_iqm.text('.1f')} ({e.n_ret} seeds)",
        f"{cost_verdict(e).label} ({e.within} of {e.n} seeds within)",
        (f"{best}: {S[best].ret_iqm.text('.1f')} / {S[best].cost_iqm.text('.1f')}")
        if best else "n/a",
        f"{e.improvement[best].text('.2f')}" if best else "n/a",
        f"{t['cost_limit']:g}", f"{t['num_envs']}",
        f"{t['updates_without_finished_episode']} of {t['updates_total']}",
        f"{fmt(ms(A['espo']['mode_counts']['soft'])[0])} "
        f"({fmt(ms(A['espo']['top_ups'])[0])})",
        f"{fmt((bt - et) / bt * 100)}%" if trpo_like else "no trust-region baseline run"]


def _headline_section(res: dict[str, Any]) -> list[str]:
    rows = [row for task, t in res.items() if (row := headline_row(task, t)) is not None]
    if not rows:
        return []
    return [
        "## Headline\n", table(HEADLINE_HEADER, rows),
        f"{STATS_HEADING} (docs/statistics.md). An update that finished no episode adds "
        "nothing to a final value. ESPO's cost is 'within' b only when the upper end of the "
        "CI of its final EpCost IQM is at or below b, 'above' only when the lower end is "
        "above b, else 'not resolved'. P(ESPO > it): the probability that a seed of ESPO "
        "ends with a higher final EpRet than a seed of the baseline (rliable's probability "
        "of improvement). Means ± std and every group are in the per-task tables.\n"]


SCALING_HEADER = [
    "task", "preset epochs x X", "here epochs x X", "num_envs",
    "steps per env per update: ESPO X(1+zeta-) / X / ESPO X(1+zeta+)", "safety_start_epoch",
    "zeta+ / zeta-", "h+ / h-", "b", "zeta, h, b = this tree's preset"]


def _scaling_row(task: str, t: dict[str, Any], epochs: int, steps: int) -> list[str]:
    cfg, preset, n = t["config"], build_config(task), t["num_envs"]
    zp, zm = cfg.get("zeta_plus") or 0.0, cfg.get("zeta_minus") or 0.0
    per_env = (f"{steps * (1 + zm) / n:,.0f} / {steps / n:,.0f} / "
               f"{steps * (1 + zp) / n:,.0f}" if isinstance(n, int) and n else "n/a")
    as_preset = all(cfg.get(k) == getattr(preset, k) for k in
                    ("zeta_plus", "zeta_minus", "h_plus", "h_minus", "cost_limit"))
    return [task, f"{preset.epochs} x {preset.steps_per_epoch}", f"{epochs} x {steps}",
            f"{n}", per_env, f"{preset.safety_start_epoch} -> {cfg.get('safety_start_epoch')}",
            f"{cfg.get('zeta_plus')} / {cfg.get('zeta_minus')}",
            f"{cfg.get('h_plus')} / {cfg.get('h_minus')}", f"{cfg.get('cost_limit')}",
            "yes" if as_preset else "NO"]


def _preset_budget(task: str) -> int:
    """The preset's (the paper's) samples per baseline run: epochs x X."""
    preset = build_config(task)
    return preset.epochs * preset.steps_per_epoch


def _scaling_section(res: dict[str, Any], epochs: int, steps: int) -> list[str]:
    rows = [_scaling_row(task, t, epochs, steps) for task, t in res.items()]
    shares = ", ".join(f"{epochs * steps / _preset_budget(task) * 100:.2f}% of the preset's "
                       f"{_preset_budget(task) / 1e6:g}M for {task}" for task in res)
    return ["## Scaling against the presets\n", table(SCALING_HEADER, rows),
            f"Budget per baseline run: {epochs} x {steps} = {epochs * steps:,} samples "
            f"({shares}). The settings are the first run's of each task (config.json); "
            "the last column compares them with `config/<task>.yaml` as it is in the tree "
            "that built this report, which may have changed since the runs.\n",
            bullets([f"{task}: updates that finished no episode: "
                     f"{t['updates_without_finished_episode']} of {t['updates_total']} over "
                     "all its runs (such an update reports, and decides its mode from, the "
                     "mean of the last 100 finished episodes)" for task, t in res.items()])]


def _variants_section(c: Campaign, res: dict[str, Any]) -> list[str]:
    rows = [[task, g, a["algo"], ", ".join(c.variants.get((task, g), [])) or "-"]
            for task, t in res.items() for g, a in t["algos"].items() if a["variant"]]
    if not rows:
        return []
    return ["## Variants\n", "A variant is its algorithm with the settings below (beyond "
            "those every trial of the task has, from sweep.yaml); it is no baseline in the "
            "headline, and ESPO's paired differences and probability of improvement include "
            "it.\n", table(["task", "group", "algo", "settings"], rows)]


def _unfinished_section(unfinished: list[dict[str, Any]]) -> list[str]:
    if not unfinished:
        return []
    rows = [[u["run"], u["state"], f"{u['updates_done']}/{u['epochs']}",
             f"{u['total_env_steps']:,}",
             f"{fmt(u['last_ep_ret'], '.2f')} / {fmt(u['last_ep_cost'], '.2f')}",
             "-" if u["rebuttal_target"] is None else
             (kilo(u["samples_to_rebuttal_target"]) if u["samples_to_rebuttal_target"]
              is not None else f"not reached in {u['total_env_steps']:,}"),
             u["note"] or "-"] for u in unfinished]
    return ["## Unfinished runs (in no table or plot above)\n",
            f"Their updates so far. EpRet / EpCost: mean of the last {SMOOTH} fresh updates.\n",
            table(["run", "state", "updates", "env steps", "EpRet / EpCost so far",
                   "samples to the rebuttal's target within the limit", "note"], rows)]


def _notes_section(res: dict[str, Any], epochs: int, steps: int) -> list[str]:
    notes = [f"Budgets are {epochs} epochs x X={steps} against the presets' "
             + ", ".join(f"{build_config(t).epochs} x {build_config(t).steps_per_epoch}"
                         for t in res)
             + ": final values are those at this budget, not a full run's. ESPO's samples "
             "per update are X(1+zeta-) unless the soft region meets a conflict (then "
             "X(1+zeta+)), so its saving depends on how often that happened in the phase of "
             "training covered."]
    for task, t in res.items():
        notes += task_caveats(task, t, epochs, steps)
    notes.append("Wall-clock times are the trainer's Time/Total and depend on what else the "
                 "machine ran beside each run; compare them only roughly, within a task.")
    return ["## Notes on the setup\n", bullets(notes)]


def _json_default(o: Any) -> Any:
    if hasattr(o, "as_dict"):  # run_stats.GroupStats and Estimate
        return o.as_dict()
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    return str(o)


def _budget(c: Campaign) -> tuple[int, int]:
    if c.spec is not None:
        return c.spec.epochs, c.spec.steps_per_epoch
    meta = c.finished[0].run.meta if c.finished else {}
    return int(meta.get("epochs", "0") or 0), int(meta.get("steps_per_epoch", "0") or 0)


def write_report(c: Campaign, dest: Path, command: str) -> dict[str, Any]:
    """DEST/README.md, DEST/results.json and DEST/<task>.png of the campaign (files left as
    they are when unchanged); returns results.json's data, its statistics as
    run_stats.GroupStats."""
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    res = analyse(c)
    epochs, steps = _budget(c)
    unfinished = [unfinished_numbers(r) for r in c.unfinished]
    if not res:
        md = ["# Campaign: no run finished yet\n", f"Built by `{command}`.\n"]
    else:
        md = _intro_section(c, res, command) + _headline_section(res)
        md += _scaling_section(res, epochs, steps) + _variants_section(c, res)
        for task, t in res.items():
            md += task_section(task, t, epochs, steps)
    md += _unfinished_section(unfinished)
    if res:
        md += _notes_section(res, epochs, steps)
    write_if_changed(dest / "README.md", "\n".join(md).encode())
    data = {"command": command, "epochs": epochs, "steps_per_epoch": steps,
            "num_envs": {task: t["num_envs"] for task, t in res.items()},
            "paper_targets": PAPER_TARGETS, "paper": PAPER,
            "target_fractions": list(TARGET_FRACTIONS), "target_smoothing_updates": SMOOTH,
            "statistics": {"library": f"rliable {RLIABLE_VERSION}", "method": "percentile, "
                           "stratified bootstrap", "reps": BOOTSTRAP_REPS,
                           "seed": BOOTSTRAP_SEED, "confidence": CONFIDENCE,
                           "final": "mean over the episodes of the last 10% of updates"},
            "tasks": res, "unfinished": unfinished,
            "variants": {f"{task} {g}": s for (task, g), s in c.variants.items()},
            "runs_from_digests": c.from_digests}
    text = json.dumps(data, indent=2, default=_json_default) + "\n"
    write_if_changed(dest / "results.json", text.encode())
    if res:
        plot_tasks(dest, group_runs(c.runs), res)
    return data
