"""A sweep on a Ray cluster of two hosts, one of which is lost mid-trial.

The hosts are two network namespaces joined by a veth pair (tests/test_multi_host.py): a
Ray head in one, a Ray worker node in the other, each with one CPU and a temp dir of its
own, so that Ray sees two machines that share only the network and the sweep folder (the
file system, as NFS would give real hosts). The sweep runs from the head's side with
``--address``; once a trial on the worker node has finished two updates, every process of
that namespace is killed (the node is gone, its training too). Every trial must still
finish, the lost one from its checkpoint on the head, and equal the same run in-process.
"""

from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from test_multi_host import (
    Hosts,
    hosts,  # noqa: F401 (the fixture: pytest finds it by its name)
    kill_namespace,
)

pytestmark = pytest.mark.slow

RAY = str(Path(sys.executable).parent / "ray")
ESPO = [sys.executable, "-m", "espo_ros.cli"]
SEEDS, EPOCHS = (0, 1, 2, 3), 5
GRID = ["--tasks", "SafetyHopperVelocity-v1", "--algos", "pcrpo", "--seeds",
        *map(str, SEEDS), "--epochs", str(EPOCHS), "--steps-per-epoch", "400",
        "--num-envs", "2"]
# A test cluster inside private namespaces: no token (Ray 2.60 makes one per cluster by
# default), and a lost node noticed within seconds rather than Ray's default half minute.
RAY_ENV = ["RAY_AUTH_MODE=disabled", "RAY_health_check_period_ms=1000",
           "RAY_health_check_failure_threshold=3"]


def in_ns(ns: str, *cmd: str) -> list[str]:
    return ["ip", "netns", "exec", ns, "env", *RAY_ENV, *cmd]


def nodes_alive(ns: str, address: str) -> int:
    shown = subprocess.run(in_ns(ns, RAY, "status", "--address", address),
                           capture_output=True, text=True, timeout=60)
    if shown.returncode != 0 or "Active:" not in shown.stdout:
        return 0
    active = shown.stdout.split("Active:", 1)[1].split("Pending:", 1)[0]
    return active.count(" node_")


def wait_for_nodes(ns: str, address: str, n: int, procs: list[subprocess.Popen]) -> None:
    deadline = time.monotonic() + 180
    while nodes_alive(ns, address) < n:
        assert all(p.poll() is None for p in procs), "a `ray start` ended"
        assert time.monotonic() < deadline, f"no {n} Ray nodes within 180 s"
        time.sleep(1)


def progress(run_dir: Path) -> list[dict[str, str]]:
    try:
        with (run_dir / "progress.csv").open(newline="") as f:
            return [{k: v for k, v in r.items() if not k.startswith("Time/")}
                    for r in csv.DictReader(f)]
    except OSError:
        return []


def training_in(ns: str, runs: Path) -> Path | None:
    """The run folder of an ``espo train`` running in namespace ``ns``, if any."""
    inode = os.stat(f"/run/netns/{ns}").st_ino
    for proc in Path("/proc").iterdir():
        try:
            args = (proc / "cmdline").read_bytes().split(b"\0")
            if os.stat(proc / "ns" / "net").st_ino != inode or b"espo_ros.cli" not in args:
                continue
        except (OSError, ValueError):
            continue
        for arg in args:
            if arg.startswith(str(runs).encode() + b"/"):
                return Path(arg.decode())
    return None


@pytest.mark.timeout(900)  # two `ray start`, a sweep of 4 trials and a retry, 4 twins
def test_a_sweep_on_two_ray_nodes_finishes_every_trial_when_one_node_is_lost(
        hosts: Hosts, tmp_path):  # noqa: F811 (hosts: the fixture imported above)
    head_ns, worker_ns = hosts.learner_ns, hosts.sim_ns
    address = f"{hosts.learner_addr}:6379"
    # Ray's unix sockets live in its temp dir: keep the paths short (108 bytes at most).
    temps = [tempfile.mkdtemp(prefix="ray", dir="/tmp") for _ in range(2)]
    started: list[subprocess.Popen] = []
    try:
        started.append(subprocess.Popen(
            in_ns(head_ns, RAY, "start", "--head", "--node-ip-address", hosts.learner_addr,
                  "--port", "6379", "--num-cpus", "1", "--include-dashboard=false",
                  "--disable-usage-stats", "--temp-dir", temps[0], "--block"),
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        wait_for_nodes(head_ns, address, 1, started)
        started.append(subprocess.Popen(
            in_ns(worker_ns, RAY, "start", "--address", address, "--node-ip-address",
                  hosts.sim_addr, "--num-cpus", "1", "--disable-usage-stats",
                  "--temp-dir", temps[1], "--block"),
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        wait_for_nodes(head_ns, address, 2, started)

        out = tmp_path / "sweep"
        sweep = subprocess.Popen(in_ns(head_ns, *ESPO, "sweep", *GRID, "--out", str(out),
                                       "--address", address),
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        started.append(sweep)
        deadline, lost = time.monotonic() + 300, None
        while lost is None:
            run_dir = training_in(worker_ns, out / "runs")
            if run_dir is not None and len(progress(run_dir)) >= 2:
                lost = run_dir
                kill_namespace(worker_ns)  # the worker node, its raylet and its training
            assert sweep.poll() is None, "the sweep ended before the worker node was lost"
            assert time.monotonic() < deadline, "no trial on the worker node in 300 s"
            time.sleep(0.1)
        output, _ = sweep.communicate(timeout=600)
    finally:
        for proc in started:
            if proc.poll() is None:
                proc.kill()
        kill_namespace(head_ns)
        for temp in temps:
            shutil.rmtree(temp, ignore_errors=True)
    assert sweep.returncode == 0, output
    assert f"{len(SEEDS)} of {len(SEEDS)} trials finished" in output, output
    assert "--resume" in (out / "runs" / f"{lost.name}.log").read_text()  # went on elsewhere

    for seed in SEEDS:
        name = f"SafetyHopperVelocity-v1-pcrpo-s{seed}-e2"
        twin = tmp_path / f"twin{seed}"
        done = subprocess.run([*ESPO, "train", "--inprocess", "--task",
                               "SafetyHopperVelocity-v1", "--algo", "pcrpo", "--seed",
                               str(seed), "--epochs", str(EPOCHS), "--steps-per-epoch", "400",
                               "--num-envs", "2", "--set", "checkpoint_every=1",
                               "--no-record", "--out", str(twin)],
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        assert progress(out / "runs" / name) == progress(twin), name
        assert len(progress(twin)) == EPOCHS
