"""sim_node and learner_node as real processes over real DDS (this session's own domain)."""

from __future__ import annotations

import csv
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import call_service, node_executable

pytestmark = pytest.mark.ros  # every test starts nodes or talks over DDS

SMALL = ["-p", "steps_per_epoch:=800", "-p", "critic_iters:=2"]


def sim_cmd(ns: str, num_envs: int = 4, *extra: str) -> list[str]:
    return [node_executable("sim_node"), "--ros-args", "-r", f"__ns:={ns}",
            "-p", "task:=SafetyHopperVelocity-v1", "-p", f"num_envs:={num_envs}", *extra]


def learner_cmd(ns: str, run_dir: Path, num_envs: int = 4, epochs: int = 2,
                *extra: str) -> list[str]:
    return [node_executable("learner_node"), "--ros-args", "-r", f"__ns:={ns}",
            "-p", "task:=SafetyHopperVelocity-v1", "-p", f"num_envs:={num_envs}",
            "-p", f"epochs:={epochs}", "-p", f"run_dir:={run_dir}", *SMALL, *extra]


def read_progress(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if not k.startswith("Time/")}
                for row in csv.DictReader(f)]


def test_installed_layout_is_what_ros2_run_executes() -> None:
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    assert Path(get_package_prefix("espo_ros")) == Path(sys.prefix)
    share = Path(get_package_share_directory("espo_ros"))
    assert (share / "package.xml").exists()
    for exe in ("sim_node", "learner_node", "recorder_node"):
        path = Path(get_package_prefix("espo_ros")) / "lib" / "espo_ros" / exe
        assert os.access(path, os.X_OK), path
    done = subprocess.run([node_executable("sim_node"), "--help"], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0 and "num_envs" in done.stdout


def test_nodes_train_with_one_stats_message_per_update(procs, ros_node, tmp_path) -> None:
    from espo_msgs.msg import UpdateStats

    from espo_ros.ros.qos import STATS_QOS

    received: list[UpdateStats] = []
    ros_node.create_subscription(UpdateStats, "/t_stats/learner/stats", received.append,
                                 STATS_QOS)
    # Every update in the soft region (b = 0, h+ = inf): conflict alone sets the count.
    learner = procs(learner_cmd("/t_stats", tmp_path, 8, 5, "-p", "cost_limit:=0.0",
                                "-p", "h_plus:=.inf", "-p", "h_minus:=0.0",
                                "-p", "zeta_plus:=0.5"))
    # The learner waits for its sim; start that only once our subscription has matched the
    # learner's stats publisher, so no update is published before we listen.
    deadline = time.monotonic() + 60
    while ros_node.count_publishers("/t_stats/learner/stats") == 0:
        assert time.monotonic() < deadline, learner.output
        time.sleep(0.05)
    time.sleep(0.5)
    procs(sim_cmd("/t_stats", 8))
    assert learner.wait(timeout=180) == 0, learner.output
    deadline = time.monotonic() + 10
    while len(received) < 5 and time.monotonic() < deadline:
        time.sleep(0.1)
    assert [m.epoch for m in received] == [0, 1, 2, 3, 4]
    for msg in received:
        assert msg.mode == "soft"
        values = dict(zip(msg.keys, msg.values))
        # The conflict seen at the decision sets the count (the cosine after a top-up, on all
        # samples, may have another sign).
        conflict = values["ESPO/ConflictAtDecision"] == 1.0
        assert msg.samples_used == (1200 if conflict else 480), (msg.samples_used, conflict)
        assert msg.topped_up == conflict
        assert values["ESPO/SamplesUsed"] == msg.samples_used
    assert len(read_progress(tmp_path / "progress.csv")) == 5


def espo_train_cmd(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "espo_ros.cli", "train", "--no-record", "--epochs", "3",
            "--steps-per-epoch", "800", "--num-envs", "4", "--set", "critic_iters=2",
            "--out", str(out), *extra]


def run_side_by_side(commands: dict[str, list[str]]) -> dict[str, tuple[str, str]]:
    """Runs the commands at once and waits for all (300 s); each must exit 0. Returns
    each one's (stdout, stderr)."""
    runs = {name: subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                   text=True) for name, cmd in commands.items()}
    try:
        outputs = {name: run.communicate(timeout=300) for name, run in runs.items()}
    finally:
        for run in runs.values():
            run.kill()
    for name, run in runs.items():
        assert run.returncode == 0, (name, *outputs[name])
    return outputs


