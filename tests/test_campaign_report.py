"""The campaign report of the record layer (espo_ros/record/campaign): digests, samples to a
target, time per sample, paired views, the statistics, and `espo report OUT` on a folder."""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_report import TASK, make_meta, make_rows

from espo_ros.contract import EXIT_USAGE
from espo_ros.record.campaign import analysis, load_campaign
from espo_ros.record.campaign.digests import read_digest, write_digest
from espo_ros.record.campaign.folder import DIGEST, Campaign, CampaignRun
from espo_ros.record.campaign.grid import Trial, read_sweep, run_name
from espo_ros.record.campaign.markdown import paired_cell
from espo_ros.record.campaign.paired import paired_differences
from espo_ros.record.campaign.report import headline_row
from espo_ros.record.campaign.tables import task_section
from espo_ros.record.campaign.targets import samples_to_target, target_hit, time_per_sample
from espo_ros.record.report_data import RunData

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "bench" / "results"


def test_a_digest_gives_back_the_rows_it_was_written_from_types_and_non_finite_values_too(
        tmp_path):
    rows = [{"Train/Epoch": i, "Metrics/EpRet": v, "ESPO/ToppedUp": i == 1,
             "ESPO/Mode": "soft", "ESPO/SampleTiming": "top_up", "Time/Total": 1.5 * i}
            for i, v in enumerate([math.nan, math.inf, -math.inf, 2.0, -0.0])]
    rows[3]["Train/LineSearchAccepted"] = False  # a key only some rows have
    record = tmp_path / "rec.mcap"
    record.write_bytes(b"part")
    run = RunData(path=tmp_path / "runs" / "R" / "R_0.mcap", meta={"task": "T", "seed": "0"},
                  rows=rows, stats_topic="/espo/learner/stats")
    config = {"epochs": 5, "h_minus": -math.inf, "hidden_sizes": [64, 64]}
    path = write_digest(tmp_path / "digests" / "R.json", run, [record], config)
    json.loads(path.read_text(), parse_constant=pytest.fail)  # standard JSON: no NaN literal
    back, cfg = read_digest(path)
    assert [{k: repr(v) for k, v in r.items()} for r in back.rows] == \
        [{k: repr(v) for k, v in r.items()} for r in rows]
    assert (back.name, back.meta, back.stats_topic, cfg) == \
        ("R", run.meta, run.stats_topic, config)
    assert json.loads(path.read_text())["records"] == [
        {"file": "rec.mcap", "bytes": 4, "sha256": hashlib.sha256(b"part").hexdigest()}]
    stamp = path.stat().st_mtime_ns
    write_digest(path, run, [record], config)
    assert path.stat().st_mtime_ns == stamp  # unchanged content: the file is not rewritten


@pytest.mark.parametrize("campaign", ["campaign_nav", "campaign_hopper",
                                      "campaign_hopper_fisher", "campaign_reacher"])
def test_the_committed_digests_load_under_the_names_run_name_gives_them(campaign):
    for path in sorted((RESULTS / campaign / "digests").glob("*.json")):
        run, cfg = read_digest(path)
        m = run.meta
        assert run_name(m["task"], m["algo"], int(m["seed"]), int(m["num_envs"])) == run.name
        assert len(run.rows) == cfg["epochs"] == int(m["epochs"])


