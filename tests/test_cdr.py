"""The ROS-free CDR codec (espo_ros.wire.cdr) against rclpy and Fast DDS, and a recorded in-process
run that never imports rclpy."""

from __future__ import annotations

import importlib
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from espo_ros.algo.checkpoint import FORMAT
from espo_ros.contract import (
    CLOCK_TYPE,
    COMMAND_BATCH_TYPE,
    ENV_SPEC_TYPE,
    POLICY_CHECKPOINT_TYPE,
    STEP_BATCH_TYPE,
    UPDATE_STATS_TYPE,
    run_topics,
)
from espo_ros.envs.vector_env import VectorStep
from espo_ros.protocol import COMMAND_SIGNED, STEP_SIGNED, Signer
from espo_ros.record.fields import (
    clock_fields,
    command_fields,
    policy_fields,
    spec_fields,
    stats_fields,
    step_fields,
)
from espo_ros.record.qos import qos_profiles_yaml
from espo_ros.record.type_hash import type_hash
from espo_ros.wire.cdr import Codec, sequence_key

pytestmark = pytest.mark.ros  # rclpy and Fast DDS are the oracles

REPO = Path(__file__).resolve().parent.parent


class FakeSpec:
    default_cost_limit = 25.0
    cost_description = "velocity above the limit (per step, 0 or 1)"


class FakeEnv:
    """What spec_fields reads of a SafeVectorEnv (no MuJoCo needed)."""

    task, num_envs, obs_dim, act_dim = "SafetyHopperVelocity-v1", 4, 11, 3
    action_low, action_high = -np.ones(3), np.ones(3)
    dt, max_episode_steps, env_index_offset, spec = 0.008, 1000, 8, FakeSpec()
    objectives: tuple[str, ...] = ()


class FakeMOEnv(FakeEnv):
    """A multi-objective task's env: its reward names travel in EnvSpec.objective_names."""

    task, objectives = "SafetyHopperVelocityMO-v1", ("forward", "energy")


def a_step(rng: np.random.Generator, finals: tuple[int, ...], k: int = 0) -> VectorStep:
    n = 4
    return VectorStep(observations=rng.normal(size=(n, 11)), rewards=rng.normal(size=n),
                      costs=rng.uniform(size=n), terminated=np.array([True, False, False, True]),
                      truncated=np.array([False, False, True, False]),
                      final_observations={i: rng.normal(size=11) for i in finals},
                      clipped_actions=3,
                      reward_vectors=rng.normal(size=(n, k)) if k else None)


def a_row(epoch: int) -> dict[str, Any]:
    """A metrics row like the trainer's: numbers, bools, two strings, inf (no NaN: the oracle
    compares messages with ==)."""
    return {"Train/Epoch": epoch, "TotalEnvSteps": 4000, "Metrics/EpRet": 812.5,
            "Metrics/EpCost": 31.25, "Metrics/EpLen": 1000.0, "Train/KL": 0.0071,
            "Train/LineSearchAccepted": True, "ESPO/ConflictCosine": -0.42,
            "ESPO/SamplesUsed": 2400, "ESPO/NextSamples": 2000, "ESPO/ToppedUp": True,
            "ESPO/Mode": "soft", "ESPO/SampleTiming": "top_up", "ESPO/h_plus": math.inf,
            "Loss/x": -1e-300, "T": 1.0}


