"""The session protocol's core: MACs over message content, the run key file, a sim's lease."""

from __future__ import annotations

import array
import os
import secrets
import stat
from pathlib import Path

import numpy as np
import pytest

from espo_ros.contract import COMMAND_BATCH_TYPE, STEP_BATCH_TYPE
from espo_ros.envs.vector_env import VectorStep
from espo_ros.protocol import (
    COMMAND_SIGNED,
    MIN_KEY_BITS,
    STEP_SIGNED,
    KeyFileError,
    Lease,
    Signer,
    key_entropy_bits,
    new_session_id,
    read_key_file,
    write_key_file,
)
from espo_ros.record.fields import command_fields, step_fields

KEY = bytes(range(32))


def a_step() -> VectorStep:
    rng = np.random.default_rng(3)
    return VectorStep(observations=rng.normal(size=(3, 4)), rewards=rng.normal(size=3),
                      costs=np.abs(rng.normal(size=3)), terminated=np.array([0, 1, 0], bool),
                      truncated=np.array([0, 0, 1], bool),
                      final_observations={1: rng.normal(size=4), 2: rng.normal(size=4)},
                      clipped_actions=2, reward_vectors=rng.normal(size=(3, 2)))


def signed_step() -> dict:
    fields = step_fields(a_step(), 41, "/espo/sim_node", 123_456_789_012, session_id=77)
    return Signer(KEY).sign(STEP_BATCH_TYPE, fields, STEP_SIGNED)


def signed_command() -> dict:
    fields = command_fields(np.arange(6.0).reshape(2, 3), 9, 5_000_000_001, session_id=77)
    return Signer(KEY).sign(COMMAND_BATCH_TYPE, fields, COMMAND_SIGNED)


