"""``espo report OUT`` for a campaign folder: the report's files, and the tables it prints."""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import Any

from espo_ros.record.run_stats import GroupStats
from espo_ros.record.run_verdicts import STATS_HEADING, improvement_verdict, stats_table

from .folder import load_campaign
from .markdown import kilo
from .report import write_report
from .targets import ms


def _samples_line(t: dict[str, Any]) -> str:
    return "samples per run (mean): " + ", ".join(
        f"{g} {kilo(ms(a['total_env_steps'])[0])}" for g, a in t["algos"].items())


def summary_text(res: dict[str, Any], unfinished: list[dict[str, Any]]) -> str:
    """Per task: the statistics table of run_verdicts (IQM and mean with CIs, seeds within b,
    the cost label), ESPO's probability of improvement with its label, the samples; then the
    unfinished runs with their updates so far. ``res``: results.json's ``tasks``."""
    lines = [STATS_HEADING, ""]
    for task, t in res.items():
        stats: dict[str, GroupStats] = t["stats"]
        lines += [f"== {task} (b = {t['cost_limit']:g})", stats_table(list(stats.values()))]
        e = stats.get("espo")
        for other, est in (e.improvement.items() if e else []):
            label = improvement_verdict("espo", other, est, e.n_ret, stats[other].n_ret).label
            lines.append(f"P(espo > {other}) in final EpRet: {est.text()} ({label})")
        lines += [_samples_line(t), ""]
    if unfinished:
        lines.append("Unfinished: " + ", ".join(
            f"{u['run']} ({u['updates_done']}/{u['epochs']} updates)" for u in unfinished))
    return "\n".join(lines).rstrip() + "\n"


def report_folder(folder: Path, out: Path | None = None) -> str:
    """Writes the report of campaign folder FOLDER (README.md, results.json, <task>.png) into
    ``out`` (default: FOLDER itself); returns the tables to print. ValueError, one line,
    when the folder holds no run or a file that does not read."""
    dest = out or folder
    command = shlex.join(["espo", "report", str(folder), *(["--out", str(out)] if out else [])])
    data = write_report(load_campaign(folder), dest, command)
    wrote = ", ".join(["README.md", "results.json", *(f"{t}.png" for t in data["tasks"])])
    tables = summary_text(data["tasks"], data["unfinished"])
    return f"{tables}espo report: wrote {dest}/ ({wrote})"
