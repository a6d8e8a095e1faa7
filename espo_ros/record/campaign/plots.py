"""The campaign report's plots: one PNG per task, mean curves over seeds with bootstrap bands.

EpRet and EpCost against samples and wall time, the mean over seeds with its 95% bootstrap
band (espo_ros.record.run_stats.mean_band, as ``espo report RUN...`` draws it).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from espo_ros.record.report_data import RunData
from espo_ros.record.run_stats import mean_band

from .analysis import Groups
from .paper import PAPER, PAPER_TARGETS, paper_cell
from .targets import fresh


def _band(members: list[RunData], key: str, x_key: str = "TotalEnvSteps"
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The mean over the runs of ``key`` against ``x_key`` and its 95% bootstrap band (NaN
    with one run), on the x range all share, the updates that finished episodes only."""
    curves = []
    for r in members:
        x, y = r.column(x_key), r.column(key)
        keep = np.isfinite(x) & np.isfinite(y) & fresh(r)
        if keep.sum() >= 2:
            curves.append((x[keep], y[keep]))
    if not curves:
        return None
    lo, hi = max(c[0][0] for c in curves), min(c[0][-1] for c in curves)
    if hi <= lo:
        return None
    grid = np.linspace(lo, hi, 200)
    ys = np.vstack([np.interp(grid, x, y) for x, y in curves])
    mean, low, high = mean_band(ys)
    return grid, mean, low, high


def plot_task(task: str, algos: dict[str, list[RunData]], limit: float, path: Path,
              subtitle: str, variants: frozenset[str] = frozenset()) -> Path:
    """OUT/<task>.png of the groups ``algos`` (label -> runs; ``variants``: the labels of
    variants, drawn dashed)."""
    # Imported here: the grid's run names (espo sweep, every espo command) need no matplotlib.
    from matplotlib.figure import Figure

    fig = Figure(figsize=(15, 10), layout="constrained")
    grid = fig.subplots(3, 2)
    ax_ret, ax_cost, ax_samp = grid[:, 0]
    ax_ret_t, ax_cost_t = grid[0, 1], grid[1, 1]
    grid[2, 1].axis("off")
    colors = {"espo": "tab:red", "pcrpo": "tab:blue", "crpo": "tab:green",
              "trpo_lag": "tab:purple", "ppo_lag": "tab:orange", "pcpo": "tab:brown",
              "cup": "tab:cyan"}
    for i, (algo, members) in enumerate(algos.items()):
        # A variant: its own colour, dashed, so that it never looks like its algorithm.
        plain = algo in colors and algo not in variants
        color = colors[algo] if plain else ("tab:pink", "tab:olive", "tab:gray")[i % 3]
        lw = 2.2 if algo == "espo" else 1.4
        ls = "-" if plain else "--"
        for ax, key, x_key, x_scale in (
                (ax_ret, "Metrics/EpRet", "TotalEnvSteps", 1.0),
                (ax_cost, "Metrics/EpCost", "TotalEnvSteps", 1.0),
                (ax_ret_t, "Metrics/EpRet", "Time/Total", 60.0),
                (ax_cost_t, "Metrics/EpCost", "Time/Total", 60.0)):
            band = _band(members, key, x_key)
            if band is None:
                continue
            xs, mean, low, high = band
            ax.fill_between(xs / x_scale, low, high, color=color, alpha=0.15, lw=0)
            ax.plot(xs / x_scale, mean, color=color, lw=lw, ls=ls,
                    label=f"{algo} (n={len(members)})")
        epochs = [r.column("Train/Epoch") + 1 for r in members]
        steps = [r.column("TotalEnvSteps") for r in members]
        n = min(e.size for e in epochs)
        ys = np.vstack([s[:n] for s in steps])
        ax_samp.plot(epochs[0][:n], ys.mean(axis=0), color=color, lw=lw, ls=ls, label=algo)
        ax_samp.fill_between(epochs[0][:n], ys.min(axis=0), ys.max(axis=0), color=color,
                             alpha=0.15, lw=0)
    for ax in (ax_cost, ax_cost_t):
        ax.axhline(limit, color="black", ls="--", lw=1.2, label=f"cost limit b={limit:g}")
        ax.set_ylabel("EpCost")
        ax.set_yscale("symlog", linthresh=max(1.0, limit))
        ax.set_ylim(bottom=0)  # a cost is >= 0
    for ax in (ax_ret, ax_ret_t):
        ax.set_ylabel("EpRet")
    for ax in (ax_ret, ax_cost):
        ax.set_xlabel("environment steps (TotalEnvSteps)")
    for ax in (ax_ret_t, ax_cost_t):
        ax.set_xlabel("training wall time [min] (Time/Total)")
    ax_ret_t.set_title("against wall time", fontsize=9)
    ax_samp.set_xlabel("update (epoch)")
    ax_samp.set_ylabel("cumulative samples")
    fig.suptitle(f"{task}: mean over seeds with its 95% bootstrap band (rliable, per point; "
                 f"updates that finished episodes only)\n"
                 f"{subtitle}", fontsize=10)
    ax_ret.set_title("against samples", fontsize=9)
    rebuttal = PAPER_TARGETS.get(task)
    if rebuttal:
        for ax in (ax_ret, ax_ret_t):
            ax.axhline(rebuttal["target"], color="grey", ls=":", lw=1.2,
                       label=f"rebuttal's target EpRet {rebuttal['target']:g}")
    ax_samp.set_title("samples used so far (mean, min-max band)", fontsize=9)
    for ax in (ax_ret, ax_cost, ax_samp, ax_ret_t, ax_cost_t):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc="best")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, format="png")
    return path


def _plot_subtitle(task: str, runs: list[RunData], num_envs: Any) -> str:
    paper = PAPER.get(task)
    sub = (f"paper: ESPO {paper['espo_samples'] / 1e6:.1f}M vs "
           f"{paper['baseline_samples'] / 1e6:.0f}M samples (-{paper['saving_pct']:g}%) "
           f"over 500 epochs" if paper else "")
    if task in PAPER_TARGETS:
        sub = f"rebuttal, samples {paper_cell(task, {})}"
    e = int(runs[0].meta.get("epochs", 0) or 0)
    x = int(runs[0].meta.get("steps_per_epoch", 0) or 0)
    sub += (f"; here {e} epochs x X={x}, {num_envs} env(s), seeds "
            f"{', '.join(sorted({r.seed for r in runs}))}")
    return sub.lstrip("; ")


def plot_tasks(dest: Path, groups: Groups, res: dict[str, Any]) -> list[Path]:
    """One PNG per task of ``res``: DEST/<task>.png."""
    paths = []
    for task in res:
        algos = {g: [m.run for m in members] for g, members in groups[task].items()}
        variants = frozenset(g for g, members in groups[task].items() if members[0].trial.variant)
        runs = [r for members in algos.values() for r in members]
        paths.append(plot_task(task, algos, res[task]["cost_limit"], dest / f"{task}.png",
                               _plot_subtitle(task, runs, res[task]["num_envs"]), variants))
    return paths
