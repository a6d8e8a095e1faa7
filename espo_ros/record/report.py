"""Reports from run recordings: progress.csv/config.json per run, a text report, PNG plots.

ROS-free: ``/espo/learner/stats`` (``espo_msgs/msg/UpdateStats``) is decoded from the CDR bytes
with ``mcap_ros2``, using the ``ros2msg`` schema stored in the file, so neither rclpy nor the
built ``espo_msgs`` package is needed. The run's settings come from the ``espo_run`` metadata
record. Plots use matplotlib's Agg canvas through :class:`matplotlib.figure.Figure` (no pyplot,
no global backend switch).

    result = write_report([Path("runs/a.mcap"), Path("runs/b.mcap")], Path("report"))
    result.files   # every path written
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from espo_ros.algo.trainer import METRIC_KEYS
from espo_ros.record.reader import inspect

__all__ = [
    "BOOL_KEYS",
    "INT_KEYS",
    "MODES",
    "RUN_METADATA",
    "STATS_TOPIC",
    "STATS_TYPE",
    "ReportResult",
    "RunData",
    "RunGroup",
    "final_mean",
    "format_table",
    "group_runs",
    "load_run",
    "plot_conflict",
    "plot_returns_costs",
    "plot_samples",
    "report_text",
    "summary",
    "summary_table",
    "updates_table",
    "write_config_json",
    "write_progress_csv",
    "write_report",
]

STATS_TOPIC = "/espo/learner/stats"
STATS_TYPE = "espo_msgs/msg/UpdateStats"
RUN_METADATA = "espo_run"
MODES = ("reward", "soft", "cost", "lagrangian")
BOOL_KEYS = frozenset({
    "Train/LineSearchAccepted", "ESPO/SoftRegion", "ESPO/Conflict", "ESPO/ToppedUp"})
INT_KEYS = frozenset({
    "Train/Epoch", "TotalEnvSteps", "Metrics/EpisodesFinished", "Train/ClippedActions",
    "ESPO/SamplesUsed", "ESPO/NextSamples"})
FINAL_FRACTION = 0.1
"""Share of the last updates whose mean is the "final" EpRet/EpCost."""

# UpdateStats' own fields, used when a metric is missing from keys/values.
_MSG_FIELDS = {
    "Train/Epoch": "epoch", "ESPO/ConflictCosine": "conflict_cosine",
    "ESPO/SamplesUsed": "samples_used", "ESPO/NextSamples": "next_samples",
    "ESPO/ToppedUp": "topped_up", "Metrics/EpRet": "ep_ret", "Metrics/EpCost": "ep_cost",
    "Metrics/EpLen": "ep_len", "Train/KL": "kl", "TotalEnvSteps": "total_env_steps",
}
_MODE_STYLE = {"reward": ("tab:blue", "o"), "soft": ("tab:orange", "D"),
               "cost": ("tab:red", "s"), "lagrangian": ("tab:purple", "^")}
_OTHER_STYLE = ("tab:gray", "x")
_GRID_POINTS = 200
_PNG_DPI = 110

Row = dict[str, Any]


# ---------------------------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------------------------

@dataclass
class RunData:
    """One recorded run: its ``espo_run`` metadata and one metrics row per update."""

    path: Path
    """The .mcap file."""
    meta: dict[str, str]
    """The ``espo_run`` record (empty when the file has none)."""
    rows: list[Row]
    """Per update, METRIC_KEYS names -> value (bools, ints, floats; ESPO/Mode a string)."""

    @property
    def name(self) -> str:
        """The file's stem."""
        return self.path.stem

    @property
    def task(self) -> str:
        return self.meta.get("task", "") or "unknown-task"

    @property
    def algo(self) -> str:
        return self.meta.get("algo", "") or "unknown-algo"

    @property
    def seed(self) -> str:
        return self.meta.get("seed", "")

    @property
    def cost_limit(self) -> float:
        """From the metadata, else the last row's Metrics/CostLimit, else NaN."""
        text = self.meta.get("cost_limit", "")
        if text:
            try:
                return float(text)
            except ValueError:
                pass
        return float(self.rows[-1].get("Metrics/CostLimit", math.nan)) if self.rows else math.nan

    @property
    def label(self) -> str:
        seed = f" s{self.seed}" if self.seed else ""
        return f"{self.task} {self.algo}{seed}"

    def column(self, key: str) -> np.ndarray:
        """One metric over all updates as float64 (NaN where absent)."""
        return np.array([_as_float(r.get(key, math.nan)) for r in self.rows], dtype=np.float64)


