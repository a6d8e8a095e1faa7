"""Reading run records: a linear scan that tolerates truncation, inspect, recover, iteration."""

from __future__ import annotations

import contextlib
import io
import os
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import IO

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_ros2.decoder import DecoderFactory

from espo_ros.record.rosbag2 import ROSBAG2_METADATA_NAME
from espo_ros.record.writer import RunRecorder


class QuietDecoderFactory(DecoderFactory):
    """mcap_ros2's decoder factory without its parser's own print.

    A schema that does not parse (summary schemas carry no CRC, so a damaged record can hold
    one) makes mcap_ros2's vendored rosidl parser print the line it failed on to stderr and
    then raise. The raise is what a caller reports, in one line; the print would be a second.
    """

    def decoder_for(self, message_encoding, schema):  # noqa: ANN001 - the base's signature
        with contextlib.redirect_stderr(io.StringIO()):
            return super().decoder_for(message_encoding, schema)


class RecordError(ValueError):
    """A path that is not a usable record: missing, a directory, empty, not MCAP, not ROS 2."""


class IncompleteRecordingError(RecordError, McapError):
    """The file has no summary/footer (never finished); run :func:`recover` on it."""


def check_input_file(path: str | os.PathLike[str]) -> None:
    """Raises :class:`RecordError` unless ``path`` is an existing, non-empty regular file."""
    if not os.path.lexists(path):
        raise RecordError(f"{os.fspath(path)}: no such file")
    if os.path.isdir(path):
        raise RecordError(f"{os.fspath(path)} is a directory; expected an MCAP record file")
    if not os.path.isfile(path):
        raise RecordError(f"{os.fspath(path)} is not a regular file; expected an MCAP record")
    if os.path.getsize(path) == 0:
        raise RecordError(f"{os.fspath(path)} is empty; expected an MCAP record")



@dataclass
class _Scan:
    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    metadata: list[Metadata] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    compressions: set[str] = field(default_factory=set)
    start_ns: int | None = None
    end_ns: int | None = None
    footer: bool = False
    error: str | None = None


_OnMessage = Callable[[Channel, Message], None]


def _linear_scan(
    stream: IO[bytes],
    on_message: _OnMessage | None = None,
    keep_payloads: bool = False,
) -> _Scan:
    """Read records in file order until the footer or the first damage; never raises on damage.

    ``on_message(channel, message)`` is called for each message (in file order). Chunks are
    broken up here with their CRC checked, so a chunk cut short is dropped, not half-parsed.
    """
    scan = _Scan()
    reader = StreamReader(stream, emit_chunks=True)
    try:
        for record in reader.records:
            if isinstance(record, Chunk):
                if record.compression == "" and len(record.data) != record.uncompressed_size:
                    raise McapError("chunk cut short")
                scan.compressions.add(record.compression or "none")
                inner: list[object] = breakup_chunk(record, validate_crc=True)
            else:
                inner = [record]
            for rec in inner:
                _scan_record(scan, rec, on_message, keep_payloads)
    except Exception as exc:  # noqa: BLE001 - any damage ends the scan (EndOfFile, CRC, zstd)
        scan.error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    return scan


