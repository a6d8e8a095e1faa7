"""Recorded runs: decodable without rclpy, lossless, replayable, recoverable, self-contained."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from conftest import ANSWERED_AGAIN, decoded, first_of_each_step, node_executable
from mcap.reader import make_reader

from espo_ros.record.loss_report import parse_report_line
from espo_ros.record.reader import inspect, iter_messages

pytestmark = pytest.mark.ros  # ROS-mode runs, replay, a killed recorder

TRAIN = ["--epochs", "3", "--steps-per-epoch", "800", "--num-envs", "4",
         "--set", "critic_iters=2"]


def espo(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "espo_ros.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def recorded_runs(tmp_path_factory) -> dict[str, Path]:
    """One ROS-mode and one in-process run of the same settings, both recorded."""
    base = tmp_path_factory.mktemp("records")
    out = {}
    for mode, extra in (("ros", []), ("inprocess", ["--inprocess"])):
        done = espo("train", *TRAIN, *extra, "--out", str(base / mode))
        assert done.returncode == 0, done.stdout + done.stderr
        out[mode] = base / mode / f"{mode}_0.mcap"  # the run folder is a rosbag2 bag
        assert out[mode].exists(), done.stdout
    return out


def answered_again(run_dir: Path) -> int:
    """The answers a ROS-mode run's sim sent again from its cache (its exit report in the
    run folder's sim0.log; no report: none). An in-process run has no sim log: 0."""
    log = run_dir / "sim0.log"
    if not log.exists():
        return 0
    found = ANSWERED_AGAIN.search(log.read_text())
    return int(found.group(1)) if found else 0


@pytest.mark.parametrize("mode", ["ros", "inprocess"])
def test_every_message_decodes_to_what_was_published_with_zero_loss(recorded_runs, mode):
    path = recorded_runs[mode]
    topics = decoded(path)
    stats = topics["/espo/learner/stats"]
    assert [s.epoch for s in stats] == [0, 1, 2]
    total = stats[-1].total_env_steps
    assert total == sum(s.samples_used for s in stats) == 3 * 480
    steps = first_of_each_step(topics["/espo/sim/transitions"])
    commands = first_of_each_step(topics["/espo/learner/command"])
    # A step sent again is answered again (ROS only): exactly the sim's count of those.
    again = answered_again(path.parent)
    assert len(topics["/espo/sim/transitions"]) - len(steps) == again
    assert len(topics["/espo/learner/command"]) - len(commands) >= again
    if mode == "inprocess":
        assert again == 0 and len(topics["/espo/learner/command"]) == len(commands)
    # Lockstep: one command and one answer per vector step, no gaps, nothing extra.
    assert len(steps) == len(commands) == total // 4
    assert [s.step_index for s in steps] == list(range(len(steps)))
    assert [c.step_index for c in commands] == list(range(len(commands)))
    assert all(len(s.observations) == 4 * 11 and len(s.costs) == 4 for s in steps)
    # The values are those the learner saw: its per-epoch EpRet equals the recomputation
    # from the recorded rewards of the episodes that finished in the epoch.
    progress = (path.parent / "progress.csv").read_text().splitlines()
    assert len(progress) == 4
    assert stats[0].ep_ret == pytest.approx(float(progress[1].split(",")[2]), rel=1e-12)
    assert len(topics["/espo/learner/policy"]) >= 1


def test_ros_and_inprocess_records_hold_the_same_data(recorded_runs):
    ros, local = decoded(recorded_runs["ros"]), decoded(recorded_runs["inprocess"])
    def payload(m) -> tuple:
        if hasattr(m, "observations"):
            return (m.step_index, list(m.observations), list(m.rewards), list(m.costs),
                    list(m.terminated), list(m.final_env_ids), list(m.final_observations))
        return (m.step_index, list(m.actions))

    for topic in ("/espo/sim/transitions", "/espo/learner/command"):
        assert [payload(m) for m in first_of_each_step(ros[topic])] == \
            [payload(m) for m in local[topic]], topic