def _as_float(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _recover_hint(path: Path) -> str:
    return (f"if the run crashed or is still being written, repair a copy with "
            f"`espo recover {path} -o FIXED.mcap` (espo_ros.record.reader.recover) and load that")


def _check_recording(path: Path) -> dict[str, str]:
    """Raise ValueError unless ``path`` is a finished MCAP file with stats; return espo_run."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such recording")
    info = inspect(path)
    if not info.complete:
        raise ValueError(
            f"{path}: not a finished MCAP recording ({info.error or 'no summary'}); "
            + _recover_hint(path))
    topic = info.topics.get(STATS_TOPIC)
    if topic is None or topic.message_count == 0:
        found = ", ".join(sorted(info.topics)) or "none"
        raise ValueError(
            f"{path}: no {STATS_TYPE} messages on {STATS_TOPIC} (topics in the file: {found}); "
            f"was the learner's stats topic recorded? For a file cut short, "
            + _recover_hint(path))
    if topic.type_name != STATS_TYPE:
        raise ValueError(f"{path}: {STATS_TOPIC} has type {topic.type_name!r}, "
                         f"expected {STATS_TYPE}")
    return dict(info.metadata.get(RUN_METADATA, {}))


def _coerce(key: str, value: float) -> bool | int | float:
    if key in BOOL_KEYS:
        return bool(value)
    if key in INT_KEYS and math.isfinite(value):
        return int(value)
    return float(value)


def _row_from_msg(msg: Any, meta: Mapping[str, str]) -> Row:
    """A metrics row (METRIC_KEYS order, then any extra keys) from a decoded UpdateStats."""
    values = dict(zip(msg.keys, msg.values))
    row: Row = {}
    for key in METRIC_KEYS:
        if key == "ESPO/Mode":
            row[key] = str(msg.mode)
        elif key == "ESPO/SampleTiming":
            row[key] = meta.get("sample_timing", "")
        elif key in values:
            row[key] = _coerce(key, float(values[key]))
        elif key in _MSG_FIELDS:
            row[key] = _coerce(key, float(getattr(msg, _MSG_FIELDS[key])))
        else:
            row[key] = math.nan
    for key, value in values.items():
        row.setdefault(key, float(value))
    return row


def load_run(path: str | os.PathLike[str]) -> RunData:
    """Read one recording's ``espo_run`` metadata and its stats rows (in log-time order).

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is unfinished or damaged (repair it with ``espo recover``), or has
            no ``/espo/learner/stats`` messages; the message names the file and what is missing.
    """
    path = Path(path)
    meta = _check_recording(path)
    rows: list[Row] = []
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(
                topics=[STATS_TOPIC], log_time_order=True):
            rows.append(_row_from_msg(msg, meta))
    return RunData(path=path, meta=meta, rows=rows)


# ---------------------------------------------------------------------------------------------
# Summary and tables
# ---------------------------------------------------------------------------------------------

def final_mean(values: np.ndarray, fraction: float = FINAL_FRACTION) -> float:
    """Mean (NaN ignored) of the last ``ceil(fraction * n)`` values, at least 1; NaN if none."""
    if values.size == 0:
        return math.nan
    tail = values[-max(1, math.ceil(fraction * values.size)):]
    finite = tail[np.isfinite(tail)]
    return float(finite.mean()) if finite.size else math.nan


def _mode_counts(run: RunData) -> dict[str, int]:
    counts = dict.fromkeys(MODES, 0)
    for row in run.rows:
        mode = str(row.get("ESPO/Mode", ""))
        counts[mode] = counts.get(mode, 0) + 1
    return counts


def _seed_value(text: str) -> int | str:
    try:
        return int(text)
    except ValueError:
        return text


def summary(run: RunData) -> dict[str, Any]:
    """The run at a glance.

    Keys: run, path, task, algo, seed, transport, epochs_planned, epochs_done (updates
    recorded), total_env_steps (last TotalEnvSteps), samples_used (sum of ESPO/SamplesUsed),
    final_ep_ret, final_ep_cost (mean over the last 10% of updates, at least 1), cost_limit,
    cost_ok (final EpCost <= limit), mode_counts (reward/soft/cost/lagrangian, and any other
    mode seen), top_ups, wall_time_s (last Time/Total).
    """
    last = run.rows[-1] if run.rows else {}
    final_cost = final_mean(run.column("Metrics/EpCost"))
    limit = run.cost_limit
    planned = run.meta.get("epochs", "")
    return {
        "run": run.name,
        "path": str(run.path),
        "task": run.task,
        "algo": run.algo,
        "seed": _seed_value(run.seed),
        "transport": run.meta.get("transport", ""),
        "epochs_planned": int(planned) if planned.isdigit() else None,
        "epochs_done": len(run.rows),
        "total_env_steps": int(last.get("TotalEnvSteps", 0)),
        "samples_used": int(np.nansum(run.column("ESPO/SamplesUsed"))),
        "final_ep_ret": final_mean(run.column("Metrics/EpRet")),
        "final_ep_cost": final_cost,
        "cost_limit": limit,
        "cost_ok": bool(final_cost <= limit),  # False for NaN
        "mode_counts": _mode_counts(run),
        "top_ups": sum(1 for r in run.rows if r.get("ESPO/ToppedUp")),
        "wall_time_s": _as_float(last.get("Time/Total", math.nan)),
    }


def _cell(value: Any, fmt: str | None) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if fmt is not None and isinstance(value, (int, float)):
        return format(value, fmt)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else format(value, ".4g")
    return str(value)


def format_table(
    rows: Sequence[Mapping[str, Any]],
    columns: Sequence[str],
    formats: Mapping[str, str] | None = None,
) -> str:
    """Plain-text table: a header of ``columns``, a dashed rule, one line per row.

    Cells are ``rows[i][column]`` (missing -> empty), formatted with ``formats[column]`` when
    given (a ``format()`` spec for numbers), floats otherwise with ``.4g``, bools as yes/no.
    Numbers are right-aligned, text left-aligned; columns are two spaces apart.
    """
    formats = formats or {}
    cells = [[_cell(row.get(c), formats.get(c)) for c in columns] for row in rows]
    widths = [max([len(c)] + [len(line[i]) for line in cells]) for i, c in enumerate(columns)]
    numeric = [all(isinstance(row.get(c), (int, float)) and not isinstance(row.get(c), bool)
                   for row in rows if row.get(c) is not None) for c in columns]

    def line(values: Sequence[str]) -> str:
        parts = [v.rjust(w) if num else v.ljust(w)
                 for v, w, num in zip(values, widths, numeric)]
        return "  ".join(parts).rstrip()

    out = [line(list(columns)), line(["-" * w for w in widths])]
    out += [line(values) for values in cells]
    return "\n".join(out) + "\n"


_UPDATE_COLUMNS = ("epoch", "samples", "total", "EpRet", "EpCost", "mode", "cos", "topped-up")
_UPDATE_FORMATS = {"EpRet": ".2f", "EpCost": ".2f", "cos": "+.3f"}


def updates_table(run: RunData) -> str:
    """Per-update table: epoch, samples, total, EpRet, EpCost, mode, cos, topped-up."""
    rows = [{"epoch": r["Train/Epoch"], "samples": r["ESPO/SamplesUsed"],
             "total": r["TotalEnvSteps"], "EpRet": r["Metrics/EpRet"],
             "EpCost": r["Metrics/EpCost"], "mode": r["ESPO/Mode"],
             "cos": r["ESPO/ConflictCosine"], "topped-up": "+" if r["ESPO/ToppedUp"] else ""}
            for r in run.rows]
    return format_table(rows, _UPDATE_COLUMNS, _UPDATE_FORMATS)


_SUMMARY_COLUMNS = ("run", "task", "algo", "seed", "epochs", "steps", "EpRet", "EpCost",
                    "limit", "ok", "reward", "soft", "cost", "lagr", "top-ups", "wall[s]")
_SUMMARY_FORMATS = {"EpRet": ".2f", "EpCost": ".2f", "limit": "g", "wall[s]": ".1f"}


def summary_table(summaries: Sequence[Mapping[str, Any]]) -> str:
    """One line per run: the main numbers of :func:`summary`."""
    rows = [{"run": s["run"], "task": s["task"], "algo": s["algo"], "seed": s["seed"],
             "epochs": s["epochs_done"], "steps": s["total_env_steps"],
             "EpRet": s["final_ep_ret"], "EpCost": s["final_ep_cost"],
             "limit": s["cost_limit"], "ok": s["cost_ok"],
             "reward": s["mode_counts"]["reward"], "soft": s["mode_counts"]["soft"],
             "cost": s["mode_counts"]["cost"], "lagr": s["mode_counts"]["lagrangian"],
             "top-ups": s["top_ups"], "wall[s]": s["wall_time_s"]} for s in summaries]
    return format_table(rows, _SUMMARY_COLUMNS, _SUMMARY_FORMATS)


# ---------------------------------------------------------------------------------------------
# Groups (seeds of one task/algo)
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class RunGroup:
    """Runs sharing (task, algo): seeds of one experiment."""

    task: str
    algo: str
    runs: tuple[RunData, ...]

    @property
    def seeds(self) -> tuple[str, ...]:
        return tuple(r.seed for r in self.runs)

    @property
    def label(self) -> str:
        if len(self.runs) == 1:
            return self.runs[0].label
        return f"{self.task} {self.algo} ({len(self.runs)} seeds)"


def group_runs(runs: Sequence[RunData]) -> list[RunGroup]:
    """Group runs by (task, algo), in order of first appearance."""
    groups: dict[tuple[str, str], list[RunData]] = {}
    for run in runs:
        groups.setdefault((run.task, run.algo), []).append(run)
    return [RunGroup(task, algo, tuple(members)) for (task, algo), members in groups.items()]


def _groups_table(groups: Sequence[RunGroup]) -> str:
    rows = []
    for g in groups:
        ret = np.array([final_mean(r.column("Metrics/EpRet")) for r in g.runs])
        cost = np.array([final_mean(r.column("Metrics/EpCost")) for r in g.runs])
        rows.append({"task": g.task, "algo": g.algo, "seeds": ",".join(g.seeds),
                     "EpRet mean": _nan_stat(np.mean, ret), "EpRet std": _nan_stat(np.std, ret),
                     "EpCost mean": _nan_stat(np.mean, cost),
                     "EpCost std": _nan_stat(np.std, cost)})
    columns = ("task", "algo", "seeds", "EpRet mean", "EpRet std", "EpCost mean", "EpCost std")
    return format_table(rows, columns, dict.fromkeys(columns[3:], ".2f"))


def _nan_stat(fn: Any, values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(fn(finite)) if finite.size else math.nan


# ---------------------------------------------------------------------------------------------
# Plots
# ---------------------------------------------------------------------------------------------

def _curve(run: RunData, key: str) -> tuple[np.ndarray, np.ndarray]:
    """(TotalEnvSteps, key) with NaN points dropped, sorted by steps."""
    x, y = run.column("TotalEnvSteps"), run.column(key)
    keep = np.isfinite(x) & np.isfinite(y)
    order = np.argsort(x[keep], kind="stable")
    return x[keep][order], y[keep][order]


def _common_grid(curves: Sequence[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Steps covered by every curve (their union when they do not overlap)."""
    lo, hi = max(x[0] for x, _ in curves), min(x[-1] for x, _ in curves)
    if hi <= lo:
        lo, hi = min(x[0] for x, _ in curves), max(x[-1] for x, _ in curves)
    return np.linspace(lo, hi, _GRID_POINTS)


def _draw_group(ax: Axes, group: RunGroup, key: str, color: str) -> None:
    curves = [c for c in (_curve(r, key) for r in group.runs) if c[0].size]
    if not curves:
        return
    if len(curves) == 1:
        ax.plot(curves[0][0], curves[0][1], color=color, lw=1.4, label=group.label)
        return
    grid = _common_grid(curves)
    ys = np.vstack([np.interp(grid, x, y) for x, y in curves])
    ax.fill_between(grid, ys.min(axis=0), ys.max(axis=0), color=color, alpha=0.2, lw=0)
    ax.plot(grid, ys.mean(axis=0), color=color, lw=1.6,
            label=f"{group.label}: mean, min-max band")


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_PNG_DPI, format="png")
    return path


