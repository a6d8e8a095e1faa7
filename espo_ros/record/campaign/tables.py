"""The campaign report's per-task chapters: samples, targets, finals, pairs, mix, wall time."""

from __future__ import annotations

import math
from typing import Any

from espo_ros.record.run_verdicts import STATS_HEADING, cost_verdict, improvement_verdict

from .analysis import STEP_MODES
from .markdown import fmt, kilo, minutes, paired_cell, pm, table
from .paper import PAPER, PAPER_MIX, PAPER_TARGETS, PAPER_TIME, paper_samples
from .targets import SMOOTH, ms


def _samples_section(task: str, A: dict[str, Any], epochs: int, steps: int) -> list[str]:
    """Total samples per algorithm (the paper's Tables 1 and 2)."""
    md = ["### Total samples (paper Tables 1 and 2)\n"]
    paper = PAPER.get(task)
    if paper:
        md.append(f"Paper (500 epochs): ESPO {paper['espo_samples'] / 1e6:.1f}M vs "
                  f"{paper['baseline_samples'] / 1e6:.0f}M for every baseline "
                  f"(-{paper['saving_pct']:g}%).\n")
    espo_samples = ms(A["espo"]["total_env_steps"])[0] if "espo" in A else math.nan
    rows = []
    for algo, a in A.items():
        m, s = ms(a["total_env_steps"])
        saving = (m - espo_samples) / m * 100 if algo != "espo" and m else math.nan
        rows.append([algo, f"{m:,.0f} ± {s:,.0f}", f"{m / (epochs * steps) * 100:.1f}%",
                     "-" if algo == "espo" else f"{fmt(saving, '.1f')}%"])
    md.append(table(["algo", "total samples (mean ± std over seeds)",
                     "of the fixed budget", "ESPO's saving vs this algo"], rows))
    return md


def _rebuttal_section(task: str, t: dict[str, Any]) -> list[str]:
    """Samples to the rebuttal's EpRet target within the limit, beside the rebuttal's."""
    rebuttal = PAPER_TARGETS.get(task)
    if not rebuttal:
        return []
    target = rebuttal["target"]
    rows = []
    for algo, a in t["algos"].items():
        hits = a["samples_to_rebuttal_target"]
        got = [h for h in hits if h is not None]
        m, s = ms(got)
        budget = max(a["total_env_steps"])
        paper = (paper_samples(rebuttal["samples"][algo]) if algo in rebuttal["samples"]
                 else "not in the rebuttal")
        rows.append([algo, f"{kilo(m)} ± {kilo(s)}" if got else
                     f"not reached in {budget / 1e6:.2f}M",
                     minutes(a["time_to_rebuttal_target_s"]), f"{len(got)}/{len(hits)}",
                     paper])
    text = (f"The rebuttal's Table 1 counts the samples until EpRet reaches {target:g} with "
            f"EpCost within b = {t['cost_limit']:g}. Here a run reaches it at the first fresh "
            f"update where the mean EpRet of its last {SMOOTH} fresh updates is >= {target:g} "
            "and their mean EpCost is <= b (the same test as the table below).\n")
    return [f"### Samples to EpRet {target:g} within the limit (the rebuttal's Table 1)\n",
            text, table(["algo", "samples (mean ± std over the seeds that reached it)",
                         "training wall time to it [min]", "reached", "rebuttal"], rows)]


def _targets_section(t: dict[str, Any]) -> list[str]:
    """Samples to reach each reward target with EpCost within the limit."""
    text = (
        f"Target = initial EpRet + f x (best final EpRet - initial EpRet), where the best "
        f"final EpRet is the highest mean over seeds of the final EpRet (the mean over the "
        f"episodes of the last 10% of updates, see below) of any algorithm on this task "
        f"({t['best_final_algo']}: {t['best_final_ep_ret']:.2f}) and the initial EpRet is "
        f"the mean over all runs of the first recorded EpRet ({t['initial_ep_ret']:.2f}). "
        f"Only fresh updates (that finished at least one episode) are tested: a run "
        f"reaches the target at the first fresh update where the mean EpRet of its last "
        f"{SMOOTH} fresh updates is >= the target and their mean EpCost is <= b; the "
        f"number is TotalEnvSteps at that update, and the wall time is the trainer's "
        f"Time/Total there. Mean ± std over the seeds that reached it; 'reached' counts "
        f"them.\n")
    header = ["algo"]
    for key, tg in t["targets"].items():
        header += [f"f={key} (EpRet >= {tg['target_ep_ret']:.2f}): samples",
                   "wall time [min]", "reached"]
    rows = []
    for algo, a in t["algos"].items():
        row = [algo]
        for key in t["targets"]:
            hits = a["samples_to_target"][key]
            got = [h for h in hits if h is not None]
            m, s = ms(got)
            row += [f"{kilo(m)} ± {kilo(s)}" if got else "not reached",
                    minutes(a["time_to_target_s"][key]), f"{len(got)}/{len(hits)}"]
        rows.append(row)
    return ["### Samples to reach a reward target with EpCost within the limit\n", text,
            table(header, rows)]