def altered(value):
    """The same kind of value, different content."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, str):
        return value + "x"
    if isinstance(value, list):
        return [not value[0], *value[1:]]
    if isinstance(value, array.array):
        out = array.array(value.typecode, value)
        out[0] = out[0] + 1
        return out
    raise AssertionError(type(value))


def set_path(fields: dict, path: str, value) -> None:
    *parents, last = path.split(".")
    for part in parents:
        fields = fields[part]
    fields[last] = value


def get_path(fields: dict, path: str):
    for part in path.split("."):
        fields = fields[part]
    return fields


@pytest.mark.parametrize("name", STEP_SIGNED)
def test_changing_any_signed_field_of_an_answer_breaks_its_mac(name: str) -> None:
    fields = signed_step()
    assert Signer(KEY).verify(STEP_BATCH_TYPE, fields, STEP_SIGNED)
    set_path(fields, name, altered(get_path(fields, name)))
    assert not Signer(KEY).verify(STEP_BATCH_TYPE, fields, STEP_SIGNED)


@pytest.mark.parametrize("name", COMMAND_SIGNED)
def test_changing_any_signed_field_of_a_command_breaks_its_mac(name: str) -> None:
    fields = signed_command()
    assert Signer(KEY).verify(COMMAND_BATCH_TYPE, fields, COMMAND_SIGNED)
    set_path(fields, name, altered(get_path(fields, name)))
    assert not Signer(KEY).verify(COMMAND_BATCH_TYPE, fields, COMMAND_SIGNED)


def test_a_mac_holds_only_for_its_key_and_its_message_kind() -> None:
    fields = signed_command()
    assert not Signer(bytes(32)).verify(COMMAND_BATCH_TYPE, fields, COMMAND_SIGNED)
    assert not Signer(KEY).verify(STEP_BATCH_TYPE, fields, COMMAND_SIGNED)
    fields["mac"] = array.array("B")  # unsigned
    assert not Signer(KEY).verify(COMMAND_BATCH_TYPE, fields, COMMAND_SIGNED)
    assert Signer(None).verify(COMMAND_BATCH_TYPE, fields, COMMAND_SIGNED)  # no key: no check


def test_moving_values_between_adjacent_arrays_breaks_the_mac() -> None:
    """Length prefixes: the same bytes split differently between fields are another message
    (rewards and costs are adjacent, so their plain concatenation would not change)."""
    fields = signed_step()
    rewards, costs = list(fields["rewards"]), list(fields["costs"])
    fields["rewards"] = array.array("d", rewards[:-1])
    fields["costs"] = array.array("d", rewards[-1:] + costs)
    assert not Signer(KEY).verify(STEP_BATCH_TYPE, fields, STEP_SIGNED)


@pytest.mark.ros  # needs the espo_msgs Python classes (no process, no DDS)
def test_an_rclpy_message_has_the_mac_of_its_fields() -> None:
    """What the receiver verifies (an rclpy message) is what the sender signed (fields)."""
    from espo_msgs.msg import CommandBatch, StepBatch

    from espo_ros.ros.convert import to_msg

    for cls, tag, names, fields in ((StepBatch, STEP_BATCH_TYPE, STEP_SIGNED, signed_step()),
                                    (CommandBatch, COMMAND_BATCH_TYPE, COMMAND_SIGNED,
                                     signed_command())):
        msg = to_msg(cls, fields)
        assert len(msg.mac) == 32
        assert Signer(KEY).verify(tag, msg, names)
        msg.step_index += 1
        assert not Signer(KEY).verify(tag, msg, names)


def test_the_key_file_is_private_fresh_and_checked(tmp_path: Path) -> None:
    path = write_key_file(tmp_path / "run.key")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert len(read_key_file(path)) == 32
    assert read_key_file(path) != read_key_file(write_key_file(tmp_path / "other.key"))
    with pytest.raises(FileExistsError):
        write_key_file(path)  # never overwrites a key
    os.chmod(path, 0o644)
    with pytest.raises(KeyFileError, match="open to other users .*0644.*expected mode 0600"):
        read_key_file(path)
    short = tmp_path / "short.key"
    short.write_bytes(b"x" * 8)
    os.chmod(short, 0o600)
    with pytest.raises(KeyFileError, match="8 bytes"):
        read_key_file(short)
    with pytest.raises(KeyFileError, match="cannot read"):
        read_key_file(tmp_path / "missing.key")


@pytest.mark.parametrize("key", [bytes(32), b"\xff" * 64, b"password" * 4,
                                 secrets.token_hex(16).encode()],
                         ids=["all-zero", "one-byte", "word-repeated", "hex-of-16-bytes"])
def test_a_key_of_too_little_entropy_is_refused(tmp_path: Path, key: bytes) -> None:
    path = tmp_path / "weak.key"
    path.write_bytes(key)
    os.chmod(path, 0o600)
    with pytest.raises(KeyFileError, match="too little entropy .*expected at least 128 bits"):
        read_key_file(path)


def test_random_keys_clear_the_entropy_bar_with_room() -> None:
    bits = [key_entropy_bits(secrets.token_bytes(32)) for _ in range(20000)]
    assert min(bits) > MIN_KEY_BITS + 8  # 200,000 draws: none under 139
    assert key_entropy_bits(secrets.token_hex(32).encode()) > MIN_KEY_BITS  # 64 hex digits


def test_session_ids_are_random_and_never_zero() -> None:
    ids = {new_session_id() for _ in range(1000)}
    assert len(ids) == 1000 and 0 not in ids


def test_a_lease_keeps_other_learners_out_until_it_lapses() -> None:
    lease = Lease(timeout_ns=10_000)
    assert "not open" in lease.refusal(5)
    assert lease.open(0, "x", 0) is not None  # session 0 opens nothing
    assert lease.open(5, "/espo/learner_node", 0) is None
    assert lease.open(5, "/espo/learner_node", 100) is None  # the same session resets again
    refusal = lease.open(6, "/other", 5_000)
    assert refusal is not None and "leased to session 0000000000000005" in refusal
    assert "/espo/learner_node" in refusal
    lease.renew(9_000)
    assert lease.open(6, "/other", 15_000) is not None  # renewed: still alive
    assert lease.open(6, "/other", 19_000) is None  # lapsed: the new learner takes over
    assert "0000000000000006" in lease.refusal(5)
    assert "has ended" in lease.open(5, "/espo/learner_node", 40_000)  # never comes back


def test_only_the_holder_releases_a_lease_and_a_released_session_never_returns() -> None:
    lease = Lease(timeout_ns=10**12)  # no lapse within the test: only a release frees it
    assert "not open" in lease.release(5)  # nothing leased
    assert lease.open(5, "/espo/learner_node", 0) is None
    assert "leased to session 0000000000000005" in lease.release(6)  # not the holder
    assert "cannot release" in lease.release(0)
    assert lease.session == 5
    assert lease.release(5) is None
    assert lease.session == 0 and "not open" in lease.refusal(5)
    assert lease.open(6, "/other", 1) is None  # at once, long before any lapse
    assert "already ended" in lease.release(5)
    assert "has ended" in lease.open(5, "/espo/learner_node", 2)