def plot_returns_costs(runs: Sequence[RunData], path: Path) -> list[RunGroup]:
    """EpRet and EpCost against TotalEnvSteps (two panels), one curve per (task, algo) group.

    A group of >= 2 runs is drawn as the mean with a min-max band across seeds, interpolated
    on a common step grid. Cost limits are dashed lines. Returns the groups drawn.
    """
    groups = group_runs(runs)
    fig = Figure(figsize=(9, 7), layout="constrained")
    ax_ret, ax_cost = fig.subplots(2, 1, sharex=True)
    for i, group in enumerate(groups):
        _draw_group(ax_ret, group, "Metrics/EpRet", f"C{i}")
        _draw_group(ax_cost, group, "Metrics/EpCost", f"C{i}")
    limits = sorted({r.cost_limit for r in runs if math.isfinite(r.cost_limit)})
    for limit in limits:
        ax_cost.axhline(limit, color="black", ls="--", lw=1.0, label=f"cost limit {limit:g}")
    ax_ret.set_ylabel("EpRet (Metrics/EpRet)")
    ax_cost.set_ylabel("EpCost (Metrics/EpCost)")
    ax_cost.set_xlabel("TotalEnvSteps")
    ax_ret.set_title("Episode return and cost")
    for ax in (ax_ret, ax_cost):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc="best")
    _save(fig, path)
    return groups


