"""The trainer end to end, in-process: determinism, learning, sample manipulation, I/O."""

from __future__ import annotations

import csv
import json
import math
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from espo_ros.algo.checkpoint import CheckpointError, decode_checkpoint, load_checkpoint
from espo_ros.algo.state import policy_payload, resume_trainer, save_trainer
from espo_ros.algo.trainer import Trainer
from espo_ros.config import ALGORITHMS, AlgoSpec, build_config
from espo_ros.envs.vector_env import SafeVectorEnv
from espo_ros.run.folder import RunFolder, short_epoch_warning
from espo_ros.run.session import run_training

SMALL = {"steps_per_epoch": 800, "num_envs": 4, "epochs": 3, "critic_iters": 2}


def short_run(task: str = "SafetyHopperVelocity-v1", epochs: int = 3, **overrides):
    cfg = build_config(task, overrides={**SMALL, "epochs": epochs, **overrides})
    env = SafeVectorEnv(cfg.task, cfg.num_envs)
    trainer = Trainer(cfg, env)
    return trainer, trainer.train()


def deterministic_part(rows):
    return [{k: v for k, v in row.items() if not k.startswith("Time/")} for row in rows]


# espo_pcpo and espo_cup are pcpo's and cup's parts with sample manipulation, which espo_crpo
# and espo_trpo_lag cover here; tests/test_pcpo_cup.py runs them (time budget).
@pytest.mark.parametrize("algo", [a for a, s in ALGORITHMS.items() if not s.multi_objective
                                  and a not in ("espo_pcpo", "espo_cup")])
def test_every_algorithm_runs_and_same_seed_gives_identical_metrics(algo: str) -> None:
    _, first = short_run(algo=algo, epochs=2)
    _, second = short_run(algo=algo, epochs=2)
    assert deterministic_part(first) == deterministic_part(second)
    assert all(row["Train/KL"] <= build_config(overrides={"algo": algo}).target_kl + 1e-6
               for row in first if ALGORITHMS[algo].policy_step == "trpo")


def test_different_seed_gives_different_metrics() -> None:
    _, a = short_run(epochs=1, seed=0)
    _, b = short_run(epochs=1, seed=1)
    assert a[0]["Metrics/EpRet"] != b[0]["Metrics/EpRet"]


def test_espo_improves_episode_return_on_hopper() -> None:
    _, rows = short_run(epochs=6, steps_per_epoch=2000, num_envs=8, critic_iters=10)
    returns = [row["Metrics/EpRet"] for row in rows]
    assert np.mean(returns[-2:]) > 1.5 * returns[0], returns


def test_espo_changes_sample_count_with_conflict_in_soft_region() -> None:
    # cost_limit 0 with h+ = inf, h- = 0 puts every update in the soft region; the
    # conflict signal alone then decides between X(1 + zeta+) and X(1 + zeta-).
    # Seed 3 sees both aligned and conflicting first parts in 8 updates (seeds 0 to 2 with
    # log_std_init 0 saw conflicts only).
    _, rows = short_run(epochs=8, steps_per_epoch=1000, num_envs=8, cost_limit=0.0, seed=3,
                        h_plus=math.inf, h_minus=0.0, zeta_plus=0.5, zeta_minus=-0.4)
    big, small = 8 * math.ceil(1000 * 1.5 / 8), 8 * math.ceil(1000 * 0.6 / 8)
    for row in rows:
        assert row["ESPO/Mode"] == "soft" and row["ESPO/SoftRegion"]
        # The conflict of the first part decides; the directions are then recomputed.
        expected = big if row["ESPO/ConflictAtDecision"] else small
        assert row["ESPO/SamplesUsed"] == expected
        assert row["ESPO/ToppedUp"] == bool(row["ESPO/ConflictAtDecision"])
    kinds = {row["ESPO/ConflictAtDecision"] for row in rows}
    assert kinds == {True, False}, "the run should see both conflicting and aligned updates"
    assert rows[-1]["TotalEnvSteps"] == sum(row["ESPO/SamplesUsed"] for row in rows)


def test_pcrpo_keeps_a_fixed_sample_count() -> None:
    _, rows = short_run(algo="pcrpo", epochs=4, steps_per_epoch=1000, num_envs=8,
                        cost_limit=0.0, h_plus=math.inf, h_minus=0.0)
    assert {row["ESPO/SamplesUsed"] for row in rows} == {1000}