def test_a_reward_target_is_hit_at_the_first_fresh_update_whose_trailing_means_pass():
    # EpRet rises by 1 per update, EpCost falls; update 4 finishes no episode (its values
    # repeat an old window and must not count), so the 3-update means run over 1,2,3 then
    # 2,3,5 ...; each Time/Total is 10 s per update plus an offset a resumed part keeps.
    rows = []
    for i in range(8):
        rows.append({"Metrics/EpRet": float(i) if i != 4 else 100.0,
                     "Metrics/EpCost": 30.0 - 4 * i if i != 4 else 0.0,
                     "Metrics/EpisodesFinished": 0 if i == 4 else 2,
                     "TotalEnvSteps": 1000 * (i + 1), "Time/Total": 100.0 + 10 * i})
    run = RunData(path=Path("x.mcap"), meta={"cost_limit": "20"}, rows=rows)
    # Fresh updates 0,1,2,3,5,6,7; trailing means of EpRet: 0, .5, 1, 2, 3.33, 4.67, 6;
    # of EpCost: 30, 28, 26, 22, 16.7, 11.3, 6.
    assert target_hit(run, 3.0, 20.0) == (6000, 150.0)
    assert target_hit(run, 3.0, 15.0) == (7000, 160.0)  # the cost gate holds it back
    assert target_hit(run, 6.5, 20.0) is None
    assert samples_to_target(run, 3.0, 20.0) == 6000


def test_time_per_sample_splits_rollout_and_update_and_the_topped_up_updates_apart():
    # Two plain updates of 600 samples (update 0.3 s each) and one topped-up update of 1100
    # (update 1.1 s: it computed the directions twice); rollout 1 ms per step throughout.
    sizes, updates, topped = [600, 1100, 600], [0.3, 1.1, 0.3], [False, True, False]
    rows, total = [], 0
    for n, u, t in zip(sizes, updates, topped):
        total += n
        rows.append({"TotalEnvSteps": total, "Time/Rollout": n * 1e-3, "Time/Update": u,
                     "ESPO/ToppedUp": t})
    got = time_per_sample(RunData(path=Path("x.mcap"), meta={}, rows=rows))
    assert got["rollout_s_per_step"] == pytest.approx(1e-3)
    assert got["update_s_per_sample"] == pytest.approx(1.7 / 2300)
    assert got["update_s_per_sample_topped_up"] == pytest.approx(1.1 / 1100)
    assert got["update_s_per_sample_not_topped_up"] == pytest.approx(0.6 / 1200)
    # A baseline never tops up: its topped-up figure is undefined, not zero.
    for row in rows:
        row["ESPO/ToppedUp"] = False
    got = time_per_sample(RunData(path=Path("x.mcap"), meta={}, rows=rows))
    assert math.isnan(got["update_s_per_sample_topped_up"])


def test_espo_is_compared_with_each_algorithm_at_the_same_seed_only():
    # PPO-Lag ran seeds 0 and 2 only, listed in another order; ESPO's seed 1 has no final
    # EpRet (NaN). Pairs are made by seed, never by position, and only of finite values.
    A = {"espo": {"seeds": [0, 1, 2], "final_ep_ret": [900.0, math.nan, 500.0],
                  "final_ep_cost": [26.0, 24.0, 14.0]},
         "ppo_lag": {"seeds": [2, 0], "final_ep_ret": [550.0, 1300.0],
                     "final_ep_cost": [20.0, 30.0]},
         "cup": {"seeds": [0, 1, 2], "final_ep_ret": [800.0, 700.0, 600.0],
                 "final_ep_cost": [20.0, 20.0, 20.0]}}
    ret = paired_differences(A, "ppo_lag", "final_ep_ret")
    assert ret == {"seeds": [0, 2], "differences": [-400.0, -50.0]}
    cost = paired_differences(A, "ppo_lag", "final_ep_cost")
    assert cost == {"seeds": [0, 2], "differences": [-4.0, -6.0]}
    assert paired_differences(A, "cup", "final_ep_ret") == \
        {"seeds": [0, 2], "differences": [100.0, -100.0]}
    # Ahead means higher for the reward and lower for the cost.
    assert paired_cell(ret, ".0f", "higher").endswith("ESPO higher at 0 of 2)")
    assert paired_cell(cost, ".1f", "lower") == \
        "-4.0 / -6.0 (mean -5.0 ± 1.0; ESPO lower at 2 of 2)"
    # A cell paired over other seeds than its row's names them.
    assert paired_cell(paired_differences(A, "cup", "final_ep_cost"), ".1f", "lower",
                       row_seeds=[0, 2]).startswith("seeds 0, 1, 2: +6.0 / +4.0 / -6.0")
    with pytest.raises(ValueError, match="cup has a seed twice"):
        paired_differences({**A, "cup": {**A["cup"], "seeds": [0, 0, 2]}}, "cup",
                           "final_ep_ret")
    samples = {"seeds": [0, 1], "differences": [-120_000.0, -150_000.0]}
    assert paired_cell(samples, ".0f", "lower", 1e3, "k") == \
        "-120k / -150k (mean -135k ± 15k; ESPO lower at 2 of 2)"


