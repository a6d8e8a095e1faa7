"""Rewriting a damaged or unfinished record as a finished, indexed MCAP file."""

from __future__ import annotations

import os
from dataclasses import dataclass

import yaml
from mcap.records import Channel, Message

from espo_ros.record.reader import RecordError, check_input_file
from espo_ros.record.rosbag2 import ROSBAG2_METADATA_NAME
from espo_ros.record.scan import linear_scan
from espo_ros.record.writer import RunRecorder


@dataclass(frozen=True)
class RecoverReport:
    """What :func:`recover` salvaged."""

    input_complete: bool
    """True when the input was read to its footer without damage."""
    messages_per_topic: dict[str, int]
    """Messages re-written, per topic (topics with none included)."""
    metadata_records: int
    """Metadata records copied (the input's ``rosbag2`` record is regenerated, not counted)."""
    attachments: int
    """Attachments copied."""
    error: str | None = None
    """Where reading stopped, for a damaged input."""

    @property
    def message_count(self) -> int:
        """All messages re-written."""
        return sum(self.messages_per_topic.values())


def recover(
    broken_path: str | os.PathLike[str],
    fixed_path: str | os.PathLike[str],
    *,
    compression: str = "zstd",
) -> RecoverReport:
    """Rewrite every readable record of ``broken_path`` into a finished, indexed ``fixed_path``.

    The input is read linearly (a file never finished still holds every chunk written before
    the crash); schemas, channels, messages, metadata and attachments are re-written and a new
    ``rosbag2`` record is generated (keeping the old one's ``custom_data`` and ``ros_distro``).
    """
    broken_path, fixed_path = os.fspath(broken_path), os.fspath(fixed_path)
    check_input_file(broken_path)
    if os.path.lexists(fixed_path):
        raise RecordError(f"output {fixed_path} already exists; recover writes a new file and "
                          "never overwrites one (name a path that does not exist)")
    # Pass 1 reads schemas/channels/metadata (no payloads kept); pass 2 streams messages, so a
    # large file never sits in memory.
    with open(broken_path, "rb") as f:
        first = linear_scan(f, keep_payloads=False)
    if first.header is None:
        raise RecordError(f"{broken_path} is not an MCAP file ({first.error}); nothing to recover")
    if first.header.profile != "ros2":
        raise RecordError(f"{broken_path} is an MCAP file of profile {first.header.profile!r}, "
                          "not a ROS 2 record; recover rewrites ROS 2 records only")
    custom_data: dict[str, str] = {}
    ros_distro: str | None = None
    for m in first.metadata:
        if m.name == ROSBAG2_METADATA_NAME and "serialized_metadata" in m.metadata:
            try:
                old = yaml.safe_load(m.metadata["serialized_metadata"]) or {}
                custom_data = {str(k): str(v) for k, v in (old.get("custom_data") or {}).items()}
                ros_distro = old.get("ros_distro") or None
            except (yaml.YAMLError, AttributeError):
                pass

    try:  # RunRecorder creates the file exclusively: never one made meanwhile
        out = RunRecorder(fixed_path, compression=compression, custom_data=custom_data,
                          ros_distro=ros_distro)
    except FileExistsError:
        raise RecordError(f"output {fixed_path} already exists; recover never overwrites a file"
                          ) from None
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    counts: dict[str, int] = {}
    copied_metadata = 0
    try:
        for sid, schema in first.schemas.items():
            schema_map[sid] = out._add_raw_schema(schema.name, schema.encoding, schema.data)
        for cid, channel in first.channels.items():
            schema = first.schemas.get(channel.schema_id)
            channel_map[cid] = out._register(
                channel.topic, schema.name if schema else "",
                schema_map.get(channel.schema_id, 0), channel.message_encoding,
                dict(channel.metadata))
            counts.setdefault(channel.topic, 0)
        for m in first.metadata:
            if m.name != ROSBAG2_METADATA_NAME:
                out.add_metadata(m.name, m.metadata)
                copied_metadata += 1

        def copy(channel: Channel, msg: Message) -> None:
            out.write(channel_map[channel.id], msg.data, msg.log_time, msg.publish_time)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1

        with open(broken_path, "rb") as f:
            second = linear_scan(f, on_message=copy, keep_payloads=True)
        for a in second.attachments:
            out.add_attachment(a.name, a.data, a.media_type, log_time_ns=a.log_time,
                               create_time_ns=a.create_time)
    finally:
        out.finish()
    return RecoverReport(
        input_complete=first.footer and first.error is None,
        messages_per_topic=counts, metadata_records=copied_metadata,
        attachments=len(second.attachments), error=first.error)
