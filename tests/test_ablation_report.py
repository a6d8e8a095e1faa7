"""bench/ablation_report.py: one row per variant, over campaign folders or a sweep's variants."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from test_report import TASK, make_meta, make_rows

from espo_ros.record.campaign.digests import digest_path, write_digest
from espo_ros.record.campaign.grid import run_name
from espo_ros.record.report_data import RunData

REPO = Path(__file__).resolve().parent.parent
ABLATION = REPO / "bench" / "results" / "ablation_nav"


def ablation(out: Path, *items: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "bench/ablation_report.py", str(out), *items],
                          cwd=REPO, capture_output=True, text=True, timeout=300)


@pytest.mark.slow  # the bootstrap intervals of four variants
def test_the_committed_ablation_table_rebuilds_from_its_digests(tmp_path):
    committed = json.loads((ABLATION / "summary.json").read_text())
    items = shlex.split(committed["command"])[3:]  # after the program and its OUT
    done = ablation(tmp_path, *items)
    assert done.returncode == 0, done.stderr
    rebuilt = json.loads((tmp_path / "summary.json").read_text())
    assert rebuilt["variants"] == committed["variants"]
    # Every line but the one naming the command (its OUT differs) as committed.
    got, want = ((d / "README.md").read_text().splitlines() for d in (tmp_path, ABLATION))
    assert [x for x in got if not x.startswith("Built by")] == \
        [x for x in want if not x.startswith("Built by")]


def sweep_folder(out: Path, variants: dict[str, float], seeds=(0, 1, 2), done=None) -> None:
    """A sweep's folder with the digests of its finished trials: per variant, each seed's
    EpCost flat at the given start plus the seed (``done``: the trials finished)."""
    trials = []
    for variant, cost in variants.items():
        for seed in seeds:
            name = run_name(TASK, "espo", seed, 4, variant)
            trials.append({"name": name, "task": TASK, "algo": "espo", "seed": seed,
                           "num_envs": 4, "variant": variant,
                           "settings": ["h_minus=-6", f"h_plus={int(cost)}"]})
            if done is None or name in done:
                rows = make_rows(["soft"] * 20, seed=seed, cost_start=cost + seed,
                                 cost_slope=0.0)
                run = RunData(out / "runs" / name / f"{name}_0.mcap",
                              make_meta(seed=seed), rows)
                write_digest(digest_path(out, name), run, [], {"epochs": 20})
    (out / "sweep.yaml").write_text(yaml.safe_dump({"epochs": 20, "steps_per_epoch": 2000,
                                                    "trials": trials}))


@pytest.mark.slow  # four reports
def test_a_sweep_folder_gives_one_row_per_variant_named_by_it(tmp_path):
    sweep = tmp_path / "sweep"
    sweep_folder(sweep, {"hplus3": 3.0, "hplus0": 30.0})
    done = ablation(tmp_path / "rep", str(sweep))
    assert done.returncode == 0, done.stderr
    summary = json.loads((tmp_path / "rep" / "summary.json").read_text())
    rows = {r["label"]: r for r in summary["variants"]}
    assert list(rows) == ["hplus3", "hplus0"] and "left_out" not in summary
    assert rows["hplus3"]["final_ep_cost"] == [3.0, 4.0, 5.0]
    assert rows["hplus0"]["final_ep_cost"] == [30.0, 31.0, 32.0]
    # What a variant changes: the settings not every trial of the sweep has.
    assert rows["hplus3"]["settings"] == ["h_plus=3"] and rows["hplus3"]["variant"] == "hplus3"
    assert (rows["hplus3"]["within"], rows["hplus0"]["within"]) == (3, 0)  # b = 25
    readme = (tmp_path / "rep" / "README.md").read_text()
    assert "| hplus3 | 3 |" in readme and "- hplus0: `h_plus=30`" in readme

    # One variant under a label of its own, beside another; a folder of several variants
    # needs one named.
    picked = ablation(tmp_path / "one", f"h+0={sweep}:hplus0", f"h+3={sweep}:hplus3")
    assert picked.returncode == 0, picked.stderr
    labels = [r["label"] for r in
              json.loads((tmp_path / "one" / "summary.json").read_text())["variants"]]
    assert labels == ["h+0", "h+3"]
    vague = ablation(tmp_path / "two", f"all={sweep}")
    assert vague.returncode == 1 and "holds the variants hplus3, hplus0" in vague.stderr
    unknown = ablation(tmp_path / "two", f"x={sweep}:hplus9")
    assert unknown.returncode == 1 and "no variant 'hplus9'" in unknown.stderr


def test_a_sweep_still_training_reports_its_finished_runs_and_lists_the_others(tmp_path):
    sweep = tmp_path / "sweep"
    finished = {run_name(TASK, "espo", s, 4, "a") for s in (0, 1)}
    sweep_folder(sweep, {"a": 3.0, "b": 0.0}, done=finished)
    done = ablation(tmp_path / "rep", str(sweep))
    assert done.returncode == 0, done.stderr
    summary = json.loads((tmp_path / "rep" / "summary.json").read_text())
    assert [(r["label"], r["seeds"]) for r in summary["variants"]] == [("a", ["0", "1"])]
    assert [(u["label"], u["state"]) for u in summary["left_out"]] == \
        [("a", "not started")] + [("b", "not started")] * 3
    readme = (tmp_path / "rep" / "README.md").read_text()
    assert f"{run_name(TASK, 'espo', 2, 4, 'a')} (a: not started, 0/20 updates)" in readme