def cases() -> list[tuple[str, str, dict[str, Any]]]:
    """(id, type, fields): every record type, with odd lengths so padding shows."""
    rng = np.random.default_rng(7)
    return [
        ("spec", ENV_SPEC_TYPE, spec_fields(FakeEnv(), 12345, "/espo/sim_node", 16_000_000)),
        ("step", STEP_BATCH_TYPE, step_fields(a_step(rng, (0, 3)), 41, "/espo/sim_node",
                                             1_328_000_000)),
        ("step-no-finals", STEP_BATCH_TYPE, step_fields(a_step(rng, ()), 7, "/x", None)),
        ("spec-mo", ENV_SPEC_TYPE, spec_fields(FakeMOEnv(), 3, "/espo/sim_node", 8_000_000)),
        ("step-mo-signed", STEP_BATCH_TYPE, Signer(bytes(32)).sign(STEP_BATCH_TYPE, step_fields(
            a_step(rng, (1,), k=2), 9, "/espo/sim_node", 5, session_id=77), STEP_SIGNED)),
        ("command", COMMAND_BATCH_TYPE, command_fields(rng.normal(size=(4, 3)), 41)),
        ("step-signed", STEP_BATCH_TYPE, Signer(bytes(32)).sign(STEP_BATCH_TYPE, step_fields(
            a_step(rng, (2,)), 2**40 + 3, "/espo/sim_node", 5, session_id=2**64 - 5),
            STEP_SIGNED)),
        ("command-signed", COMMAND_BATCH_TYPE, Signer(bytes(32)).sign(
            COMMAND_BATCH_TYPE, command_fields(rng.normal(size=(2, 5)), 2**40 + 3, 9,
                                               session_id=2**64 - 5), COMMAND_SIGNED)),
        ("stats", UPDATE_STATS_TYPE, stats_fields(a_row(5))),
        ("policy", POLICY_CHECKPOINT_TYPE,
         policy_fields(5, "espo-safetensors-v1", rng.bytes(30_001), 1_700_000_000_123_456_789)),
        ("clock", CLOCK_TYPE, clock_fields(1_328_000_000)),
        ("defaults", STEP_BATCH_TYPE, {}),
    ]


CASES = cases()
IDS = [c[0] for c in CASES]


@pytest.fixture(scope="module")
def encoder() -> Codec:
    return Codec()


@pytest.fixture(scope="module")
def rclpy_side() -> tuple[Any, Any, Any]:
    """serialize_message, deserialize_message and the rclpy message builder (need rclpy)."""
    from rclpy.serialization import deserialize_message, serialize_message

    from espo_ros.ros.convert import to_msg
    return serialize_message, deserialize_message, to_msg


def message_class(type_name: str) -> type:
    package, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_bytes_equal_rclpy_serialize_message_but_padding(case, encoder, rclpy_side) -> None:
    """rclpy as the oracle: every data byte equal. Fast-CDR leaves alignment padding
    uninitialised (heap garbage) and sizes the buffer by its estimate, which may exceed the
    message; so differing bytes must be zero on our side and must not matter to rclpy's
    deserialiser, and rclpy's extra tail must be beyond the message."""
    serialize, deserialize, to_msg = rclpy_side
    _, type_name, fields = case
    cls = message_class(type_name)
    msg = to_msg(cls, fields)
    ours, theirs = encoder.encode(type_name, fields), serialize(msg)
    assert ours[:4] == b"\x00\x01\x00\x00"  # little-endian plain CDR, options zero
    assert len(theirs) >= len(ours)
    differ = [i for i in range(len(ours)) if ours[i] != theirs[i]]
    assert all(ours[i] == 0 for i in differ), differ
    assert deserialize(ours, cls) == msg == deserialize(theirs, cls)
    assert deserialize(theirs[:len(ours)], cls) == msg  # rclpy's tail is not the message