def test_inprocess_record_has_the_bytes_and_channels_of_a_ros_record(recorded_runs):
    """The in-process record is encoded without ROS (rosbags): it has the bytes Fast DDS
    delivered to the ROS-mode recorder and each channel's schema, QoS and type hash.

    Byte for byte but alignment padding, which CDR leaves unspecified: Fast DDS reuses its
    payload buffers without clearing them, so a ROS record's padding may hold stale bytes
    where ours are zero; everything else, stamps (sim time) included, is identical once the
    ROS record's session fields are taken out (an in-process run has no session)."""
    from espo_msgs.msg import CommandBatch, StepBatch
    from rclpy.serialization import deserialize_message, serialize_message

    def raw(path: Path, topic: str) -> list[bytes]:
        return [data for *_, data in iter_messages(path, [topic])]

    def outside_session(data: bytes, cls: type) -> bytes:
        """A ROS-mode message as an in-process run has it: no session, no MAC, and for a
        command no stamp (the learner stamps its commands with its wall clock)."""
        msg = deserialize_message(data, cls)
        assert msg.session_id != 0 and len(msg.mac) == 32  # espo train signs its session
        msg.session_id, msg.mac = 0, []
        if cls is CommandBatch:
            assert msg.header.stamp.sec > 0
            msg.header.stamp.sec, msg.header.stamp.nanosec = 0, 0
        return serialize_message(msg)

    ros, local = recorded_runs["ros"], recorded_runs["inprocess"]
    for topic, cls in (("/espo/learner/command", CommandBatch),
                       ("/espo/sim/transitions", StepBatch)):
        # A step sent again over ROS is recorded twice, the same bytes: counted once.
        theirs, ours = list(dict.fromkeys(raw(ros, topic))), raw(local, topic)
        assert len(theirs) == len(ours) == 360, topic
        for a, b in zip(theirs, ours):
            a = outside_session(a, cls)[:len(b)]  # rclpy's buffer may have a longer tail
            assert len(a) == len(b) and all(b[i] == 0 for i in range(len(a)) if a[i] != b[i])
    stamps = {mode: [(m.header.stamp.sec, m.header.stamp.nanosec)
                     for m in first_of_each_step(decoded(path)["/espo/sim/transitions"])]
              for mode, path in recorded_runs.items()}
    assert stamps["ros"] == stamps["inprocess"]

    def channels(path: Path) -> dict[str, tuple]:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        out = {}
        for c in summary.channels.values():
            qos = yaml.safe_load(c.metadata["offered_qos_profiles"])[0]
            out[c.topic] = (summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].data,
                            c.message_encoding, c.metadata["topic_type_hash"],
                            qos["reliability"], qos["durability"])
        return out

    # QoS: the policies a player and a late subscriber depend on. The ROS recorder writes what
    # discovery reports of the publishers (history "unknown", depth 0), ours the contract's.
    ros_channels, local_channels = channels(ros), channels(local)
    assert set(local_channels) <= set(ros_channels)
    for topic, channel in local_channels.items():
        assert channel == ros_channels[topic], topic


def test_recorder_report_says_nothing_was_lost(recorded_runs):
    info = inspect(recorded_runs["ros"])
    report = info.metadata["espo_recording"]
    counts = parse_report_line(report["/espo/sim/transitions"])
    assert counts["missing_in_sequence"] == counts["foreign"] == 0
    assert counts["written"] == counts["received"] >= 360  # a re-sent step: answered again
    run = info.metadata["espo_run"]
    assert run["task"] == "SafetyHopperVelocity-v1" and run["algo"] == "espo"
    assert run["transport"] == "ros" and '"zeta_plus": 0.1' in run["config"]