# G = 2 over two sims gives each sim one whole env group; G = 4 gives each two
# (tests/test_env_groups.py: the groups in-process). G = 1 over one and two sims:
# tests/test_multi_objective_ros.py, which also compares the records.
@pytest.mark.parametrize("groups", [2, 4])
def test_ros_mode_equals_inprocess_with_one_and_two_sims(tmp_path: Path, groups: int) -> None:
    # The three runs at once (`espo train` picks a free domain for each ROS run): the
    # metrics cannot depend on timing, and the suite waits for one run, not three.
    outputs = run_side_by_side({
        name: espo_train_cmd(tmp_path / name, "--groups", str(groups), *extra)
        for name, extra in (("ros1", ("--sim-nodes", "1")), ("ros2", ("--sim-nodes", "2")),
                            ("local", ("--inprocess",)))})
    for name in outputs:
        assert f"env groups: {groups}, " in outputs[name][0], outputs[name][0]
    local = read_progress(tmp_path / "local" / "progress.csv")
    for name in ("ros1", "ros2"):
        assert "epoch    3/3" in outputs[name][0]
        # Lockstep and seeded envs make the transport exact: identical metrics, bit for bit.
        assert read_progress(tmp_path / name / "progress.csv") == local, name


def call_reset(node, ns: str, seed: int, session: int):
    from espo_msgs.srv import Reset

    client = node.create_client(Reset, f"{ns}/sim/reset")
    return call_service(client, Reset.Request(seed=seed, session_id=session,
                                              learner_id="/test/probe"), 20, "reset",
                        resend_after=1.0)


def test_bad_commands_are_rejected_and_sim_keeps_serving(procs, ros_node, tmp_path) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from espo_msgs.msg import CommandBatch

    from espo_ros.ros.qos import STEP_QOS

    diagnostics: list[str] = []
    lock = threading.Lock()

    def on_diag(msg: DiagnosticArray) -> None:
        with lock:
            diagnostics.extend(s.message for s in msg.status if "/t_bad/" in s.name)

    ros_node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    pub = ros_node.create_publisher(CommandBatch, "/t_bad/learner/command", STEP_QOS)
    # A lease long enough for the checks below, a reset sent again among them included
    # (2 s once lapsed before the probe's takeover attempt on a loaded machine).
    sim = procs(sim_cmd("/t_bad", 4, "-p", "lease_timeout:=6.0"))
    sim.wait_for("ready", timeout=60)
    bad_seed = call_reset(ros_node, "/t_bad", -1, 5)
    assert not bad_seed.success and "seed -1 is invalid: expected 0 <= seed" in bad_seed.message
    assert call_reset(ros_node, "/t_bad", 0, 5).success  # opens session 5
    deadline = time.monotonic() + 20
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    act_dim = 3  # Hopper
    bad = [
        CommandBatch(session_id=5, step_index=7, num_envs=4, act_dim=act_dim,
                     actions=[0.0] * 12),
        CommandBatch(session_id=5, step_index=0, num_envs=4, act_dim=act_dim,
                     actions=[0.0] * 5),
        CommandBatch(session_id=5, step_index=0, num_envs=4, act_dim=act_dim,
                     actions=[0.0] * 11 + [math.nan]),
        CommandBatch(session_id=6, step_index=0, num_envs=4, act_dim=act_dim,
                     actions=[0.0] * 12),
    ]
    for msg in bad:
        pub.publish(msg)
    def distinct() -> list[str]:
        # A reset answered after resend_after is asked again (call_reset) and refused again
        # with the same message: the same refusal twice in a row counts once.
        with lock:
            return [m for i, m in enumerate(diagnostics) if i == 0 or m != diagnostics[i - 1]]

    deadline = time.monotonic() + 20
    while len(distinct()) < 5 and time.monotonic() < deadline:
        time.sleep(0.05)
    seen = distinct()
    with lock:
        assert len(seen) == 5, diagnostics
        assert "seed -1 is invalid" in seen[0]
        assert "wrong step index 7: expected 0" in seen[1]
        assert "wrong length 5" in seen[2] and "expected" in seen[2]
        assert "non-finite" in seen[3]
        assert "session 0000000000000006 is not this sim's" in seen[4]
    sim.wait_for("rejected command for step 7", timeout=10)
    # Another learner cannot take the leased sim over ...
    taken = call_reset(ros_node, "/t_bad", 0, 7)
    assert not taken.success and "leased to session 0000000000000005" in taken.message
    # ... but once the lease lapses (6 s without a message), a real learner opens its own
    # session (it asks again while the sim is leased) and trains to the end.
    learner = procs(learner_cmd("/t_bad", tmp_path, 4, 2))
    assert learner.wait(timeout=180) == 0, learner.output
    assert len(read_progress(tmp_path / "progress.csv")) == 2


