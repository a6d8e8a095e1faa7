"""Run info on learner/run_info and in the record; a loss report of the run's own session.

The ROS test runs sim, learner and two recorders by hand (no metadata file, as `ros2 run`
does) in namespace /other_ns, with a rogue in this test process that sends a command with
step index 1e12 and floods both step topics with messages of other sessions.
"""

from __future__ import annotations

import json
import secrets
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import Stranger, decoded, first_of_each_step, node_executable

from espo_ros.protocol import write_key_file
from espo_ros.record.loss_report import GapTracker, parse_report_line, report_line
from espo_ros.record.metadata import metadata_of_run_info
from espo_ros.record.reader import inspect

NS = "/other_ns"
ROGUE_INDEX = 10**12
TOPICS = ["sim/spec", "sim/transitions", "learner/command", "learner/stats",
          "learner/policy", "learner/run_info"]


def test_a_foreign_index_is_one_foreign_message_not_a_gap() -> None:
    gaps = GapTracker()
    run, rogue = 0x1234, 0x9999
    for i in range(5):
        gaps.count("cmd")
        gaps.sequence("cmd", i, run)
    gaps.count("cmd")
    gaps.sequence("cmd", ROGUE_INDEX, rogue)  # another session's index 1e12
    gaps.count("cmd")
    gaps.sequence("cmd", 3, 0)  # session 0 on a run that has a session: foreign
    gaps.count("cmd")
    gaps.reject("cmd")  # a bad MAC
    counts = parse_report_line(gaps.report({"cmd": 8}, run)["cmd"])
    assert counts == {"received": 8, "written": 8, "missing_in_sequence": 0, "foreign": 3}
    # The run's session is the busiest one when no run info named it.
    assert gaps.report({"cmd": 8}) == gaps.report({"cmd": 8}, run)
    # Within the run's session a gap is a gap; without session (UpdateStats) too.
    gaps.sequence("cmd", 7, run)
    gaps.sequence("stats", 0)
    gaps.sequence("stats", 2)
    report = gaps.report({"cmd": 8, "stats": 2}, run)
    assert parse_report_line(report["cmd"])["missing_in_sequence"] == 2
    assert parse_report_line(report["stats"])["missing_in_sequence"] == 1


def test_invented_sessions_are_counted_not_kept() -> None:
    gaps = GapTracker(max_sessions=4)
    for session in range(1, 1001):
        gaps.count("t")
        gaps.sequence("t", session, session)
    assert len(gaps.sessions["t"]) == 4
    assert parse_report_line(gaps.report({"t": 1000}, 1)["t"])["foreign"] == 999


def test_report_lines_and_run_info_metadata_are_checked() -> None:
    assert parse_report_line("received=1 written=1 missing_in_sequence=0") == {
        "received": 1, "written": 1, "missing_in_sequence": 0, "foreign": 0}  # old records
    assert parse_report_line(report_line(3, 2, 1, 5))["foreign"] == 5
    for bad in ("received=x", "written=1 missing_in_sequence=0", "nonsense"):
        with pytest.raises(ValueError):
            parse_report_line(bad)
    meta = metadata_of_run_info('{"task": "T", "seed": 3}', 0xAB, "/ns/learner_node")
    assert meta == {"task": "T", "seed": "3", "session_id": "00000000000000ab",
                    "learner_id": "/ns/learner_node"}
    for bad in ("[1, 2]", "{not json"):
        with pytest.raises(ValueError, match="metadata_json"):
            metadata_of_run_info(bad, 1, "x")


def test_espo_train_reads_foreign_messages_as_not_lost(tmp_path: Path) -> None:
    from espo_ros.contract import RECORDING_REPORT
    from espo_ros.record.writer import RunRecorder
    from espo_ros.run.launcher import recording_outcome

    def record(name: str, line: str) -> Path:
        with RunRecorder(tmp_path / name, metadata={RECORDING_REPORT: {
                "/espo/sim/transitions": line}}):
            pass
        return tmp_path / name

    intact, line = recording_outcome(record("f.mcap", report_line(12, 12, 0, 2)))
    assert intact and "nothing lost (2 foreign messages" in line
    intact, line = recording_outcome(record("m.mcap", report_line(12, 12, 1, 2)))
    assert not intact and "LOST MESSAGES" in line
    assert not recording_outcome(record("x.mcap", "received=12 written=12"))[0]