def _scan_record(
    scan: _Scan, rec: object, on_message: _OnMessage | None, keep_payloads: bool,
) -> None:
    if isinstance(rec, Header):
        scan.header = rec
    elif isinstance(rec, Schema):
        scan.schemas.setdefault(rec.id, rec)
    elif isinstance(rec, Channel):
        scan.channels.setdefault(rec.id, rec)
    elif isinstance(rec, Message):
        channel = scan.channels.get(rec.channel_id)
        if channel is None:
            return  # its channel record was lost: nothing can decode it
        scan.counts[rec.channel_id] = scan.counts.get(rec.channel_id, 0) + 1
        scan.start_ns = rec.log_time if scan.start_ns is None else min(scan.start_ns, rec.log_time)
        scan.end_ns = rec.log_time if scan.end_ns is None else max(scan.end_ns, rec.log_time)
        if on_message is not None:
            on_message(channel, rec)
    elif isinstance(rec, Metadata):
        scan.metadata.append(rec)
    elif isinstance(rec, Attachment):
        scan.attachments.append(rec if keep_payloads else Attachment(
            log_time=rec.log_time, create_time=rec.create_time, name=rec.name,
            media_type=rec.media_type, data=b""))
    elif isinstance(rec, Footer):
        scan.footer = True
    elif isinstance(rec, DataEnd):
        pass


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a recording."""

    type_name: str
    """Schema name, ``pkg/msg/Type``."""
    message_count: int
    """Messages on the topic."""


@dataclass(frozen=True)
class McapInfo:
    """What :func:`inspect` found in a file."""

    path: str
    """The file inspected."""
    complete: bool
    """True when the file has a summary and footer and ``make_reader`` reads it."""
    size_bytes: int
    """File size."""
    profile: str
    """Header profile (``ros2`` for ours); empty when unreadable."""
    start_ns: int
    """Earliest message log time (0 with no messages)."""
    end_ns: int
    """Latest message log time (0 with no messages)."""
    message_count: int
    """All messages."""
    compression: str
    """Chunk compression: zstd, lz4 or none; comma-joined if mixed; empty if no chunks."""
    topics: dict[str, TopicInfo]
    """Topic -> type and count."""
    metadata: dict[str, dict[str, str]]
    """Metadata records, name -> map (the last record wins on a repeated name)."""
    attachments: list[str]
    """Attachment names, in file order."""
    error: str | None = None
    """For an incomplete file: where the linear scan stopped."""

    @property
    def duration_ns(self) -> int:
        """``end_ns - start_ns``."""
        return self.end_ns - self.start_ns

    def topics_of_type(self, type_name: str) -> list[str]:
        """The topics whose messages are ``type_name`` (``pkg/msg/Type``), sorted."""
        return sorted(t for t, ti in self.topics.items() if ti.type_name == type_name)


def _topics_from(
    channels: Mapping[int, Channel], schemas: Mapping[int, Schema], counts: Mapping[int, int],
) -> dict[str, TopicInfo]:
    topics: dict[str, TopicInfo] = {}
    for cid, channel in channels.items():
        schema = schemas.get(channel.schema_id)
        type_name = schema.name if schema is not None else ""
        prev = topics.get(channel.topic)
        count = counts.get(cid, 0) + (prev.message_count if prev else 0)
        topics[channel.topic] = TopicInfo(type_name=type_name, message_count=count)
    return topics


def inspect(path: str | os.PathLike[str]) -> McapInfo:
    """Summarise a recording; never raises for a damaged or unfinished file.

    A complete file is read through its summary (statistics, indexes). Otherwise counts, times
    and records come from a linear scan up to the damage, and ``complete`` is False.
    """
    path = os.fspath(path)
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            header = reader.get_header()
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                raise IncompleteRecordingError("no summary")
            stats = summary.statistics
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            attachments = [a.name for a in reader.iter_attachments()]
            compressions = {ci.compression or "none" for ci in summary.chunk_indexes}
            return McapInfo(
                path=path, complete=True, size_bytes=size, profile=header.profile,
                start_ns=stats.message_start_time if stats.message_count else 0,
                end_ns=stats.message_end_time if stats.message_count else 0,
                message_count=stats.message_count,
                compression=",".join(sorted(compressions)),
                topics=_topics_from(summary.channels, summary.schemas,
                                    stats.channel_message_counts),
                metadata=metadata, attachments=attachments)
        except Exception:  # noqa: BLE001 - any failure means "not complete": scan linearly
            pass
        f.seek(0)
        scan = _linear_scan(f)
    return McapInfo(
        path=path, complete=False, size_bytes=size,
        profile=scan.header.profile if scan.header else "",
        start_ns=scan.start_ns or 0, end_ns=scan.end_ns or 0,
        message_count=sum(scan.counts.values()),
        compression=",".join(sorted(scan.compressions)),
        topics=_topics_from(scan.channels, scan.schemas, scan.counts),
        metadata={m.name: dict(m.metadata) for m in scan.metadata},
        attachments=[a.name for a in scan.attachments],
        error=scan.error or (None if scan.footer else "no footer"))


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
        first = _linear_scan(f, keep_payloads=False)
    if first.header is None:
        raise RecordError(f"{broken_path} is not an MCAP file ({first.error}); nothing to recover")
    if first.header.profile != "ros2":
        raise RecordError(f"{broken_path} is an MCAP file of profile {first.header.profile!r}, "
                          "not a ROS 2 record; recover rewrites ROS 2 records only")
    try:
        open(fixed_path, "xb").close()  # claim the path: never overwrite a file made meanwhile
    except FileExistsError:
        raise RecordError(f"output {fixed_path} already exists; recover never overwrites a file"
                          ) from None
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

    out = RunRecorder(fixed_path, compression=compression, custom_data=custom_data,
                      ros_distro=ros_distro)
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
            second = _linear_scan(f, on_message=copy, keep_payloads=True)
        for a in second.attachments:
            out.add_attachment(a.name, a.data, a.media_type, log_time_ns=a.log_time,
                               create_time_ns=a.create_time)
    finally:
        out.finish()
    return RecoverReport(
        input_complete=first.footer and first.error is None,
        messages_per_topic=counts, metadata_records=copied_metadata,
        attachments=len(second.attachments), error=first.error)


def iter_messages(
    path: str | os.PathLike[str],
    topics: Iterable[str] | None = None,
) -> Iterator[tuple[str, str, int, int, bytes]]:
    """Yield ``(topic, type_name, log_time_ns, publish_time_ns, data)`` in log-time order.

    Needs a complete file (summary and indexes); raises :class:`IncompleteRecordingError`
    otherwise; :func:`recover` it first.
    """
    with open(os.fspath(path), "rb") as f:
        reader = make_reader(f)
        try:
            summary = reader.get_summary()
        except Exception as exc:  # noqa: BLE001 - footer garbage or EOF: unfinished file
            raise IncompleteRecordingError(f"{path}: not a finished MCAP file ({exc})") from exc
        if summary is None:
            raise IncompleteRecordingError(f"{path}: no summary")
        wanted = list(topics) if topics is not None else None
        for schema, channel, message in reader.iter_messages(
                topics=wanted, log_time_order=True):
            yield (channel.topic, schema.name if schema else "", message.log_time,
                   message.publish_time, bytes(message.data))


def require_complete(path: str | os.PathLike[str]) -> McapInfo:
    """The file's :class:`McapInfo` if it is a finished ROS 2 MCAP record, else one clear error.

    Raises :class:`RecordError` for a missing, empty or non-MCAP file and for an MCAP file
    of another profile (not written by espo or rosbag2), :class:`IncompleteRecordingError`
    (naming the fix) for an unfinished one.
    """
    check_input_file(path)
    info = inspect(path)
    if not info.profile and not info.topics:
        raise RecordError(f"{os.fspath(path)} is not an MCAP file ({info.error})")
    if not info.complete:
        raise IncompleteRecordingError(
            f"{path} is incomplete (the recorder was killed?): run "
            f"`espo recover {path} -o FIXED.mcap` first")
    if info.profile != "ros2":
        raise RecordError(f"{os.fspath(path)} is an MCAP file of profile {info.profile!r}, "
                          "not a ROS 2 record (espo and rosbag2 write profile 'ros2')")
    return info


def topics_of_type(path: str | os.PathLike[str], type_name: str) -> list[str]:
    """The topics of a record whose messages are ``type_name`` (``pkg/msg/Type``), sorted.

    Readers find the learner's topics by type, not by a namespace fixed in advance.
    """
    return inspect(path).topics_of_type(type_name)