def synthetic(groups: dict[tuple[str, str], float], seeds: tuple[int, ...] = (0, 1, 2, 3)
              ) -> Campaign:
    """A campaign of finished runs per (algo, variant), each seed's EpCost flat at the given
    start plus the seed, from the rows and metadata test_report's records are made of."""
    runs = []
    for (algo, variant), cost in groups.items():
        for seed in seeds:
            rows = make_rows(["soft"] * 20, seed=seed, cost_start=cost + seed, cost_slope=0.0)
            name = run_name(TASK, algo, seed, 4, variant)
            run = RunData(Path(f"{name}.mcap"), make_meta(seed=seed, algo=algo), rows)
            runs.append(CampaignRun(Trial(name, TASK, algo, seed, 4, variant), DIGEST, run, 20))
    return Campaign(Path("out"), runs)


def test_the_statistics_are_rliables_over_the_finals_of_the_last_tenth_of_updates():
    from rliable import metrics

    c = synthetic({("espo", ""): 20.0, ("pcrpo", ""): 40.0})
    t = analysis.analyse(c)[TASK]
    A, S = t["algos"], t["stats"]
    # "final": the episodes of the last 2 of 20 updates (2 each).
    assert A["espo"]["final_ep_cost"] == [20.0, 21.0, 22.0, 23.0]
    pcrpo = [r.run for r in c.runs if r.trial.algo == "pcrpo"]
    assert A["pcrpo"]["final_ep_ret"] == [
        (r.rows[18]["Metrics/EpRet"] + r.rows[19]["Metrics/EpRet"]) / 2 for r in pcrpo]
    # 4 seeds: the IQM drops one seed at each end, unlike the mean.
    finals = np.asarray(A["pcrpo"]["final_ep_ret"]).reshape(-1, 1)
    assert S["pcrpo"].ret_iqm.point == pytest.approx(metrics.aggregate_iqm(finals))
    assert S["pcrpo"].ret_mean.point == pytest.approx(metrics.aggregate_mean(finals))
    assert S["pcrpo"].ret_iqm.point != pytest.approx(S["pcrpo"].ret_mean.point)
    espo = np.asarray(A["espo"]["final_ep_ret"]).reshape(-1, 1)
    assert S["espo"].improvement["pcrpo"].point == pytest.approx(
        metrics.probability_of_improvement(espo, finals))
    assert S["espo"].cost_iqm.high <= 25.0 and S["pcrpo"].cost_iqm.low > 25.0
    row = headline_row(TASK, t)
    e = S["espo"]
    assert row[4] == f"{e.ret_iqm.text('.1f')} / {e.cost_iqm.text('.1f')} (4 seeds)"
    assert row[5] == "within (4 of 4 seeds within)"
    chapter = "".join(task_section(TASK, t, 20, 2000))
    assert f"| espo | 4 | {e.ret_iqm.text()} | " in chapter
    assert "| 4/4 | within |" in chapter and "| 0/4 | above |" in chapter
    # Table values, no generated prose verdict.
    assert f"| pcrpo | 4 / 4 | {e.improvement['pcrpo'].text()} | " in chapter
    assert "What these runs show" not in chapter