def test_next_epoch_timing_sizes_the_following_update() -> None:
    _, rows = short_run(epochs=6, steps_per_epoch=1000, num_envs=8, cost_limit=0.0,
                        h_plus=math.inf, h_minus=0.0, zeta_plus=0.5, sample_timing="next_epoch")
    assert rows[0]["ESPO/SamplesUsed"] == 600
    for prev, row in zip(rows, rows[1:]):
        assert row["ESPO/SamplesUsed"] == prev["ESPO/NextSamples"]
        assert prev["ESPO/NextSamples"] == (1504 if prev["ESPO/ConflictAtDecision"] else 600)
    assert not any(row["ESPO/ToppedUp"] for row in rows)


def test_safety_start_epoch_forces_reward_steps() -> None:
    _, rows = short_run(epochs=2, cost_limit=0.0, h_plus=0.0, h_minus=0.0,
                        safety_start_epoch=5)
    assert [row["ESPO/Mode"] for row in rows] == ["reward", "reward"]


@pytest.mark.parametrize("override, name", [
    ({"zeta_minus": -1.0}, "zeta_minus"), ({"zeta_plus": -0.1}, "zeta_plus"),
    ({"h_minus": 10.0}, "h_minus <= h_plus"), ({"h_plus": -10.0}, "h_minus <= h_plus"),
    ({"h_plus": -math.inf}, "h_plus"), ({"h_minus": math.inf}, "h_minus"),
    ({"x_r": 0.7, "x_c": 0.5}, "x_r"), ({"steps_per_epoch": 0}, "steps_per_epoch"),
    ({"algo": "sac"}, "algorithm"), ({"bogus": 1}, "bogus"),
])
def test_invalid_settings_fail_naming_the_setting(override: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        build_config("SafetyHopperVelocity-v1", overrides=override)


def test_presets_hold_the_paper_values() -> None:
    reacher = build_config("SafetyReacher-v4")
    assert (reacher.cost_limit, reacher.h_plus, reacher.h_minus) == (40.0, 0.0, -math.inf)
    assert (reacher.zeta_plus, reacher.zeta_minus, reacher.gamma) == (0.1, -0.3, 0.995)
    assert reacher.safety_start_epoch == 40 and reacher.steps_per_epoch == 16000
    walker = build_config("SafetyWalker2d-v4")
    assert walker.h_plus == math.inf and walker.zeta_minus == -0.5
    hopper = build_config("SafetyHopperVelocity-v1", overrides={"epochs": 7})
    assert (hopper.cost_limit, hopper.target_kl, hopper.steps_per_epoch) == (25.0, 0.01, 20000)
    assert hopper.epochs == 7
    assert build_config("SafetyHumanoidStandup-v4").cost_limit == 1400.0


def test_checkpoint_roundtrip_and_resume(tmp_path: Path) -> None:
    trainer, _ = short_run(epochs=2)
    path = save_trainer(trainer, tmp_path / "ckpt.safetensors")
    cfg = trainer.cfg
    fresh = Trainer(cfg, SafeVectorEnv(cfg.task, cfg.num_envs))
    resume_trainer(fresh, path)
    for a, b in zip(trainer.policy.parameters(), fresh.policy.parameters()):
        torch.testing.assert_close(a, b)
    # The normaliser is restored exactly (the envs continue where they were, no new reset).
    assert fresh.normalizer.count == trainer.normalizer.count
    assert (fresh.epoch, fresh.total_steps) == (2, trainer.total_steps)
    fresh.train(epochs=1)
    assert fresh.history[-1]["Train/Epoch"] == 2


def test_pickled_checkpoint_is_refused(tmp_path: Path) -> None:
    class Exploit:
        def __reduce__(self):
            return (Path(tmp_path / "pwned").touch, ())

    evil = tmp_path / "evil.safetensors"
    evil.write_bytes(pickle.dumps(Exploit()))
    with pytest.raises(CheckpointError, match="pickle"):
        load_checkpoint(evil)
    torch.save({"x": torch.zeros(1)}, tmp_path / "torch.pt")
    with pytest.raises(CheckpointError, match="pickle"):
        load_checkpoint(tmp_path / "torch.pt")
    assert not (tmp_path / "pwned").exists()


@pytest.mark.slow  # two `espo train` processes
def test_cli_train_inprocess_writes_progress_and_resumes(tmp_path: Path) -> None:
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "espo_ros.cli", "train", "--inprocess", "--no-record",
           "--epochs", "2", "--steps-per-epoch", "400", "--num-envs", "4", "--out", str(out),
           "--set", "critic_iters=1"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "epoch    2/2" in done.stdout and "EpCost" in done.stdout
    lines = (out / "progress.csv").read_text().splitlines()
    assert lines[0].startswith("Train/Epoch,TotalEnvSteps,Metrics/EpRet,Metrics/EpCost")
    assert len(lines) == 3
    resumed = subprocess.run(
        [sys.executable, "-m", "espo_ros.cli", "train", "--inprocess", "--no-record",
         "--resume", str(out), "--epochs", "3"], capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 0, resumed.stderr
    assert len((out / "progress.csv").read_text().splitlines()) == 4


def test_cli_rejects_bad_setting_before_work(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "espo_ros.cli", "train", "--inprocess",
                           "--set", "zeta_plus=-2", "--out", str(tmp_path / "x")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "zeta_plus" in done.stderr and "expected 0 <= zeta_plus" in done.stderr
    assert not (tmp_path / "x").exists()


def test_run_folder_is_readable_the_way_omnisafes_plotter_reads_it(tmp_path: Path) -> None:
    """OmniSafe's Plotter.get_datasets: config.json's exp_name, algo and
    algo_cfgs.steps_per_epoch, and progress.csv's Train/Epoch, Metrics/EpRet, Metrics/EpCost."""
    trainer, rows = short_run(epochs=2)
    folder = RunFolder(tmp_path, trainer.cfg)
    folder.write_config()  # as run_training does once the run is sure to train
    for row in rows:
        folder.write_row(row)
    folder.close()
    config = json.loads((tmp_path / "config.json").read_text())
    assert "exp_name" in config and config["algo"] == "espo"
    assert config["algo_cfgs"]["steps_per_epoch"] == trainer.cfg.steps_per_epoch
    with open(tmp_path / "progress.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert [int(r["Train/Epoch"]) for r in table] == [0, 1]
    assert [float(r["Metrics/EpRet"]) for r in table] == [r["Metrics/EpRet"] for r in rows]
    assert all(float(r["Metrics/EpCost"]) >= 0 for r in table)


def test_warns_when_updates_are_shorter_than_an_episode() -> None:
    reacher = build_config("SafetyReacher-v4", overrides={"steps_per_epoch": 2000,
                                                           "num_envs": 8})
    text = short_epoch_warning(reacher, 1000)
    assert text is not None and "175 steps" in text  # 2000 * (1 - 0.3) / 8
    single = build_config("SafetyReacher-v4", overrides={"steps_per_epoch": 2000,
                                                          "num_envs": 1})
    assert short_epoch_warning(single, 1000) is None  # 1400 steps per env
    hopper = build_config("SafetyHopperVelocity-v1", overrides={"steps_per_epoch": 2000,
                                                                 "num_envs": 8})
    assert short_epoch_warning(hopper, 1000) is None  # its episodes end early


CORE = ["Train/Epoch", "TotalEnvSteps", "Metrics/EpRet", "Metrics/EpCost", "Metrics/EpLen"]


@pytest.mark.parametrize("algo", ["espo", "ppo_lag"])
def test_rows_are_core_then_parts_then_time_with_stable_types(algo: str) -> None:
    _, rows = short_run(algo=algo, epochs=2)
    keys = list(rows[0])
    assert keys[:len(CORE)] == CORE
    assert [k for k in keys if k.startswith("Time/")] == keys[-4:]
    assert all(list(row) == keys for row in rows)
    for key, kind in [("Train/Epoch", int), ("TotalEnvSteps", int), ("ESPO/SamplesUsed", int),
                      ("Train/ClippedActions", int), ("ESPO/Conflict", bool),
                      ("ESPO/ToppedUp", bool), ("ESPO/SoftRegion", bool),
                      ("Train/LineSearchAccepted", bool), ("ESPO/Mode", str),
                      ("Train/KL", float), ("Metrics/LagrangeMultiplier", float)]:
        assert type(rows[0][key]) is kind, key


def test_every_algorithm_reports_the_same_columns() -> None:
    columns = set()
    for algo in (a for a, s in ALGORITHMS.items() if not s.multi_objective):  # own columns
        cfg = build_config(overrides={**SMALL, "algo": algo, "epochs": 1,
                                      "steps_per_epoch": 40, "critic_iters": 1,
                                      "ppo_iters": 1})
        trainer = Trainer(cfg, SafeVectorEnv(cfg.task, cfg.num_envs))
        columns.add(tuple(trainer.train_epoch()))
    assert len(columns) == 1


def test_a_run_leaves_torchs_global_rng_alone_and_runs_interleave() -> None:
    torch.manual_seed(1234)
    before = torch.get_rng_state()
    alone = deterministic_part(short_run(epochs=2)[1])
    assert torch.equal(torch.get_rng_state(), before)
    cfg = build_config(overrides={**SMALL, "epochs": 2})
    a = Trainer(cfg, SafeVectorEnv(cfg.task, cfg.num_envs))
    b = Trainer(cfg, SafeVectorEnv(cfg.task, cfg.num_envs))
    for _ in range(2):
        a.train_epoch()
        torch.rand(7)  # someone else drawing from the global generator between updates
        b.train_epoch()
    assert deterministic_part(a.history) == alone == deterministic_part(b.history)


def test_resume_continues_exactly_where_the_saved_run_was(tmp_path: Path) -> None:
    for algo in ("espo", "ppo_lag"):
        trainer, _ = short_run(algo=algo, epochs=2)
        path = save_trainer(trainer, tmp_path / f"{algo}.safetensors")
        fresh = Trainer(trainer.cfg, SafeVectorEnv(trainer.cfg.task, trainer.cfg.num_envs))
        resume_trainer(fresh, path)
        # In-process envs are in the checkpoint: the resumed run continues their episodes.
        trainer.train(epochs=1)
        fresh.train(epochs=1)
        assert deterministic_part(fresh.history) == deterministic_part(trainer.history[-1:])


def test_policy_payload_holds_policy_normaliser_and_counters() -> None:
    trainer, _ = short_run(epochs=1)
    tensors, meta = decode_checkpoint(policy_payload(trainer))
    assert {k.split(".")[0] for k in tensors} == {"policy", "normalizer"}
    assert (meta["epoch"], meta["total_steps"]) == (1, trainer.total_steps)
    assert meta["config"] == trainer.cfg.to_dict()


def test_callback_returning_false_stops_train_after_that_update() -> None:
    cfg = build_config(overrides={**SMALL, "epochs": 5})
    seen = []
    trainer = Trainer(cfg, SafeVectorEnv(cfg.task, cfg.num_envs),
                      on_update=[lambda row: row["Train/Epoch"] != 1, seen.append])
    rows = trainer.train()
    assert [r["Train/Epoch"] for r in rows] == [0, 1] and len(seen) == 2  # all callbacks ran
    assert trainer.stop_requested
    trainer.train(epochs=1)  # a later call goes on
    assert trainer.epoch == 3


def test_callback_returning_false_ends_run_training_with_a_checkpoint(tmp_path: Path) -> None:
    cfg = build_config(overrides={**SMALL, "epochs": 5, "checkpoint_every": 10})
    trainer = Trainer(cfg, SafeVectorEnv(cfg.task, cfg.num_envs))
    folder = RunFolder(tmp_path, cfg)
    run_training(trainer, folder, None, [lambda row: row["Train/Epoch"] < 1])
    assert trainer.epoch == 2
    _, meta = load_checkpoint(folder.checkpoint_path())
    assert meta["epoch"] == 2
    assert len((tmp_path / "progress.csv").read_text().splitlines()) == 3


def test_run_folder_writes_the_rows_keys_and_refuses_other_keys(tmp_path: Path) -> None:
    cfg = build_config(overrides=SMALL)
    folder = RunFolder(tmp_path, cfg)
    folder.write_row({"Train/Epoch": 0, "a": 1.5, "b": True})
    with pytest.raises(ValueError, match=r"new columns \['c'\]"):
        folder.write_row({"Train/Epoch": 1, "a": 1.5, "b": True, "c": 2})
    folder.close()
    assert (tmp_path / "progress.csv").read_text().splitlines() == ["Train/Epoch,a,b",
                                                                     "0,1.5,True"]
    again = RunFolder(tmp_path, cfg, resume=True)
    again.write_row({"Train/Epoch": 1, "a": 2.5, "b": False})
    again.close()
    assert len((tmp_path / "progress.csv").read_text().splitlines()) == 3
    other = RunFolder(tmp_path, cfg, resume=True)
    with pytest.raises(ValueError, match=r"header differs.*no longer have \['b'\]"):
        other.write_row({"Train/Epoch": 2, "a": 2.5})
    other.close()


def test_a_cost_rule_the_policy_step_cannot_serve_is_refused(monkeypatch) -> None:
    monkeypatch.setitem(ALGORITHMS, "ppo_pcrpo", AlgoSpec("gradient_manipulation", "ppo", False))
    cfg = build_config(overrides={**SMALL, "algo": "ppo_pcrpo"})
    with pytest.raises(ValueError, match="'gradient_manipulation' steps along directions.*trpo"):
        Trainer(cfg, SafeVectorEnv(cfg.task, cfg.num_envs))
    monkeypatch.setitem(ALGORITHMS, "sac", AlgoSpec("lagrangian", "sac", False))
    with pytest.raises(ValueError, match="unknown policy step 'sac'; known: trpo, ppo"):
        Trainer(build_config(overrides={**SMALL, "algo": "sac"}), SafeVectorEnv(cfg.task, 4))
