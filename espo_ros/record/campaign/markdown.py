"""Markdown formatting of the campaign report's numbers, tables and lists."""

from __future__ import annotations

import math

from .targets import ms


def fmt(v: float | None, spec: str = ".1f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return format(v, spec)


def pm(values: list[float], spec: str = ".1f") -> str:
    m, s = ms(values)
    return f"{fmt(m, spec)} ± {fmt(s, spec)}" if math.isfinite(m) else "n/a"


def minutes(seconds: list[float | None]) -> str:
    """Mean ± std in minutes over the seeds that reached a target; '-' when none did."""
    got = [v for v in seconds if v is not None]
    if not got:
        return "-"
    m, s = ms(got)
    return f"{m / 60:.1f} ± {s / 60:.1f}"


def kilo(v: float | None) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v / 1e3:.1f}k"


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def bullets(items: list[str]) -> str:
    return "\n".join(f"- {item}" for item in items) + "\n"


def paired_cell(d: dict[str, list], spec: str, better: str, unit: float = 1.0,
                suffix: str = "", row_seeds: list | None = None) -> str:
    """'-395 / +22 / -25 (mean -133 ± 191; ESPO higher at 1 of 3)' for one comparison,
    each value divided by ``unit`` and followed by ``suffix`` (samples in thousands: k);
    the seeds are named when they are not the row's (a value missing at one of them)."""
    diffs = d["differences"]
    if not diffs:
        return "n/a"
    wins = sum(1 for v in diffs if (v > 0 if better == "higher" else v < 0))
    m, sd = ms(diffs)
    seeds = ("" if row_seeds is None or d["seeds"] == row_seeds
             else f"seeds {', '.join(str(s) for s in d['seeds'])}: ")
    return (seeds + " / ".join(format(v / unit, "+" + spec) + suffix for v in diffs)
            + f" (mean {format(m / unit, '+' + spec)}{suffix} ± {fmt(sd / unit, spec)}"
            f"{suffix}; ESPO {better} at {wins} of {len(diffs)})")
