"""An update's metrics row: what the trainer and each of its parts report, merged."""

from __future__ import annotations

Metrics = dict[str, float | int | str | bool]
"""Metric name -> value; bools stay bools and counts ints (progress.csv writes them as is)."""


def merge_metrics(*reports: Metrics) -> Metrics:
    """One row from the reports in the order given; a name reported twice is an error."""
    row: Metrics = {}
    for report in reports:
        twice = row.keys() & report.keys()
        if twice:
            raise ValueError(f"metrics {sorted(twice)} are reported by two parts")
        row.update(report)
    return row
