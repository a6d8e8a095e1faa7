"""The summary line `espo train` ends with: its final numbers against the limit."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from espo_ros.run.folder import print_run_summary

COLUMNS = ("Train/Epoch", "TotalEnvSteps", "Metrics/EpRet", "Metrics/EpCost",
           "Metrics/EpisodesFinished", "Metrics/CostLimit", "ESPO/Mode", "ESPO/ToppedUp")


def write_progress(folder: Path, costs: list[float], episodes: list[int]) -> None:
    with (folder / "progress.csv").open("w", newline="") as f:
        out = csv.writer(f)
        out.writerow(COLUMNS)
        for k, (cost, n) in enumerate(zip(costs, episodes)):
            out.writerow([k, 400 * (k + 1), "nan" if n == 0 else 10.0 + k, cost, n, 25.0,
                          "reward", "False"])


@pytest.mark.parametrize("costs, episodes, says", [
    ([30.0, 20.0], [3, 2], "final EpRet 11.00, final EpCost 20.00 (within the limit 25)"),
    ([10.0, 40.0], [3, 2], "final EpCost 40.00 (above the limit 25)"),
    # No episode in the final updates: NaN is neither within nor above the limit.
    ([float("nan"), float("nan")], [0, 0],
     "800 env steps, no episode finished in the last 10% of updates (limit 25)"),
])
def test_the_summary_puts_the_final_cost_against_the_limit_or_says_none_finished(
        tmp_path, capsys, costs, episodes, says):
    write_progress(tmp_path, costs, episodes)
    print_run_summary(tmp_path, None)
    line = capsys.readouterr().out
    assert line.startswith("espo: summary: 2 updates, 800 env steps, ") and says in line


def test_espo_info_prints_a_start_time_to_the_nanosecond_of_metadata_yaml():
    from espo_ros.cli import _stamp

    ns = 1_798_184_471_574_922_874  # metadata.yaml's starting_time of a real run
    assert _stamp(ns).endswith(".574 (1798184471.574922874)")
    assert _stamp(5).endswith(".000 (0.000000005)")
