"""A run folder is a rosbag2 bag directory: ``RUN/RUN_<N>.mcap`` plus ``RUN/metadata.yaml``.

The metadata.yaml is checked three ways: read by the rosbags package (an implementation of
rosbag2's reader that is not ours), decoded field by field the way rosbag2 Jazzy's own
decoder does it (transcribed below from its source), and against what the .mcap files hold.
"""

from __future__ import annotations

import csv
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from espo_ros.record.bag import METADATA_FILE, bag_metadata, resolve_record
from espo_ros.record.reader import inspect, iter_messages

SMALL = ["--epochs", "1", "--steps-per-epoch", "200", "--num-envs", "2",
         "--set", "critic_iters=1"]


def espo(*args: str, timeout: float = 300, cwd: Path | None = None):
    return subprocess.run([sys.executable, "-m", "espo_ros.cli", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd)


def train(out: Path, *extra: str) -> subprocess.CompletedProcess:
    done = espo("train", *SMALL, *extra, "--out", str(out))
    assert done.returncode == 0, done.stdout + done.stderr
    return done


@pytest.fixture(scope="module")
def resumed_run(tmp_path_factory) -> Path:
    """An in-process run folder with two records: the run and its resumption."""
    out = tmp_path_factory.mktemp("bag") / "run"
    train(out, "--inprocess")
    first = (out / METADATA_FILE).read_text()
    (out / "first_metadata.yaml").write_text(first)
    done = espo("train", "--inprocess", "--resume", str(out), "--epochs", "2")
    assert done.returncode == 0, done.stderr
    return out


# --- rosbag2 Jazzy's decoder, transcribed -------------------------------------------------
# rosbag2_storage/include/rosbag2_storage/yaml.hpp (jazzy), convert<BagMetadata>::decode and
# the converters it calls; rosbag2_storage/src/rosbag2_storage/qos.cpp (jazzy),
# convert<rclcpp::QoS>::decode; policy names from rmw/src/qos_string_conversions.c
# (rmw_qos_*_policy_from_str); rosbag2_storage/src/rosbag2_storage/metadata_io.cpp,
# read_metadata (top key rosbag2_bagfile_information); rosbag2_cpp/src/rosbag2_cpp/readers/
# sequential_reader.cpp, resolve_relative_paths (relative to the bag folder for version >= 4).
# "unknown" is what qos.cpp's encode writes for an UNKNOWN policy (the history of a
# discovered publisher: the recorder's offered profiles come from discovery, as rosbag2's
# do), and rmw_*_from_str maps it back to UNKNOWN.
RMW_HISTORY = {"system_default", "keep_last", "keep_all", "unknown"}
RMW_RELIABILITY = {"system_default", "reliable", "best_effort", "best_available", "unknown"}
RMW_DURABILITY = {"system_default", "transient_local", "volatile", "best_available", "unknown"}
RMW_LIVELINESS = {"system_default", "automatic", "manual_by_topic", "best_available",
                  "unknown"}
U64 = 2**64


def as_u64(node) -> int:
    assert isinstance(node, int) and not isinstance(node, bool) and 0 <= node < U64, node
    return node


def as_string(node) -> str:
    assert isinstance(node, str), node  # yaml-cpp's as<std::string>() of a scalar
    return node


def decode_rmw_time(node) -> None:
    assert set(node) == {"sec", "nsec"}
    as_u64(node["sec"]), as_u64(node["nsec"])


def decode_qos(node) -> None:
    """Version 9 (strings): an int history would make rosbag2 decode the version-8 form."""
    assert not isinstance(node["history"], int)
    assert node["history"] in RMW_HISTORY
    assert node["reliability"] in RMW_RELIABILITY
    assert node["durability"] in RMW_DURABILITY
    assert node["liveliness"] in RMW_LIVELINESS
    if node["history"] == "keep_last":
        assert isinstance(node["depth"], int) and node["depth"] >= 0
    for key in ("deadline", "lifespan", "liveliness_lease_duration"):
        decode_rmw_time(node[key])
    assert isinstance(node["avoid_ros_namespace_conventions"], bool)


def decode_topic_metadata(node, version: int) -> None:
    as_string(node["name"]), as_string(node["type"])
    assert as_string(node["serialization_format"]) == "cdr"
    assert version >= 9  # else offered_qos_profiles is the old string form
    assert isinstance(node["offered_qos_profiles"], list)
    for qos in node["offered_qos_profiles"]:
        decode_qos(qos)
    as_string(node["type_description_hash"])  # version >= 7


def decode_bag_metadata(node) -> None:
    version = node["version"]
    assert version == 9  # BagMetadata::version in rosbag2_storage/bag_metadata.hpp (jazzy)
    assert as_string(node["storage_identifier"]) == "mcap"
    as_u64(node["duration"]["nanoseconds"])
    as_u64(node["starting_time"]["nanoseconds_since_epoch"])
    as_u64(node["message_count"])
    assert isinstance(node["topics_with_message_count"], list)  # IsSequence or decode fails
    for t in node["topics_with_message_count"]:
        decode_topic_metadata(t["topic_metadata"], version)
        as_u64(t["message_count"])
    assert all(isinstance(p, str) for p in node["relative_file_paths"])
    as_string(node["compression_format"]), as_string(node["compression_mode"])  # v >= 3
    for f in node["files"]:  # version >= 5
        as_string(f["path"])
        as_u64(f["starting_time"]["nanoseconds_since_epoch"])
        as_u64(f["duration"]["nanoseconds"])
        as_u64(f["message_count"])
    custom = node["custom_data"] or {}  # version >= 6; a map of strings
    assert all(isinstance(k, str) and isinstance(v, str) for k, v in custom.items())
    as_string(node["ros_distro"])  # version >= 8


# Key order of convert<BagMetadata>::encode / convert<TopicMetadata>::encode (yaml.hpp).
ENCODE_ORDER = ["version", "storage_identifier", "duration", "starting_time", "message_count",
                "topics_with_message_count", "compression_format", "compression_mode",
                "relative_file_paths", "files", "custom_data", "ros_distro"]
TOPIC_ORDER = ["name", "type", "serialization_format", "offered_qos_profiles",
               "type_description_hash"]


def check_bag(folder: Path) -> dict:
    """metadata.yaml decodes as rosbag2 decodes it and agrees with the files it names."""
    doc = yaml.safe_load((folder / METADATA_FILE).read_text())
    assert list(doc) == ["rosbag2_bagfile_information"]
    meta = doc["rosbag2_bagfile_information"]
    decode_bag_metadata(meta)
    assert list(meta) == ENCODE_ORDER
    files = [folder / p for p in meta["relative_file_paths"]]
    assert [f["path"] for f in meta["files"]] == meta["relative_file_paths"]
    assert all(not Path(p).is_absolute() and (folder / p).parent == folder and (folder / p)
               .is_file() for p in meta["relative_file_paths"])
    assert meta["relative_file_paths"] == [f"{folder.name}_{i}.mcap" for i in range(len(files))]
    counts: dict[str, int] = {}
    channels: dict[str, tuple[str, str, str]] = {}
    starts, ends = [], []
    for path, entry in zip(files, meta["files"]):
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            stats = summary.statistics
            for cid, n in stats.channel_message_counts.items():
                ch = summary.channels[cid]
                counts[ch.topic] = counts.get(ch.topic, 0) + n
                channels.setdefault(ch.topic, (
                    summary.schemas[ch.schema_id].name, ch.metadata["topic_type_hash"],
                    ch.metadata["offered_qos_profiles"]))
        assert entry["message_count"] == stats.message_count
        assert entry["starting_time"]["nanoseconds_since_epoch"] == stats.message_start_time
        assert entry["duration"]["nanoseconds"] == \
            stats.message_end_time - stats.message_start_time
        starts.append(stats.message_start_time)
        ends.append(stats.message_end_time)
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert {name: t["message_count"] for name, t in topics.items()} == counts
    for name, (type_name, type_hash, qos) in channels.items():
        tm = topics[name]["topic_metadata"]
        assert list(tm) == TOPIC_ORDER
        assert (tm["type"], tm["type_description_hash"]) == (type_name, type_hash)
        assert type_hash.startswith("RIHS01_")
        assert tm["offered_qos_profiles"] == yaml.safe_load(qos)
    assert meta["message_count"] == sum(counts.values())
    assert meta["starting_time"]["nanoseconds_since_epoch"] == min(starts)
    assert meta["duration"]["nanoseconds"] == max(ends) - min(starts)
    return meta


def read_with_rosbags(folder: Path) -> list[tuple[str, int, bytes]]:
    """Every message through rosbags' rosbag2 Reader (it reads metadata.yaml first)."""
    with Reader(folder) as reader:
        got = [(conn.topic, t, bytes(raw)) for conn, t, raw in reader.messages()]
        assert reader.message_count == len(got)
        clock = [c for c in reader.connections if c.topic == "/clock"]
        store = get_typestore(Stores.ROS2_JAZZY)  # a standard type decodes with its own store
        stamps = [store.deserialize_cdr(raw, c.msgtype).clock.sec
                  for c, _, raw in reader.messages(connections=clock)]
        assert stamps and stamps == sorted(stamps)
    return got


def mcap_messages(files: list[Path]) -> list[tuple[str, int, bytes]]:
    out = []
    for path in files:
        out += [(topic, log_ns, data) for topic, _, log_ns, _, data in iter_messages(path)]
    return out


# --- tests --------------------------------------------------------------------------------
def test_in_process_run_folder_is_a_bag_rosbags_reads_back_whole(tmp_path):
    out = tmp_path / "run"
    done = train(out, "--inprocess")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # nothing beside it
    assert {"run_0.mcap", METADATA_FILE} <= {p.name for p in out.iterdir()}
    assert f"espo: recording to {out.resolve() / 'run_0.mcap'}" in done.stdout
    meta = check_bag(out)
    assert meta["relative_file_paths"] == ["run_0.mcap"]
    got = read_with_rosbags(out)
    assert sorted(got) == sorted(mcap_messages([out / "run_0.mcap"]))
    assert len(got) == meta["message_count"] > 0


def test_resumed_run_adds_the_next_file_and_metadata_lists_both(resumed_run):
    out = resumed_run
    first = yaml.safe_load((out / "first_metadata.yaml").read_text())
    assert first["rosbag2_bagfile_information"]["relative_file_paths"] == ["run_0.mcap"]
    meta = check_bag(out)
    assert meta["relative_file_paths"] == ["run_0.mcap", "run_1.mcap"]
    files = [out / "run_0.mcap", out / "run_1.mcap"]
    got = read_with_rosbags(out)
    assert sorted(got) == sorted(mcap_messages(files))
    stats = [t for t in meta["topics_with_message_count"]
             if t["topic_metadata"]["name"] == "/espo/learner/stats"]
    assert stats[0]["message_count"] == 2  # one update in each file
    assert resolve_record(out) == files[1]  # a folder means its newest record


def test_commands_take_the_folder_or_the_file_alike(resumed_run, tmp_path):
    out = resumed_run
    newest = out / "run_1.mcap"
    by_folder, by_file = espo("info", str(out)), espo("info", str(newest))
    assert by_folder.returncode == by_file.returncode == 0, by_folder.stderr
    assert by_folder.stdout.splitlines()[0] == f"Files:             {newest}"
    assert by_folder.stdout.splitlines()[1:] == by_file.stdout.splitlines()[1:]
    ev = espo("eval", str(out), "--episodes", "1")
    assert ev.returncode == 0 and "mean over 1: EpRet" in ev.stdout, ev.stderr
    assert ev.stdout == espo("eval", str(newest), "--episodes", "1").stdout
    # report reads the folder as the whole run (both records), a file as that record alone.
    rep = espo("report", str(out), str(newest), "--out", str(tmp_path / "rep"),
               "--no-filmstrip")
    assert rep.returncode == 0, rep.stderr
    whole, part = ([{k: v for k, v in r.items() if not k.startswith("Time/")}
                    for r in csv.DictReader((tmp_path / "rep" / name / "progress.csv").open())]
                   for name in ("run", "run_1"))
    assert (len(whole), len(part)) == (2, 1)  # updates 0 and 1 / update 1
    assert whole[1] == part[0]  # (Time/Total continues across the parts in the whole run)
    # A single-file record as older versions wrote it, beside its folder: still read.
    old = tmp_path / "old-run.mcap"
    shutil.copy(out / "run_0.mcap", old)
    old_info = espo("info", str(old))
    assert old_info.returncode == 0 and "Updates:           1 of 1" in old_info.stdout
    rep = espo("report", str(old), str(out / "run_0.mcap"), "--out", str(tmp_path / "both"))
    assert rep.returncode == 0, rep.stderr
    assert {p.name for p in (tmp_path / "both").iterdir() if p.is_dir()} == {"old-run", "run"}


@pytest.mark.parametrize("command", ["info", "eval", "replay", "report", "recover"])
def test_a_folder_without_a_record_is_one_line(tmp_path, command):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "progress.csv").write_text("")
    args = {"recover": ["-o", "x.mcap"], "report": ["--out", "rep"],
            "replay": ["--wait", "0"]}.get(command, [])
    done = espo(command, "empty", *args, cwd=tmp_path)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.splitlines() == [
        "espo: error: empty is a directory with no run record in it (empty_0.mcap or a "
        "metadata.yaml naming one); expected a run folder or an MCAP record file"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty"]


KILLED_WRITER = """
import sys, time
from espo_ros.record.qos import qos_profile_yaml
from espo_ros.record.writer import RunRecorder
w = RunRecorder(sys.argv[1])
cid = w.add_channel("/clock", "rosgraph_msgs/msg/Clock", qos_profile_yaml(),
                    definition="builtin_interfaces/Time clock")
for i in range(50):
    # rosgraph_msgs/Clock in CDR: encapsulation header, then sec and nanosec
    w.write(cid, b"\\x00\\x01\\x00\\x00" + i.to_bytes(4, "little") + bytes(4), i + 1, i + 1)
w.flush_and_fsync()
print("flushed", flush=True)
time.sleep(600)
"""


def write_and_kill(path: Path) -> None:
    """A writer that flushed 50 /clock messages to ``path``, then killed with SIGKILL."""
    proc = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(path)],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline() == "flushed\n"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        proc.kill()


