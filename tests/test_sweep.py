"""``espo sweep``: the grid it builds, and trials that Ray Tune finishes even when their
training or their Ray worker is killed, equal to runs that never stopped."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from espo_ros.config_files import ConfigError
from espo_ros.record.campaign.grid import run_name
from espo_ros.record.run_parts import load_run_parts
from espo_ros.sweep.spec import spec_from_mapping
from espo_ros.sweep.status import sweep_status

ESPO = [sys.executable, "-m", "espo_ros.cli"]
GRID = {"tasks": ["SafetyHopperVelocity-v1"], "algos": ["espo", "pcpo"], "seeds": [0, 1],
        "epochs": 8, "steps_per_epoch": 400, "num_envs": {"SafetyHopperVelocity-v1": 2}}


def test_the_grid_is_tasks_by_algorithms_by_variants_by_seeds_with_the_campaigns_names():
    spec = spec_from_mapping({**GRID, "settings": ["gamma=0.98", "checkpoint_every=1"],
                              "task_settings": {"SafetyHopperVelocity-v1": ["cost_limit=20"]},
                              "variants": {"paper": {"settings": ["pcpo_step=paper"],
                                                     "algos": ["pcpo"]},
                                           "omnisafe": {"settings": ["pcpo_step=omnisafe"]}}},
                             "test")
    names = [t.name for t in spec.trials()]
    assert names == ["SafetyHopperVelocity-v1-espo-s0-e2-omnisafe",
                     "SafetyHopperVelocity-v1-espo-s1-e2-omnisafe",
                     "SafetyHopperVelocity-v1-pcpo-s0-e2-paper",
                     "SafetyHopperVelocity-v1-pcpo-s1-e2-paper",
                     "SafetyHopperVelocity-v1-pcpo-s0-e2-omnisafe",
                     "SafetyHopperVelocity-v1-pcpo-s1-e2-omnisafe"]
    paper = spec.trials()[2]
    # Every trial checkpoints each update; then the sweep's, the task's, the variant's.
    assert paper.settings == ("checkpoint_every=1", "gamma=0.98", "cost_limit=20",
                              "pcpo_step=paper")
    assert run_name("SafetyReacher-v4", "espo", 3, 8) == "SafetyReacher-v4-espo-s3"
    resolved = spec.resolved()
    assert [t["name"] for t in resolved["trials"]] == names
    assert resolved["trials"][2]["variant"] == "paper"


@pytest.mark.parametrize("change, message", [
    ({"algos": ["espo", "sac"]}, "algos: unknown sac"),
    ({"settings": ["h_plus=high"]}, "trial SafetyHopperVelocity-v1-espo-s0-e2: setting h_plus"),
    ({"seeds": [-1]}, "seeds must be a list of integers >= 0"),
    ({"epochs": 0}, "epochs must be an integer >= 1"),
    ({"transport": "zenoh"}, "transport must be one of inprocess, ros"),
    ({"budget": 5}, "unknown sweep key(s) budget"),
    ({"variants": {"x": {"settings": ["gamma=0.9"], "algos": ["cup"]}}}, "variant x algos"),
])
def test_a_bad_sweep_is_refused_in_one_line_before_any_trial_starts(change, message):
    with pytest.raises(ConfigError, match=None) as err:
        spec_from_mapping({**GRID, **change}, "grid.yaml")
    assert message in str(err.value) and "\n" not in str(err.value)


def _progress(run_dir: Path) -> list[dict[str, str]]:
    with (run_dir / "progress.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def _metrics(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if not k.startswith("Time/")} for r in rows]


def _training_pid(run_dir: Path) -> int | None:
    """The pid of the ``espo train`` writing ``run_dir`` (a trial's child process)."""
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            args = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"espo_ros.cli" in args and b"train" in args and str(run_dir).encode() in args:
            return int(proc.name)
    return None


def _parent(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


def _wait_for_updates(run_dir: Path, n: int, sweep: subprocess.Popen, deadline: float) -> int:
    while True:
        pid = _training_pid(run_dir)
        if pid and (run_dir / "progress.csv").exists() and len(_progress(run_dir)) >= n:
            return pid
        assert sweep.poll() is None, "the sweep ended before the kill"
        assert time.monotonic() < deadline, f"{run_dir.name}: no {n} updates in time"
        time.sleep(0.1)


@pytest.mark.slow  # a Ray instance, two trials trained twice, two twins
@pytest.mark.timeout(900)
def test_trials_killed_mid_run_are_retried_from_their_checkpoints_by_ray(tmp_path):
    out = tmp_path / "sweep"
    grid = ["--tasks", "SafetyHopperVelocity-v1", "--algos", "pcrpo", "--seeds", "0", "1",
            "--epochs", "8", "--steps-per-epoch", "400", "--num-envs", "2"]
    sweep = subprocess.Popen([*ESPO, "sweep", *grid, "--out", str(out), "--jobs", "2"],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             start_new_session=True)
    killed_training, killed_worker = (out / "runs" / f"SafetyHopperVelocity-v1-pcrpo-s{s}-e2"
                                      for s in (0, 1))
    try:
        deadline = time.monotonic() + 400
        # kill -9 of a trial's training, and of the Ray worker that runs another trial
        os.kill(_wait_for_updates(killed_training, 2, sweep, deadline), signal.SIGKILL)
        worker = _parent(_wait_for_updates(killed_worker, 3, sweep, deadline))
        os.kill(worker, signal.SIGKILL)
        output, _ = sweep.communicate(timeout=500)
    finally:
        if sweep.poll() is None:
            os.killpg(sweep.pid, signal.SIGKILL)
    assert sweep.returncode == 0, output
    assert "espo sweep: 2 of 2 trials finished" in output, output

    for run_dir, seed in ((killed_training, 0), (killed_worker, 1)):
        twin = tmp_path / f"twin{seed}"
        done = subprocess.run([*ESPO, "train", "--inprocess", "--task",
                               "SafetyHopperVelocity-v1", "--algo", "pcrpo", "--seed",
                               str(seed), "--epochs", "8", "--steps-per-epoch", "400",
                               "--num-envs", "2", "--set", "checkpoint_every=1", "--out",
                               str(twin)], capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        assert _metrics(_progress(run_dir)) == _metrics(_progress(twin)), run_dir.name
        run, finished = load_run_parts(run_dir)
        reference, _ = load_run_parts(twin)
        assert len(finished) >= 2 and finished[-1], run_dir.name  # resumed into a new part
        assert _metrics(run.rows) == _metrics(reference.rows) and len(run.rows) == 8
    # The worker's training was stopped with it (SIGTERM), not left running: its part
    # ends where the next begins (a training that outlived its worker would hold the lock
    # to the end, so the retry would find the run finished and add no part).

    assert [s.state for s in sweep_status(out)] == ["finished", "finished"]
    logs = {p: p.read_text() for p in (out / "runs").glob("*.log")}
    again = subprocess.run([*ESPO, "sweep", "--resume", str(out)], capture_output=True,
                           text=True, timeout=300)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "2 of 2 trials finished" in again.stdout
    assert {p: p.read_text() for p in logs} == logs  # no trial was trained again


def test_espo_train_and_a_refused_sweep_never_load_ray(tmp_path):
    code = ("import sys\nfrom espo_ros.cli import main\n"
            f"rc = main(['train', '--inprocess', '--task', 'SafetyHopperVelocity-v1', "
            f"'--epochs', '1', '--steps-per-epoch', '200', '--num-envs', '1', '--out', "
            f"{str(tmp_path / 'run')!r}])\n"
            "bad = main(['sweep', '--tasks', 'SafetyHopperVelocity-v1', '--algos', 'espo', "
            "'--epochs', '0', '--steps-per-epoch', '200', '--out', 'x'])\n"
            "print(rc, bad, sorted(m for m in sys.modules if m.split('.')[0] == 'ray'))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)
    assert done.stdout.split("\n")[-2] == "0 2 []", done.stdout + done.stderr


@pytest.mark.ros
@pytest.mark.slow  # a Ray instance and a training over ROS 2 (sim, learner, recorder)
def test_a_trial_over_ros_is_the_in_process_run(tmp_path):
    grid = ["--tasks", "SafetyHopperVelocity-v1", "--algos", "espo", "--seeds", "0",
            "--epochs", "2", "--steps-per-epoch", "400", "--num-envs", "2"]
    done = subprocess.run([*ESPO, "sweep", "--ros", *grid, "--out", str(tmp_path / "sweep")],
                          capture_output=True, text=True, timeout=280)
    assert done.returncode == 0, done.stdout + done.stderr
    twin = subprocess.run([*ESPO, "train", "--inprocess", "--task", "SafetyHopperVelocity-v1",
                           "--epochs", "2", "--steps-per-epoch", "400", "--num-envs", "2",
                           "--set", "checkpoint_every=1", "--no-record",
                           "--out", str(tmp_path / "twin")],
                          capture_output=True, text=True, timeout=120)
    assert twin.returncode == 0, twin.stderr
    run_dir = tmp_path / "sweep" / "runs" / "SafetyHopperVelocity-v1-espo-s0-e2"
    assert "--inprocess" not in (run_dir.parent / f"{run_dir.name}.log").read_text()
    assert _metrics(_progress(run_dir)) == _metrics(_progress(tmp_path / "twin"))


def test_status_calls_a_trial_stopped_when_tune_saved_it_running_but_nothing_trains(tmp_path):
    import json

    from espo_ros.run.run_lock import lock_run_folder
    from espo_ros.sweep.spec import write_resolved
    from espo_ros.sweep.status import held_here

    spec = spec_from_mapping({**GRID, "algos": ["espo"], "seeds": [0]}, "test")
    write_resolved(spec, tmp_path)
    (name,) = [t.name for t in spec.trials()]
    run_dir = tmp_path / "runs" / name
    run_dir.mkdir(parents=True)
    trial = json.dumps({"status": "RUNNING", "config": {"trial": {"name": name}}})
    (tmp_path / "tune").mkdir()
    (tmp_path / "tune" / "experiment_state-1.json").write_text(
        json.dumps({"trial_data": [[trial, "{}"]]}))
    lock = lock_run_folder(run_dir)  # a training holds the folder
    try:
        assert held_here(run_dir / "run.lock") is True
        assert [s.state for s in sweep_status(tmp_path)] == ["running"]
    finally:
        os.close(lock)
    assert held_here(run_dir / "run.lock") is False
    assert [s.state for s in sweep_status(tmp_path)] == ["stopped"]  # the sweep was stopped