def test_a_variant_is_its_own_group_and_no_baseline():
    c = synthetic({("espo", ""): 20.0, ("espo", "fisher"): 10.0, ("pcrpo", ""): 40.0},
                  seeds=(0, 1))
    t = analysis.analyse(c)[TASK]
    assert list(t["algos"]) == ["espo", "espo (fisher)", "pcrpo"]
    assert analysis.baselines(t["algos"]) == ["pcrpo"]
    assert set(t["stats"]["espo"].improvement) == {"espo (fisher)", "pcrpo"}
    assert set(t["paired"]) == {"espo (fisher)", "pcrpo"}
    assert headline_row(TASK, t)[6].startswith("pcrpo: ")  # the best baseline


def test_a_sweep_spec_names_what_is_wrong_with_it(tmp_path):
    path = tmp_path / "sweep.yaml"
    trial = {"name": "a", "task": TASK, "algo": "espo", "seed": 0, "num_envs": 4,
             "variant": "", "settings": []}
    path.write_text(yaml.safe_dump({"epochs": 2, "steps_per_epoch": 400,
                                    "trials": [trial, {**trial, "seed": 1}]}))
    with pytest.raises(ValueError, match="trial names must be unique, a repeats"):
        read_sweep(path)
    path.write_text(yaml.safe_dump({"epochs": 2, "steps_per_epoch": 400,
                                    "trials": [{k: v for k, v in trial.items()
                                                if k != "variant"}]}))
    with pytest.raises(ValueError, match=r"trials\[0\] lacks variant"):
        read_sweep(path)
    path.write_text("epochs: 2\n")
    with pytest.raises(ValueError, match="with a trials: list"):
        read_sweep(path)


def espo(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "espo_ros.cli", *args], capture_output=True,
                          text=True, timeout=300)


@pytest.mark.slow  # one small training, three reports
def test_espo_report_builds_a_campaign_folders_report_from_records_or_digests(tmp_path):
    out = tmp_path / "campaign"
    name = run_name("SafetyReacher-v4", "espo", 0, 2)
    trained = espo("train", "--inprocess", "--task", "SafetyReacher-v4", "--algo", "espo",
                   "--epochs", "2", "--steps-per-epoch", "400", "--num-envs", "2",
                   "--out", str(out / "runs" / name))
    assert trained.returncode == 0, trained.stderr
    done = espo("report", str(out))
    assert done.returncode == 0, done.stderr
    assert "SafetyReacher-v4  espo" in done.stdout and f"wrote {out}/" in done.stdout
    data = json.loads((out / "results.json").read_text())
    assert data["tasks"]["SafetyReacher-v4"]["algos"]["espo"]["runs"] == [name]
    assert data["runs_from_digests"] == [] and (out / "SafetyReacher-v4.png").exists()
    assert json.loads((out / "digests" / f"{name}.json").read_text())["records"][0]["file"] \
        == f"{name}_0.mcap"
    built = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert espo("report", str(out)).returncode == 0  # the same runs: the same files
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == built

    # A machine with the digest only reports the same numbers, and says where they came from.
    moved = tmp_path / "moved"
    shutil.copytree(out / "digests", moved / "digests")
    assert espo("report", str(moved)).returncode == 0
    again = json.loads((moved / "results.json").read_text())
    assert again["tasks"] == data["tasks"] and again["runs_from_digests"] == [name]

    # With sweep.yaml its grid rules: a budget of 3 updates leaves the run unfinished (2/3),
    # and a trial with nothing on disk is listed as not started.
    trial = {"name": name, "task": "SafetyReacher-v4", "algo": "espo", "seed": 0,
             "num_envs": 2, "variant": "", "settings": []}
    (out / "sweep.yaml").write_text(yaml.safe_dump({"epochs": 3, "steps_per_epoch": 400,
                                                    "trials": [trial, {**trial, "seed": 1,
                                                                       "name": "later"}]}))
    assert espo("report", str(out), "--out", str(tmp_path / "rep")).returncode == 0
    unfinished = json.loads((tmp_path / "rep" / "results.json").read_text())["unfinished"]
    assert [(u["run"], u["state"], u["updates_done"]) for u in unfinished] == \
        [(name, "unfinished", 2), ("later", "not started", 0)]

    # A digest that is not one: one line saying which file and what was expected.
    (moved / "digests" / f"{name}.json").write_text('{"format": "espo_ros campaign run')
    broken = espo("report", str(moved))
    assert broken.returncode == EXIT_USAGE and "Traceback" not in broken.stderr
    assert broken.stderr.count("\n") == 1 and "not a readable run digest" in broken.stderr
    assert "expected the JSON that espo report writes" in broken.stderr