def _mode_scatter(ax: Axes, run: RunData, key: str) -> None:
    """``key`` per update (x = Train/Epoch), colour and marker by ESPO/Mode, top-ups ringed."""
    x, y = run.column("Train/Epoch"), run.column(key)
    modes = np.array([str(r.get("ESPO/Mode", "")) for r in run.rows])
    ax.plot(x, y, color="0.75", lw=0.8, zorder=1)
    for mode in list(MODES) + sorted(set(modes) - set(MODES)):
        mask = modes == mode
        if mask.any():
            color, marker = _MODE_STYLE.get(mode, _OTHER_STYLE)
            ax.scatter(x[mask], y[mask], s=18, c=color, marker=marker, label=mode, zorder=2)
    topped = np.array([bool(r.get("ESPO/ToppedUp")) for r in run.rows], dtype=bool)
    if topped.any():
        ax.scatter(x[topped], y[topped], s=70, facecolors="none", edgecolors="black",
                   lw=0.8, label="topped up", zorder=3)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_title(run.label, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best", ncol=5)


def _per_run_figure(runs: Sequence[RunData]) -> tuple[Figure, list[Axes]]:
    fig = Figure(figsize=(9, 1.0 + 2.4 * max(1, len(runs))), layout="constrained")
    axes = fig.subplots(max(1, len(runs)), 1, squeeze=False)[:, 0]
    return fig, list(axes)


def plot_samples(runs: Sequence[RunData], path: Path) -> Path:
    """ESPO/SamplesUsed per update, one panel per run, marker/colour by mode."""
    fig, axes = _per_run_figure(runs)
    for ax, run in zip(axes, runs):
        _mode_scatter(ax, run, "ESPO/SamplesUsed")
        ax.set_ylabel("samples used")
    axes[-1].set_xlabel("update (Train/Epoch)")
    return _save(fig, path)


def plot_conflict(runs: Sequence[RunData], path: Path) -> Path:
    """ESPO/ConflictCosine per update, one panel per run, with the zero line."""
    fig, axes = _per_run_figure(runs)
    for ax, run in zip(axes, runs):
        ax.axhline(0.0, color="black", lw=0.9)
        _mode_scatter(ax, run, "ESPO/ConflictCosine")
        ax.set_ylim(-1.05, 1.05)
        ax.set_ylabel("cos(g_r, g_c)")
    axes[-1].set_xlabel("update (Train/Epoch)")
    return _save(fig, path)


# ---------------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------------

def write_progress_csv(run: RunData, path: Path) -> Path:
    """progress.csv in OmniSafe's layout (header = METRIC_KEYS), as RunFolder writes it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(METRIC_KEYS), extrasaction="ignore")
        writer.writeheader()
        writer.writerows(run.rows)
    return path


def write_config_json(run: RunData, path: Path) -> Path:
    """The run's settings (``config`` of espo_run), else the metadata fields there are."""
    try:
        config: Any = json.loads(run.meta["config"])
    except (KeyError, json.JSONDecodeError):
        config = {k: v for k, v in run.meta.items() if k not in ("config", "versions")}
    from espo_ros.run.folder import omnisafe_config

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(omnisafe_config(config), indent=2, default=str) + "\n")
    return path