def test_recorder_killed_before_finishing_leaves_a_readable_file_and_no_metadata(tmp_path):
    """rosbag2's own writer writes metadata.yaml on close too; after a kill -9 the folder has
    the flushed .mcap only: espo reads the folder (INCOMPLETE, naming the recover command),
    and what `ros2 bag reindex` would rebuild comes from a scan of the file."""
    out = tmp_path / "run"
    out.mkdir()
    path = out / "run_0.mcap"
    write_and_kill(path)
    assert not (out / METADATA_FILE).exists()
    info = espo("info", str(out))
    assert info.returncode == 1
    assert f"espo recover {path} -o FIXED.mcap" in info.stdout
    assert inspect(path).topics["/clock"].message_count == 50
    meta = bag_metadata(out)  # what a later finish (a resumed run) writes for this file
    decode_bag_metadata(meta)
    assert meta["relative_file_paths"] == ["run_0.mcap"]
    assert meta["message_count"] == 50
    assert meta["starting_time"]["nanoseconds_since_epoch"] == 1
    assert meta["duration"]["nanoseconds"] == 49


@pytest.mark.ros
def test_ros_mode_recorder_writes_the_bag_and_replay_takes_the_folder(tmp_path, ros_node):
    from espo_msgs.msg import StepBatch
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    out = tmp_path / "run"
    train(out)
    meta = check_bag(out)
    assert meta["relative_file_paths"] == ["run_0.mcap"]
    assert sorted(read_with_rosbags(out)) == sorted(mcap_messages([out / "run_0.mcap"]))
    got: list[bytes] = []
    ros_node.create_subscription(StepBatch, "/espo/sim/transitions", got.append,
                                 QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE),
                                 raw=True)
    done = espo("replay", str(out), "--rate", "0", "--topics", "/espo/sim/transitions",
                "--wait", "20", timeout=120)
    assert done.returncode == 0, done.stderr
    expected = [data for *_, data in iter_messages(out / "run_0.mcap",
                                                    ["/espo/sim/transitions"])]
    deadline = time.monotonic() + 20
    while len(got) < len(expected) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert got == expected and expected


def test_a_killed_resumption_is_the_folder_s_newest_record(tmp_path):
    """metadata.yaml lists RUN_0 (finished) but the resumed run's recorder died in RUN_1:
    the folder means RUN_1 (INCOMPLETE, the recover command named), never RUN_0 again."""
    from espo_ros.record.bag import finish_record
    from espo_ros.record.qos import qos_profile_yaml
    from espo_ros.record.writer import RunRecorder

    out = tmp_path / "run"
    out.mkdir()
    first = RunRecorder(out / "run_0.mcap")
    cid = first.add_channel("/clock", "rosgraph_msgs/msg/Clock", qos_profile_yaml(),
                            definition="builtin_interfaces/Time clock")
    first.write(cid, b"\x00\x01\x00\x00" + bytes(8), 1, 1)
    finish_record(first)
    meta = yaml.safe_load((out / METADATA_FILE).read_text())["rosbag2_bagfile_information"]
    assert meta["relative_file_paths"] == ["run_0.mcap"]
    killed = out / "run_1.mcap"
    write_and_kill(killed)
    assert resolve_record(out) == killed
    info = espo("info", str(out))
    assert info.returncode == 1, info.stdout
    assert f"espo recover {killed} -o FIXED.mcap" in info.stdout