class Rogue(Stranger):
    """Learns the run's session from its signed commands, then sends one forged command
    with the run's session and step index 1e12, and floods both step topics with messages
    of other sessions (random ones, one fixed, and session 0) until stopped."""

    def __init__(self, node):
        from espo_msgs.msg import CommandBatch, StepBatch

        from espo_ros.ros.qos import STEP_QOS

        super().__init__(node, NS)
        self.command_pub = node.create_publisher(CommandBatch, f"{NS}/learner/command",
                                                 STEP_QOS)
        self.step_pub = node.create_publisher(StepBatch, f"{NS}/sim/transitions", STEP_QOS)

    def flood(self) -> None:
        from espo_msgs.msg import CommandBatch, StepBatch

        while not self.session and not self.stop.is_set():
            time.sleep(0.01)
        self.command_pub.publish(CommandBatch(
            session_id=self.session, step_index=ROGUE_INDEX, num_envs=4, act_dim=3,
            actions=[0.0] * 12, mac=list(secrets.token_bytes(32))))
        self.sent += 1
        fixed = secrets.randbits(63) + 1
        while not self.stop.is_set() and self.sent < 3000:
            for session in (secrets.randbits(63) + 1, fixed, 0):
                index = secrets.choice([0, 7, ROGUE_INDEX, secrets.randbits(40)])
                self.command_pub.publish(CommandBatch(
                    session_id=session, step_index=index, num_envs=4, act_dim=3,
                    actions=[1.0] * 12))
                self.step_pub.publish(StepBatch(
                    session_id=session, sim_id=f"{NS}/sim_node", step_index=index,
                    num_envs=4, obs_dim=11, observations=[0.0] * 44, rewards=[9.0] * 4,
                    costs=[0.0] * 4, terminated=[False] * 4, truncated=[False] * 4))
                self.sent += 2
            time.sleep(0.003)


def recorder(procs, out: Path, *extra: str):
    rec = procs([node_executable("recorder_node"), "--ros-args", "-r", f"__ns:={NS}",
                 "-p", f"output:={out}", "-p", "flush_period:=0.2", *extra])
    rec.wait_for("recording", timeout=60)
    return rec


def report_counts(path: Path) -> dict[str, dict[str, int]]:
    report = inspect(path).metadata["espo_recording"]
    return {topic: parse_report_line(line) for topic, line in report.items()}