def _run_header(run: RunData) -> str:
    keys = ("task", "algo", "seed", "cost_limit", "epochs", "steps_per_epoch", "num_envs",
            "sample_timing", "transport", "git_commit", "started_at", "command_line")
    lines = [f"== {run.name} ({run.path})"]
    lines += [f"   {k}: {run.meta[k]}" for k in keys if run.meta.get(k)]
    return "\n".join(lines) + "\n"


def report_text(runs: Sequence[RunData], summaries: Sequence[Mapping[str, Any]]) -> str:
    """report.txt: per run a header and per-update table, then the summary table(s)."""
    parts = [f"ESPO report: {len(runs)} run(s)\n"]
    for run in runs:
        parts += ["\n", _run_header(run), "\n", updates_table(run)]
    parts += ["\n== Summary (final = mean of the last 10% of updates)\n\n",
              summary_table(summaries)]
    groups = group_runs(runs)
    if any(len(g.runs) > 1 for g in groups):
        parts += ["\n== Across seeds (final values)\n\n", _groups_table(groups)]
    return "".join(parts)


@dataclass
class ReportResult:
    """What :func:`write_report` wrote."""

    out_dir: Path
    runs: list[RunData]
    summaries: list[dict[str, Any]]
    groups: list[RunGroup]
    """The (task, algo) groups of returns_costs.png."""
    files: list[Path] = field(default_factory=list)
    """Every file written, in order."""


