"""``espo replay``: a record's messages published on ROS 2 in log-time order, as by
``ros2 bag play``.

A topic whose recorded schema is this install's definition is published as recorded (its
bytes). One recorded under an older definition (a StepBatch from before reward_vectors) is
decoded with the schema the record holds and published as this install's message, its new
fields at their defaults: its old bytes would end before them, and subscribers of this
version would drop every one as malformed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import rclpy
import yaml
from mcap.reader import make_reader
from mcap.records import Schema
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from espo_ros.contract import DEEP_HISTORY
from espo_ros.record.definitions import DefinitionNotFoundError, ros2_definition_text
from espo_ros.record.reader import QuietDecoderFactory, RecordError, require_complete
from espo_ros.ros.qos import message_class


def qos_from_metadata(qos_yaml: str):
    """rclpy QoSProfile of the first offered profile (rosbag2's offered_qos_profiles)."""
    try:
        profiles = yaml.safe_load(qos_yaml) if qos_yaml else None
    except yaml.YAMLError:
        profiles = None  # unreadable metadata: rosbag2's fallback, as for none
    if not isinstance(profiles, list) or not profiles or not isinstance(profiles[0], dict):
        return QoSProfile(depth=10)  # rosbag2's fallback: reliable, volatile, depth 10
    p = profiles[0]
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if p.get("history") == "keep_all"
        else HistoryPolicy.KEEP_LAST,
        # Depth is not part of QoS matching; a deep history keeps a fast replay from
        # overwriting samples a reliable subscriber has not acknowledged yet.
        depth=max(int(p.get("depth", 10)), DEEP_HISTORY),
        reliability=ReliabilityPolicy.BEST_EFFORT if p.get("reliability") == "best_effort"
        else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if p.get("durability") == "transient_local"
        else DurabilityPolicy.VOLATILE)


def _as_message(cls: type, decoded: Any) -> Any:
    """The rclpy message ``cls`` of a message mcap_ros2 decoded with a record's (possibly
    older) schema: the fields both have, by name; the others keep their defaults."""
    msg = cls()
    for name in cls.get_fields_and_field_types():
        if not hasattr(decoded, name):
            continue  # a field added since the record was written
        value, default = getattr(decoded, name), getattr(msg, name)
        if hasattr(default, "get_fields_and_field_types"):
            value = _as_message(type(default), value)
        elif isinstance(value, list) and value and hasattr(value[0], "__slots__"):
            value = [_as_message(_element_class(cls, name), v) for v in value]
        setattr(msg, name, value)
    return msg


def _element_class(cls: type, name: str) -> type:
    """The message class of the elements of sequence field ``name`` of ``cls``."""
    kind = cls.SLOT_TYPES[list(cls.get_fields_and_field_types()).index(name)].value_type
    return message_class("/".join([*kind.namespaces, kind.name]))


def upgrader(schema: Schema) -> Callable[[bytes], Any] | None:
    """None if ``schema`` is this install's definition of its type (the bytes are published
    as they are), else: recorded bytes -> this install's message (older definitions)."""
    try:
        current = ros2_definition_text(schema.name)
    except (DefinitionNotFoundError, ValueError):
        return None  # no .msg text here (a type of a ROS install): publish as recorded
    if schema.encoding != "ros2msg" or schema.data.decode(errors="replace") == current:
        return None
    decode, cls = QuietDecoderFactory().decoder_for("cdr", schema), message_class(schema.name)
    return lambda data: _as_message(cls, decode(data))


def _upgraded(path: str | Path, topic: str, upgrade: Callable[[bytes], Any],
              data: bytes) -> Any:
    try:
        return upgrade(data)
    except Exception as exc:  # noqa: BLE001 - any decoding failure: bytes not of the schema
        raise RecordError(f"{path}: a message on {topic} does not decode with the schema the "
                          f"record holds ({type(exc).__name__}: {exc})") from None


def _checked(path: str | Path, messages: Iterator) -> Iterator:
    """The messages of a finished record; damage met on the way (CRC, zstd) is a RecordError."""
    it = iter(messages)
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except Exception as exc:  # noqa: BLE001 - any reader error here means a damaged file
            raise RecordError(f"{path} is damaged ({type(exc).__name__}: {exc}); `espo recover "
                              f"{path} -o FIXED.mcap` keeps what is readable") from None
        yield item