@pytest.mark.ros
def test_run_info_and_a_session_scoped_loss_report_in_another_namespace(
        procs, ros_node, tmp_path: Path) -> None:
    from espo_msgs.msg import RunInfo

    from espo_ros.ros.qos import LATCHED_QOS

    key = write_key_file(tmp_path / "run.key")
    keyed, plain = tmp_path / "keyed.mcap", tmp_path / "plain.mcap"
    rec_keyed = recorder(procs, keyed, "-p", f"key_file:={key}")
    rec_plain = recorder(procs, plain)
    with Rogue(ros_node) as rogue:
        procs([node_executable("sim_node"), "--ros-args", "-r", f"__ns:={NS}",
               "-p", "num_envs:=4", "-p", f"key_file:={key}"])
        learner = procs([node_executable("learner_node"), "--ros-args", "-r", f"__ns:={NS}",
                         "-p", f"run_dir:={tmp_path / 'run'}", "-p", f"key_file:={key}",
                         "-p", "steps_per_epoch:=800", "-p", "critic_iters:=1",
                         "-p", "epochs:=4", "-p", "wait_for_recorder:=true"])
        learner.wait_for("epoch    1/4", timeout=240)
        # A late joiner still gets the run info (latched), with the run's session.
        got: list = []
        ros_node.create_subscription(RunInfo, f"{NS}/learner/run_info", got.append,
                                     LATCHED_QOS)
        deadline = time.monotonic() + 20
        while not got and time.monotonic() < deadline:
            time.sleep(0.05)
        assert learner.wait(timeout=300) == 0, learner.output
    assert got, "no run info for a late subscriber"
    assert rogue.sent > 1000 and rogue.session, rogue.sent
    # The progress lines went through the learner's ROS logger.
    assert any("[INFO]" in line and "learner_node]: epoch    4/4" in line
               for line in learner.lines), learner.output
    info = got[-1]
    assert info.session_id == rogue.session and info.authenticated and len(info.mac) == 32
    assert info.learner_id == f"{NS}/learner_node"
    meta = json.loads(info.metadata_json)
    settings = json.loads(meta["config"])
    assert meta["task"] == settings["task"] == "SafetyHopperVelocity-v1"
    assert settings["epochs"] == 4 and settings["num_envs"] == 4
    versions = json.loads(meta["versions"])
    assert {"espo_ros", "torch", "mujoco", "gymnasium"} <= versions.keys()
    assert meta["git_commit"]
    for rec in (rec_keyed, rec_plain):
        rec.stop()
        assert rec.popen.returncode == 0, rec.output

    # Both records hold every topic of the namespace, and the run's metadata.
    for path in (keyed, plain):
        summary = inspect(path)
        assert summary.complete
        assert {f"{NS}/{t}" for t in TOPICS} <= set(summary.topics), summary.topics
        run = summary.metadata["espo_run"]
        assert run["task"] == "SafetyHopperVelocity-v1" and run["transport"] == "ros"
        assert run["session_id"] == f"{rogue.session:016x}"
        shown = subprocess.run([sys.executable, "-m", "espo_ros.cli", "info", str(path)],
                               capture_output=True, text=True, timeout=60)
        assert shown.returncode == 0, shown.stderr
        assert "unknown-task" not in shown.stdout and "SafetyHopperVelocity-v1" in shown.stdout
    topics = decoded(keyed)
    assert [m.session_id for m in topics[f"{NS}/learner/run_info"]] == [rogue.session]
    stats = topics[f"{NS}/learner/stats"]
    assert [s.epoch for s in stats] == [0, 1, 2, 3]
    assert all(s.header.stamp.sec > 0 for s in stats)  # UpdateStats are stamped
    steps = first_of_each_step([s for s in topics[f"{NS}/sim/transitions"]
                                if s.session_id == rogue.session])
    assert len(steps) == stats[-1].total_env_steps // 4

    # With the run key every forged message is foreign; nothing of the run is missing.
    counts = report_counts(keyed)
    for topic in ("sim/transitions", "learner/command"):
        c = counts[f"{NS}/{topic}"]
        assert c["missing_in_sequence"] == 0 and c["written"] == c["received"], c
        assert c["foreign"] >= 900, c
    assert counts[f"{NS}/learner/command"]["received"] - \
        counts[f"{NS}/learner/command"]["foreign"] >= len(steps)
    # Without the key, other sessions' messages (1e12 included) are still only foreign;
    # the one forged command that copied the run's session id is taken as the run's,
    # which is why espo train gives its recorder the key.
    counts = report_counts(plain)
    assert counts[f"{NS}/sim/transitions"]["missing_in_sequence"] == 0
    assert counts[f"{NS}/sim/transitions"]["foreign"] >= 900
    assert counts[f"{NS}/learner/command"]["missing_in_sequence"] >= ROGUE_INDEX - 10**6


@pytest.mark.ros
def test_sim_idle_timeout_fires_with_use_sim_time(procs) -> None:
    """With use_sim_time and no /clock the ROS clock stands still; the idle timeout runs on
    the steady clock, so an abandoned sim still ends (exit 4)."""
    sim = procs([node_executable("sim_node"), "--ros-args", "-r", "__ns:=/t_simtime",
                 "-p", "num_envs:=1", "-p", "use_sim_time:=true", "-p", "idle_timeout:=1.0",
                 "-p", "publish_clock:=false"])
    assert sim.wait(timeout=60) == 4, sim.output
    assert "no command for" in sim.output