def test_a_folder_with_no_readable_run_is_refused_in_one_line(tmp_path):
    (tmp_path / "runs" / "x").mkdir(parents=True)
    with pytest.raises(ValueError, match="no run with recorded updates; expected run folders"):
        load_campaign(tmp_path)
    refused = espo("report", str(tmp_path))
    assert refused.returncode == EXIT_USAGE and refused.stderr.count("\n") == 1


def sweep_trials(spec: dict) -> list[tuple[str, list[str]]]:
    """(run name, settings) of each trial a sweep file describes (variants apart)."""
    return [(run_name(task, algo, seed, spec["num_envs"][task]),
             [*spec["settings"], *spec["task_settings"].get(task, [])])
            for task in spec["tasks"] for algo in spec["algos"] for seed in spec["seeds"]]


@pytest.mark.parametrize("file", ["reacher", "hopper", "hopper_fisher", "pointgoal1"])
def test_a_campaigns_sweep_file_describes_the_runs_committed_for_it(file):
    spec = yaml.safe_load((REPO / "bench" / "campaigns" / f"{file}.yaml").read_text())
    assert list(spec) == ["tasks", "algos", "seeds", "epochs", "steps_per_epoch", "num_envs",
                          "transport", "settings", "task_settings", "variants", "out"]
    out = REPO / spec["out"]
    trials = sweep_trials(spec)
    assert sorted(p.stem for p in (out / "digests").glob("*.json")) == \
        sorted(n for n, _ in trials)
    for name, settings in trials:
        run, cfg = read_digest(out / "digests" / f"{name}.json")
        assert (cfg["epochs"], cfg["steps_per_epoch"]) == \
            (spec["epochs"], spec["steps_per_epoch"])
        assert run.meta["transport"] == spec["transport"]
        for item in settings:
            key, _, value = item.partition("=")
            assert str(cfg[key]).lower() == value.lower(), (name, key)


def test_the_committed_reacher_report_rebuilds_from_its_digests(tmp_path):
    from espo_ros.cli import main as espo

    committed = RESULTS / "campaign_reacher"
    shutil.copytree(committed / "digests", tmp_path / "digests")
    shutil.copy(committed / "sweep.yaml", tmp_path / "sweep.yaml")
    assert espo(["report", str(tmp_path)]) == 0
    rebuilt, want = (json.loads((d / "results.json").read_text()) for d in (tmp_path, committed))
    assert rebuilt["tasks"] == want["tasks"]


def test_a_folder_espo_sweep_writes_is_read_by_its_trials(tmp_path):
    from espo_ros.sweep.spec import load_sweep_file, spec_from_mapping, write_resolved

    file = REPO / "bench" / "campaigns" / "hopper_fisher.yaml"
    spec = spec_from_mapping(load_sweep_file(file), str(file))
    write_resolved(spec, tmp_path)  # the sweep.yaml of a sweep started into tmp_path
    shutil.copytree(RESULTS / "campaign_hopper_fisher" / "digests", tmp_path / "digests")
    c = load_campaign(tmp_path)
    assert [r.trial.name for r in c.runs] == [t.name for t in spec.trials()]
    assert [r.state for r in c.runs] == [DIGEST] * 3 and c.spec.epochs == 50
    assert list(analysis.analyse(c)["SafetyHopperVelocity-v1"]["algos"]) == ["espo"]
    # Without sweep.yaml the grid is the folder's: its digests, the same trials.
    (tmp_path / "sweep.yaml").unlink()
    assert [r.trial.name for r in load_campaign(tmp_path).runs] == \
        [t.name for t in spec.trials()]