def test_bytes_equal_what_fast_dds_delivers_and_type_hashes_match(encoder, rclpy_side,
                                                                  ros_node) -> None:
    """What the ROS-mode recorder writes is the DDS payload: each case published once with
    rclpy on a fresh topic, taken raw, must be our bytes exactly; the type hashes rclpy reports
    must be ours."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    _, _, to_msg = rclpy_side
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    got: dict[str, bytes] = {}
    pubs = {}
    for case_id, type_name, _ in CASES:
        cls, topic = message_class(type_name), f"/cdr_{case_id.replace('-', '_')}_{os.getpid()}"
        ros_node.create_subscription(cls, topic, lambda data, k=case_id: got.setdefault(k, data),
                                     qos, raw=True)
        pubs[case_id] = (ros_node.create_publisher(cls, topic, qos), topic, type_name)
    deadline = time.monotonic() + 20
    while any(p.get_subscription_count() < 1 for p, _, _ in pubs.values()):
        assert time.monotonic() < deadline, "DDS discovery did not match within 20 s"
        time.sleep(0.05)
    for case_id, type_name, fields in CASES:
        pubs[case_id][0].publish(to_msg(message_class(type_name), fields))
    while len(got) < len(CASES) and time.monotonic() < deadline:
        time.sleep(0.05)
    for case_id, type_name, fields in CASES:
        assert got.get(case_id) == encoder.encode(type_name, fields), case_id
        _, topic, _ = pubs[case_id]
        info = ros_node.get_publishers_info_by_topic(topic)
        assert str(info[0].topic_type_hash) == type_hash(type_name), case_id


def test_unknown_field_and_defaults(encoder) -> None:
    with pytest.raises(ValueError,
                       match="no field.*bogus.*its fields: header, session_id, step_index"):
        encoder.encode(COMMAND_BATCH_TYPE, {"bogus": 1})
    # numpy arrays are as good as array.array buffers; left-out fields are zero / empty.
    data = encoder.encode(COMMAND_BATCH_TYPE, {"actions": np.arange(3.0), "num_envs": 1})
    assert data == encoder.encode(COMMAND_BATCH_TYPE, {"actions": [0.0, 1.0, 2.0],
                                                       "num_envs": 1, "act_dim": 0})


@pytest.mark.parametrize("modules, absent", [
    ("type_hash fields", "rclpy espo_msgs torch"),
    ("report", "rclpy espo_msgs torch"),
    ("report_data", "rclpy espo_msgs torch matplotlib"),  # what `espo info` needs
    ("campaign.grid", "rclpy espo_msgs torch matplotlib"),  # espo sweep's run names
])
def test_record_modules_import_no_ros_no_torch(modules: str, absent: str) -> None:
    imports = ", ".join(f"espo_ros.record.{m}" for m in modules.split())
    code = (f"import sys, {imports}; bad = [m for m in {absent.split()!r} if m in sys.modules]; "
            "assert not bad, bad")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr


WRAPPER = """
import sys
from espo_ros.cli import main
rc = main(sys.argv[1:])
bad = [m for m in ("rclpy", "espo_msgs") if m in sys.modules]
assert not bad, f"imported {bad}"
sys.exit(rc)
"""


@pytest.mark.slow
def test_recorded_inprocess_run_imports_no_rclpy_and_decodes(tmp_path: Path, encoder) -> None:
    out = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-c", WRAPPER, "train", "--inprocess", "--epochs", "1",
         "--steps-per-epoch", "400", "--num-envs", "4", "--set", "critic_iters=1",
         "--out", str(out)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    path = out / "run_0.mcap"  # inside the run folder (a rosbag2 bag)
    per_topic: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for _, channel, _, msg in reader.iter_decoded_messages(log_time_order=True):
            per_topic.setdefault(channel.topic, []).append(msg)
    stats = per_topic["/espo/learner/stats"]
    assert [s.epoch for s in stats] == [0]
    steps, commands = per_topic["/espo/sim/transitions"], per_topic["/espo/learner/command"]
    assert len(steps) == len(commands) == len(per_topic["/clock"]) == stats[0].total_env_steps / 4
    assert [s.step_index for s in steps] == list(range(len(steps)))
    last, clock = steps[-1].header.stamp, per_topic["/clock"][-1].clock  # sim time: N * dt
    assert (last.sec, last.nanosec) == (clock.sec, clock.nanosec) == (0, len(steps) * 8_000_000)
    assert per_topic["/espo/sim/spec"][0].num_envs == 4
    policy = per_topic["/espo/learner/policy"][0]
    assert policy.format == FORMAT and policy.epoch == 1 and len(policy.data) > 1000
    # Channels as the contract and rclpy give them: QoS, type hash, ros2msg schema.
    contract = {t.name: t for t in run_topics(["/espo"])}
    for channel in summary.channels.values():
        topic = contract[channel.topic]
        assert channel.message_encoding == "cdr"
        assert channel.metadata["offered_qos_profiles"] == qos_profiles_yaml([topic.qos])
        assert channel.metadata["topic_type_hash"] == type_hash(topic.type_name)
        assert summary.schemas[channel.schema_id].name == topic.type_name


@pytest.mark.parametrize("case", [c for c in CASES if c[1] in (STEP_BATCH_TYPE,
                                                              COMMAND_BATCH_TYPE)],
                         ids=lambda c: c[0])
def test_sequence_key_reads_session_and_step_index_from_the_bytes(case, encoder,
                                                                  rclpy_side) -> None:
    """The recorder's by-offset read of (session_id, step_index) from both encoders' bytes."""
    serialize, _, to_msg = rclpy_side
    _, type_name, fields = case
    want = (fields.get("session_id", 0), fields.get("step_index", 0))
    assert sequence_key(type_name, encoder.encode(type_name, fields)) == want
    assert sequence_key(type_name, serialize(to_msg(message_class(type_name), fields))) == want