def _run_dirs(runs: Sequence[RunData], out_dir: Path) -> list[Path]:
    """``out_dir/<stem>``, with ``-2``, ``-3`` ... for repeated stems."""
    seen: dict[str, int] = {}
    dirs = []
    for run in runs:
        seen[run.name] = seen.get(run.name, 0) + 1
        suffix = "" if seen[run.name] == 1 else f"-{seen[run.name]}"
        dirs.append(out_dir / f"{run.name}{suffix}")
    return dirs


def write_report(paths: Sequence[str | os.PathLike[str]], out_dir: Path) -> ReportResult:
    """Load every recording and write the report into ``out_dir``.

    Writes ``<stem>/progress.csv`` and ``<stem>/config.json`` per run, ``report.txt``,
    ``returns_costs.png``, ``samples.png`` and ``conflict.png``.

    Raises:
        ValueError: no paths, or a file :func:`load_run` rejects (nothing is written then).
    """
    if not paths:
        raise ValueError("write_report needs at least one recording")
    runs = [load_run(p) for p in paths]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summaries = [summary(r) for r in runs]
    files: list[Path] = []
    for run, run_dir in zip(runs, _run_dirs(runs, out_dir)):
        files.append(write_progress_csv(run, run_dir / "progress.csv"))
        files.append(write_config_json(run, run_dir / "config.json"))
    text_path = out_dir / "report.txt"
    text_path.write_text(report_text(runs, summaries))
    files.append(text_path)
    groups = plot_returns_costs(runs, out_dir / "returns_costs.png")
    files.append(out_dir / "returns_costs.png")
    files.append(plot_samples(runs, out_dir / "samples.png"))
    files.append(plot_conflict(runs, out_dir / "conflict.png"))
    return ReportResult(out_dir=out_dir, runs=runs, summaries=summaries, groups=groups,
                        files=files)