def test_learner_stops_with_clear_error_when_sim_dies(procs, tmp_path) -> None:
    sim = procs(sim_cmd("/t_kill", 4))
    learner = procs(learner_cmd("/t_kill", tmp_path, 4, 50, "-p", "step_timeout:=3.0"))
    learner.wait_for("epoch    1/50", timeout=120)
    sim.popen.send_signal(signal.SIGKILL)
    assert learner.wait(timeout=60) == 3, learner.output
    assert "stopped answering" in learner.output and "/t_kill" in learner.output
    # The 3 s timeout ended it, not the default 10 s; no wall-clock bound, which a loaded
    # machine's shutdown broke in the twin test (test_session_faults).
    assert "within the step timeout of 3 s" in learner.output, learner.output
    # What was recorded before the failure is kept.
    assert len(read_progress(tmp_path / "progress.csv")) >= 1


def test_learner_without_sim_times_out_naming_the_namespace(procs, tmp_path) -> None:
    learner = procs(learner_cmd("/t_nosim", tmp_path, 4, 1, "-p", "connect_timeout:=2.0"))
    assert learner.wait(timeout=60) == 3
    assert "no EnvSpec" in learner.output and "/t_nosim" in learner.output


def test_learner_rejects_mismatched_num_envs(procs, tmp_path) -> None:
    params = tmp_path / "sim.yaml"  # the sim configured the ROS way: --params-file
    params.write_text("/t_mismatch/sim_node:\n  ros__parameters:\n"
                      "    task: SafetyHopperVelocity-v1\n    num_envs: 4\n")
    procs([node_executable("sim_node"), "--ros-args", "-r", "__ns:=/t_mismatch",
           "--params-file", str(params)])
    learner = procs(learner_cmd("/t_mismatch", tmp_path, 6, 1))
    assert learner.wait(timeout=60) == 2
    assert "num_envs=6" in learner.output


def test_espo_train_passes_ctrl_c_on_and_shuts_down_cleanly(tmp_path: Path) -> None:
    from espo_ros.record.reader import inspect

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "espo_ros.cli", "train", "--epochs", "100",
           "--steps-per-epoch", "800", "--num-envs", "4", "--out", str(out)]
    # A session of its own: SIGINT to the group is what a terminal's Ctrl-C does.
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    seen = []
    deadline = time.monotonic() + 120
    for line in proc.stdout:
        seen.append(line)
        if "epoch    2/100" in line or time.monotonic() > deadline:
            break
    os.killpg(proc.pid, signal.SIGINT)
    rest, _ = proc.communicate(timeout=60)
    output = "".join(seen) + rest
    assert proc.returncode == 130, output
    assert "Traceback" not in output, output
    info = inspect(out / "run_0.mcap")  # inside the run folder, a rosbag2 bag
    assert (out / "metadata.yaml").is_file()  # written as the recorder finished
    assert info.complete  # the recorder finished its file on SIGINT
    assert info.topics["/espo/learner/stats"].message_count >= 2
    assert len(read_progress(out / "progress.csv")) >= 2
    left = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True)
    assert left.stdout.strip() == "", f"processes left running: {left.stdout}"