def test_channels_follow_rosbag2_conventions(recorded_runs):
    with open(recorded_runs["ros"], "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
        assert channel.metadata["offered_qos_profiles"].startswith("- history:")
        assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
        text = schema.data.decode()
        if schema.name == "espo_msgs/msg/StepBatch":
            assert "\nMSG: std_msgs/Header\n" in text and "MSG: std_msgs/msg/" not in text
            assert text.startswith("# One vector step")
    spec = [c for c in summary.channels.values() if c.topic == "/espo/sim/spec"][0]
    assert "durability: transient_local" in spec.metadata["offered_qos_profiles"]


def test_info_report_and_eval_read_both_modes_alike(recorded_runs, tmp_path):
    for mode, path in recorded_runs.items():
        info = espo("info", str(path))
        assert info.returncode == 0, info.stderr
        # 360 steps, and over ROS each answer the sim sent again (0 unless loaded).
        count = 360 + answered_again(path.parent)
        assert ("Topic: /espo/sim/transitions | Type: espo_msgs/msg/StepBatch | "
                f"Count: {count}") in info.stdout
        assert f"espo / seed 0 ({mode})" in info.stdout and "Final EpCost" in info.stdout
    rep = espo("report", *map(str, recorded_runs.values()), "--out", str(tmp_path / "rep"))
    assert rep.returncode == 0, rep.stderr
    for name in ("returns_costs.png", "samples.png", "conflict.png", "report.txt"):
        assert (tmp_path / "rep" / name).stat().st_size > 0
    header = (tmp_path / "rep" / "ros" / "progress.csv").read_text().splitlines()[0]
    assert header.startswith("Train/Epoch,TotalEnvSteps,Metrics/EpRet,Metrics/EpCost")
    ev = espo("eval", str(recorded_runs["ros"]), "--episodes", "2")
    assert ev.returncode == 0, ev.stderr
    assert "episode   2" in ev.stdout and "mean over 2" in ev.stdout


def test_replay_delivers_byte_identical_messages_in_order(recorded_runs, ros_node):
    from espo_msgs.msg import StepBatch
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    got: list[bytes] = []
    deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    ros_node.create_subscription(StepBatch, "/espo/sim/transitions", got.append, deep,
                                 raw=True)
    path = recorded_runs["ros"]
    done = espo("replay", str(path), "--rate", "0", "--topics", "/espo/sim/transitions",
                "--wait", "20", timeout=120)
    assert done.returncode == 0, done.stderr
    expected = [data for *_, data in iter_messages(path, ["/espo/sim/transitions"])]
    deadline = time.monotonic() + 20
    while len(got) < len(expected) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert got == expected


def test_killed_recorder_file_is_recovered(procs, tmp_path):
    out = tmp_path / "killed.mcap"
    rec = procs([node_executable("recorder_node"), "--ros-args", "-r", "__ns:=/espo",
                 "-p", f"output:={out}", "-p", "sim_namespaces:=['/t_rec']",
                 "-p", "flush_period:=0.2"])
    rec.wait_for("recording", timeout=60)
    procs([node_executable("sim_node"), "--ros-args", "-r", "__ns:=/t_rec",
           "-p", "num_envs:=4"])
    learner = procs([node_executable("learner_node"), "--ros-args", "-r", "__ns:=/espo",
                     "-p", "sim_namespaces:=['/t_rec']", "-p", "num_envs:=4",
                     "-p", "epochs:=50", "-p", "steps_per_epoch:=800",
                     "-p", "critic_iters:=1", "-p", f"run_dir:={tmp_path / 'run'}"])
    learner.wait_for("epoch    3/50", timeout=120)
    time.sleep(1.0)  # past a few flush periods
    rec.popen.send_signal(signal.SIGKILL)
    rec.wait(timeout=10)
    snapshot = tmp_path / "snapshot.mcap"
    shutil.copy(out, snapshot)  # what was on disk at the kill
    broken = inspect(snapshot)
    assert not broken.complete
    flushed = broken.topics["/t_rec/sim/transitions"].message_count
    assert flushed >= 2 * 120  # at least the first two epochs had been flushed
    info = subprocess.run([sys.executable, "-m", "espo_ros.cli", "info", str(snapshot)],
                          capture_output=True, text=True, timeout=60)
    assert info.returncode == 1 and "INCOMPLETE" in info.stdout
    assert f"espo recover {snapshot}" in info.stdout
    fixed = tmp_path / "fixed.mcap"
    done = subprocess.run([sys.executable, "-m", "espo_ros.cli", "recover", str(snapshot),
                           "-o", str(fixed)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    good = inspect(fixed)
    assert good.complete
    assert good.topics["/t_rec/sim/transitions"].message_count >= flushed
    steps = [d for *_, d in iter_messages(fixed, ["/t_rec/sim/transitions"])]
    assert len(steps) == good.topics["/t_rec/sim/transitions"].message_count
    for cmd in (["info", str(fixed)], ["report", str(fixed), "--out", str(tmp_path / "r")]):
        res = subprocess.run([sys.executable, "-m", "espo_ros.cli", *cmd],
                             capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stdout + res.stderr


def test_eval_refuses_a_record_whose_policy_is_a_pickle(tmp_path):
    import pickle

    from espo_msgs.msg import PolicyCheckpoint
    from rclpy.serialization import serialize_message

    from espo_ros.contract import LATCHED_QOS
    from espo_ros.record.qos import qos_profiles_yaml
    from espo_ros.record.writer import RunRecorder

    class Exploit:
        def __reduce__(self):
            return (Path(tmp_path / "pwned").touch, ())

    path = tmp_path / "evil.mcap"
    msg = PolicyCheckpoint(epoch=1, format="safetensors", data=pickle.dumps(Exploit()))
    with RunRecorder(path) as rec:
        cid = rec.add_channel("/espo/learner/policy", "espo_msgs/msg/PolicyCheckpoint",
                              qos_profiles_yaml([LATCHED_QOS]))
        rec.write(cid, serialize_message(msg), 1, 1)
    done = espo("eval", str(path))
    assert done.returncode == 2
    assert "pickle" in done.stderr and "safetensors" in done.stderr
    assert not (tmp_path / "pwned").exists()


def test_resumed_run_gets_its_own_record_and_keeps_the_first(tmp_path):
    out = tmp_path / "run"
    first = espo("train", "--inprocess", "--epochs", "1", "--steps-per-epoch", "400",
                 "--num-envs", "4", "--set", "critic_iters=1", "--out", str(out))
    assert first.returncode == 0, first.stderr
    original = out / "run_0.mcap"
    before = original.read_bytes()
    again = espo("train", "--inprocess", "--resume", str(out), "--epochs", "2")
    assert again.returncode == 0, again.stderr
    assert original.read_bytes() == before  # nothing already recorded is lost
    resumed = sorted(p for p in out.glob("*.mcap") if p != original)
    assert [p.name for p in resumed] == ["run_1.mcap"]  # rosbag2's next file of the bag
    stats = inspect(resumed[0]).topics["/espo/learner/stats"]
    assert stats.message_count == 1


def test_both_modes_record_the_run_info(recorded_runs):
    """learner/run_info (latched) is in both records; its session is the ROS run's (0 in
    process), and espo_run has the same session."""
    for mode, path in recorded_runs.items():
        infos = decoded(path)["/espo/learner/run_info"]
        assert len(infos) == 1, mode
        meta = json.loads(infos[0].metadata_json)
        assert meta["task"] == "SafetyHopperVelocity-v1" and meta["transport"] == mode
        assert json.loads(meta["config"])["epochs"] == 3
        session = infos[0].session_id
        assert (session == 0) == (mode == "inprocess")
        assert infos[0].authenticated == (mode == "ros")
        run = inspect(path).metadata["espo_run"]
        assert run["session_id"] == f"{session:016x}", mode
        assert run["learner_id"] == "/espo/learner_node"