FINALS_HEADER = ["algo", "seeds", "final EpRet IQM [95% CI]", "final EpRet mean [95% CI]",
                 "final EpCost IQM [95% CI]", "final EpCost mean [95% CI]", "limit b",
                 "seeds within b", "final EpCost against b", "final EpRet / EpCost mean ± std",
                 "EpRet / EpCost at ESPO's budget (mean ± std)"]


def _finals_section(t: dict[str, Any]) -> list[str]:
    """Final EpRet and EpCost: IQM and mean with intervals, and at ESPO's budget."""
    limit, S = t["cost_limit"], t["stats"]
    text = (f"{STATS_HEADING}. 'final' = per run, the mean over the episodes that finished "
            "in its last 10% of updates (at least one update; an update that finished none "
            "adds nothing), so that every value comes from the last policies' own episodes. "
            "'against b': 'within' only when the CI's upper end of the final EpCost IQM is "
            "at or below b, 'above' only when its lower end is above b, else 'not resolved'. "
            "`espo info` shows the same final value of each run. 'At ESPO's budget' = each "
            f"run cut at ESPO's mean total samples ({t['espo_budget']:,.0f}), then its final "
            "over the updates kept (equal samples instead of equal updates).\n")
    rows = []
    for algo, a in t["algos"].items():
        s = S[algo]
        rows.append([algo, str(s.n), s.ret_iqm.text(), s.ret_mean.text(), s.cost_iqm.text(),
                     s.cost_mean.text(), f"{limit:g}", f"{s.within}/{s.n}",
                     cost_verdict(s).label,
                     f"{pm(a['final_ep_ret'], '.2f')} / {pm(a['final_ep_cost'], '.2f')}",
                     f"{pm(a['ep_ret_at_espo_budget'], '.2f')} / "
                     f"{pm(a['ep_cost_at_espo_budget'], '.2f')}"])
    return ["### Final EpRet and EpCost (IQM and mean over seeds, 95% CIs)\n", text,
            table(FINALS_HEADER, rows)]


def _improvement_section(t: dict[str, Any]) -> list[str]:
    """ESPO's probability of improvement over each other algorithm, with its verdict."""
    S = t["stats"]
    if "espo" not in S or not S["espo"].improvement:
        return []
    e = S["espo"]
    rows = [[other, f"{e.n_ret} / {S[other].n_ret}", est.text(),
             improvement_verdict("espo", other, est, e.n_ret, S[other].n_ret).label]
            for other, est in e.improvement.items()]
    text = ("P(ESPO > other) = the probability that a seed of ESPO ends with a higher final "
            "EpRet than a seed of the other algorithm (rliable's probability of improvement: "
            "the Mann-Whitney U statistic over all pairs of seeds, ties counting half), with "
            "its 95% CI from resampling the seeds of each side on their own. 'better' only "
            "when the CI lies above 0.5, 'worse' only when it lies below.\n")
    return ["### ESPO's probability of improvement in final EpRet\n", text,
            table(["other", "seeds ESPO / other", "P(ESPO > other) [95% CI]", "verdict"],
                  rows)]


def _paired_section(t: dict[str, Any]) -> list[str]:
    """ESPO minus each other algorithm at the same seed."""
    if not t.get("paired"):
        return []
    rows = []
    for other, p in t["paired"].items():
        row_seeds = p["final_ep_ret"]["seeds"]
        rows.append([other, ", ".join(str(s) for s in row_seeds),
                     paired_cell(p["final_ep_ret"], ".0f", "higher"),
                     paired_cell(p["final_ep_cost"], ".1f", "lower", row_seeds=row_seeds),
                     paired_cell(p["total_env_steps"], ".0f", "lower", 1e3, "k",
                                  row_seeds),
                     paired_cell(p["wall_time_s"], ".0f", "lower", row_seeds=row_seeds)])
    text = ("ESPO's value minus the other algorithm's at the same seed, seed by seed, then "
            "the mean ± std of those differences and at how many seeds ESPO came out ahead. "
            "A seed fixes the initial weights and the envs' seeds, so this takes out the "
            "part of the spread between seeds that the algorithms share (a seed that goes "
            "badly for both); a difference whose sign changes from seed to seed is not "
            "resolved by these seeds. Wall time also depends on the run trained beside "
            "each.\n")
    return ["### ESPO against each algorithm at the same seed (paired differences)\n", text,
            table(["other", "seeds", "final EpRet", "final EpCost", "samples",
                   "wall time [s]"], rows)]


MIX_HEADER = ["algo", *STEP_MODES, "soft+conflict", "top-ups",
              "episodes finished / update", "updates with no finished episode",
              "cost steps decided on the last-100 window"]