def replay(path: str | Path, rate: float = 1.0, topics: list[str] | None = None,
           loop: bool = False, wait_for_subscribers: float = 0.0, log=print) -> int:
    """Publishes the recorded messages in log-time order, like `ros2 bag play`.

    Returns the number of messages published. ``rate`` scales time (2 = twice as fast;
    0 = as fast as possible). ``wait_for_subscribers`` waits (bounded) until every
    publisher is matched before the first message.
    """
    if not (0 <= rate < math.inf):
        raise ValueError(f"--rate {rate} is invalid: expected a finite rate >= 0 "
                         "(0 = as fast as possible)")
    if not (0 <= wait_for_subscribers <= 3600):
        raise ValueError(f"--wait {wait_for_subscribers} is invalid: expected 0 <= wait <= 3600 "
                         "seconds")
    require_complete(path)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    for ch in summary.channels.values():
        schema = summary.schemas.get(ch.schema_id)
        if ch.message_encoding != "cdr" or schema is None:
            raise RecordError(f"{path}: topic {ch.topic} holds {ch.message_encoding!r} messages "
                              "without a ROS 2 schema; replay publishes CDR-encoded ROS 2 "
                              "messages only")
        try:
            message_class(schema.name)
        except (ValueError, ImportError, AttributeError):
            raise RecordError(f"{path}: topic {ch.topic} has type {schema.name!r}, which this "
                              "ROS 2 install does not know") from None
    channels = {c.id: c for c in summary.channels.values()
                if topics is None or c.topic in topics}
    if topics:
        unknown = set(topics) - {c.topic for c in summary.channels.values()}
        if unknown:
            raise ValueError(f"topic(s) not in {path}: {', '.join(sorted(unknown))}; recorded: "
                             f"{', '.join(sorted(c.topic for c in summary.channels.values()))}")
    rclpy.init()
    node = rclpy.create_node("espo_replay")
    published = 0
    try:
        pubs, upgrades = {}, {}
        for cid, ch in channels.items():
            type_name = summary.schemas[ch.schema_id].name
            try:  # (QuietDecoderFactory: the parser's own print of what it refuses is dropped)
                upgrades[cid] = upgrader(summary.schemas[ch.schema_id])
            except Exception as exc:  # noqa: BLE001 - any parser error: a damaged schema
                raise RecordError(f"{path}: the {type_name} schema the record holds for "
                                  f"{ch.topic} does not parse ({type(exc).__name__}: {exc}); "
                                  "the record is damaged") from None
            pubs[cid] = node.create_publisher(message_class(type_name), ch.topic,
                                              qos_from_metadata(ch.metadata.get(
                                                  "offered_qos_profiles", "")))
        deadline = time.monotonic() + wait_for_subscribers
        while wait_for_subscribers and time.monotonic() < deadline and not all(
                p.get_subscription_count() > 0 for p in pubs.values()):
            time.sleep(0.05)
        while True:
            start_wall, first_log = time.monotonic(), None
            with open(path, "rb") as f:
                # CRCs checked: a damaged chunk stops the replay with an error, never garbage
                messages = make_reader(f, validate_crcs=True).iter_messages(
                    topics=[c.topic for c in channels.values()], log_time_order=True)
                for _, channel, message in _checked(path, messages):
                    if first_log is None:
                        first_log = message.log_time
                    if rate > 0:
                        due = start_wall + (message.log_time - first_log) / 1e9 / rate
                        pause = due - time.monotonic()
                        if pause > 0:
                            time.sleep(pause)
                    upgrade = upgrades[channel.id]
                    payload = (bytes(message.data) if upgrade is None
                               else _upgraded(path, channel.topic, upgrade, message.data))
                    try:
                        pubs[channel.id].publish(payload)
                    except Exception:  # noqa: BLE001 - below: a stop, or a real error
                        if rclpy.ok():
                            raise
                        raise KeyboardInterrupt from None  # a signal shut the context down
                    published += 1
            if not loop:
                break
        # Give reliable subscribers a bounded moment to take the last messages.
        for pub in pubs.values():
            pub.wait_for_all_acked(Duration(seconds=5))
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    log(f"espo replay: published {published} messages from {path}")
    return published
