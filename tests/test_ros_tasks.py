"""Every task trains over ROS, and the learner takes what it is not told from its sims."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from conftest import node_executable

from espo_ros.envs.tasks import TASKS

pytestmark = pytest.mark.ros


def progress_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if not k.startswith("Time/")}
                for row in csv.DictReader(f)]


# One algorithm per task, so each of the one trainer's settings also runs over ROS once
# (the baselines PCPO and CUP and their ESPO variants among them), at no extra cost.
ALGO_OF_TASK = dict(zip(TASKS, ["espo", "pcpo", "cup", "espo_pcpo", "espo_cup", "ppo_lag",
                                "trpo_lag", "crpo", "pcrpo", "espo_crpo",
                                "espo_trpo_lag", "ppo_lag"], strict=True))


def inprocess(out: Path, task: str) -> list[dict[str, str]]:
    """The same update in one process: the CLI, in this test's interpreter."""
    from espo_ros.cli import main

    assert main(["train", "--inprocess", "--no-record", "--task", task,
                 "--algo", ALGO_OF_TASK[task], "--epochs", "1",
                 "--steps-per-epoch", "200", "--num-envs", "2", "--set", "critic_iters=1",
                 "--out", str(out)]) == 0
    return progress_rows(out / "progress.csv")


@pytest.mark.slow
# 24 processes start at once (12 sims, 12 learners, each importing torch): 80-125 s on a
# quiet 2-core machine, over 300 s in a CI run beside two trainings and other tests.
@pytest.mark.timeout(900)
def test_every_task_trains_over_ros_with_the_inprocess_metrics(procs, tmp_path: Path):
    """Every task at once, each a sim and a learner in its own namespace (one update of
    2 envs x 100 steps: enough to cross DDS both ways and finish the update), each with
    another algorithm; the learners take task and num_envs from their sims."""
    learners = {}
    for k, task in enumerate(TASKS):
        sim(procs, f"/t_task{k}", task, 2)
        learners[task] = procs([
            node_executable("learner_node"), "--ros-args", "-r", f"__ns:=/t_task{k}",
            "-p", f"run_dir:={tmp_path / 'ros' / task}", "-p", f"algo:={ALGO_OF_TASK[task]}",
            "-p", "epochs:=1",
            "-p", "steps_per_epoch:=200", "-p", "critic_iters:=1",
            "-p", "connect_timeout:=120.0"])
    for task, node in learners.items():
        assert node.wait(timeout=800) == 0, f"{task}: {node.output}"
        assert f"training {ALGO_OF_TASK[task]} on {task} with 2 envs" in node.output
    differ = [task for task in TASKS
              if progress_rows(tmp_path / "ros" / task / "progress.csv")
              != inprocess(tmp_path / "local" / task, task)]
    assert not differ, f"ROS and in-process metrics differ for {differ}"


def sim(procs, ns: str, task: str | None = None, num_envs: int | None = None):
    cmd = [node_executable("sim_node"), "--ros-args", "-r", f"__ns:={ns}"]
    cmd += ["-p", f"task:={task}"] if task else []
    cmd += ["-p", f"num_envs:={num_envs}"] if num_envs else []
    return procs(cmd)


def learner(procs, ns: str, run_dir: Path, *params: str):
    cmd = [node_executable("learner_node"), "--ros-args", "-r", f"__ns:={ns}",
           "-p", f"run_dir:={run_dir}", "-p", "epochs:=1", "-p", "steps_per_epoch:=400",
           "-p", "critic_iters:=1"]
    for param in params:
        cmd += ["-p", param]
    return procs(cmd)


def test_the_readme_pair_trains_with_the_sims_num_envs(procs, tmp_path: Path) -> None:
    """sim_node and learner_node with their defaults: the learner runs the sims' 8 envs."""
    sim(procs, "/t_pair")
    node = learner(procs, "/t_pair", tmp_path)
    assert node.wait(timeout=180) == 0, node.output
    assert "with 8 envs" in node.output
    (row,) = progress_rows(tmp_path / "progress.csv")
    assert int(row["TotalEnvSteps"]) % 8 == 0  # whole vector steps of 8 envs


def test_the_learner_takes_its_task_from_config_file_or_the_sims(procs, tmp_path: Path):
    config = tmp_path / "reacher.yaml"
    config.write_text("task: SafetyReacher-v4\n")
    sim(procs, "/t_cfg", "SafetyReacher-v4", 2)
    by_file = learner(procs, "/t_cfg", tmp_path / "file", f"config_file:={config}")
    assert by_file.wait(timeout=180) == 0, by_file.output
    assert "on SafetyReacher-v4 with 2 envs" in by_file.output
    by_sims = learner(procs, "/t_cfg", tmp_path / "sims")  # no task given anywhere
    assert by_sims.wait(timeout=180) == 0, by_sims.output
    assert "on SafetyReacher-v4 with 2 envs" in by_sims.output
    # The Reacher preset (cost limit 40) applies, not the default task's.
    assert '"cost_limit": 40' in (tmp_path / "sims" / "config.json").read_text().replace(
        "40.0", "40")


def test_a_real_conflict_with_the_sims_is_refused_naming_the_setting(procs, tmp_path: Path):
    sim(procs, "/t_conflict", "SafetyReacher-v4", 2)
    node = learner(procs, "/t_conflict", tmp_path, "task:=SafetyHopperVelocity-v1")
    assert node.wait(timeout=120) == 2, node.output
    assert "the sims run task='SafetyReacher-v4'" in node.output
    assert "Traceback" not in node.output
    node = learner(procs, "/t_conflict", tmp_path / "n", "num_envs:=6")
    assert node.wait(timeout=120) == 2, node.output
    assert "num_envs=6" in node.output and "num_envs=2" in node.output


def test_a_bad_setting_fails_before_waiting_for_any_sim(procs, tmp_path: Path) -> None:
    node = learner(procs, "/t_nosim_bad", tmp_path, "gamma:=7.0", "connect_timeout:=60.0")
    assert node.wait(timeout=30) == 2, node.output  # well before the 60 s connect timeout
    assert "gamma" in node.output and "Traceback" not in node.output