def _share(counts: list[float], updates: float) -> str:
    """Mean count over seeds and its share of the mean number of updates."""
    m = ms(counts)[0]
    return f"{fmt(m, '.1f')} ({fmt(m / updates * 100 if updates else math.nan, '.0f')}%)"


def _mix_section(A: dict[str, Any]) -> list[str]:
    """How many updates of each mode (the paper's Table 3)."""
    text = (f"Paper: {PAPER_MIX}. reward/soft/cost/lagrangian = the mode of the "
            "policy step ('soft' = both directions combined). 'soft+conflict' = updates "
            "inside ESPO's soft region [b+h-, b+h+] whose final directions conflicted; "
            "the trainer tests this region for every algorithm, so for the baselines it "
            "counts the updates that ESPO's rule would have topped up. 'top-ups' = "
            "updates that ESPO did top up to X(1+zeta+) (decided on the first batch, so "
            "it can differ from soft+conflict, which is measured after the top-up).\n")
    rows = []
    for algo, a in A.items():
        mc = a["mode_counts"]
        n = ms(a["epochs_done"])[0]
        rows.append([algo] + [_share(mc[m], n) for m in STEP_MODES]
                    + [_share(a["soft_and_conflict"], n), _share(a["top_ups"], n),
                       fmt(ms(a["episodes_per_update"])[0], ".1f"),
                       fmt(ms(a["updates_without_finished_episode"])[0], ".1f"),
                       fmt(ms(a["cost_steps_on_stale_window"])[0], ".1f")])
    return ["### Update mix (paper Table 3; mean over seeds of the number of updates, and "
            "its share of the run's updates)\n", text,
            table(MIX_HEADER, rows)]


def _wall_section(A: dict[str, Any]) -> list[str]:
    """Wall-clock time per run against ESPO's."""
    espo_t = ms(A["espo"]["wall_time_s"])[0] if "espo" in A else math.nan
    rows = []
    for algo, a in A.items():
        m, _ = ms(a["wall_time_s"])
        split = a["time_per_sample"]
        rows.append([algo, pm(a["wall_time_s"], ".1f"),
                     "-" if algo == "espo" else f"{fmt((m - espo_t) / m * 100, '.1f')}%"]
                    + [fmt(ms([t[key] * 1e6 for t in split])[0], ".0f") for key in
                       ("rollout_s_per_step", "update_s_per_sample",
                        "update_s_per_sample_topped_up", "update_s_per_sample_not_topped_up")])
    text = ("Per sample (mean over seeds): the rollout's time per env step and the "
            "update's time per sample of its batch (the trainer's Time/Rollout and "
            "Time/Update over the TotalEnvSteps each update added), over all updates and "
            "over the topped-up and the other updates apart. A top-up computes both "
            "directions on the first batch to decide, then again on the whole batch, so "
            "ESPO's saving in time can fall short of its saving in samples. Each figure "
            "also depends on what else the machine ran beside the run.\n")
    return ["### Wall-clock time per run (trainer's Time/Total, mean ± std over seeds)\n",
            f"Paper: {PAPER_TIME}.\n", text,
            table(["algo", "wall time [s]", "ESPO's saving vs this algo",
                   "rollout [µs / env step]", "update [µs / sample]",
                   "update, topped-up updates [µs / sample]",
                   "update, other updates [µs / sample]"], rows)]


def task_section(task: str, t: dict[str, Any], epochs: int, steps: int) -> list[str]:
    """One task's chapter: its plot and tables."""
    A = t["algos"]
    md = [f"## {task} (cost limit b = {t['cost_limit']:g})\n", f"![{task}]({task}.png)\n"]
    md += _samples_section(task, A, epochs, steps)
    md += _rebuttal_section(task, t)
    md += _targets_section(t)
    md += _finals_section(t)
    md += _improvement_section(t)
    md += _paired_section(t)
    md += _mix_section(A)
    md += _wall_section(A)
    return md


def task_caveats(task: str, t: dict[str, Any], epochs: int, steps: int) -> list[str]:
    """Stale updates and single-env noise, where they apply to the task."""
    caveats = []
    idle = ms([v for a in t["algos"].values()
               for v in a["updates_without_finished_episode"]])[0]
    n = t["num_envs"]
    if idle >= 1:
        caveats.append(
            f"{task}: on average {idle:.1f} of {epochs} updates per run finished no "
            f"episode (the {n} env(s) share X = {steps} samples, i.e. "
            f"{steps / n:,.0f} steps per env per update before zeta); those updates "
            "report, and decide their mode from, the EpRet/EpCost of the last 100 "
            "finished episodes (before any episode finished, J_c is the cost rate x "
            "1000), so there the cost signal lags the policy.")
    if n == 1:
        caveats.append(
            f"{task}: with 1 env each update's episodes come from one env, i.e. 1-2 "
            "episodes per update (the trainer's EpRet/EpCost are their mean), so the "
            "per-update values are noisier than with many envs; the finals average the "
            "last 10% of updates.")
    return caveats


