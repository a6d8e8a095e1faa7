"""ROS-free MCAP recording of runs, readable by rosbag2 (Jazzy), Foxglove and the mcap tools.

The writer only handles bytes (CDR exactly as rclpy serialises it) and integer nanoseconds, like
rosbag2's own ``rosbag2_storage_mcap`` plugin; the recorder node subscribes and hands bytes over.
Compatibility notes live in ``docs/mcap-compat.md``; every rosbag2 detail reproduced here cites the
rosbag2 (jazzy branch) source it was checked against.
"""

from __future__ import annotations

import os
import re
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from types import TracebackType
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
from mcap.writer import CompressionType, Writer

__all__ = [
    "DURATION_INFINITE_NS",
    "DefinitionNotFoundError",
    "IncompleteRecordingError",
    "McapInfo",
    "QosProfile",
    "RecoverReport",
    "RunRecorder",
    "TopicInfo",
    "inspect",
    "iter_messages",
    "qos_profile_yaml",
    "qos_profiles_yaml",
    "recover",
    "ros2_definition_text",
]

ROSBAG2_METADATA_NAME = "rosbag2"
"""Metadata record name rosbag2_storage_mcap reads (``metadataIndexes().equal_range``)."""

ROSBAG2_METADATA_VERSION = 9
"""``BagMetadata::version`` on jazzy (rosbag2_storage/bag_metadata.hpp)."""

DURATION_INFINITE_NS = 9223372036854775807 * 1_000_000_000 + 999_999_999
"""RMW_DURATION_INFINITE ({INT64_MAX s, 999999999 ns}) expressed in nanoseconds."""

_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
    "": CompressionType.NONE,
}

# ---------------------------------------------------------------------------------------------
# Definition text: port of rosbag2_cpp/src/rosbag2_cpp/message_definitions/
# local_message_definition_source.cpp (jazzy), MSG format only.
# ---------------------------------------------------------------------------------------------

# Same patterns as rosbag2. Python's `^` without MULTILINE matches only at the start of the
# text, like std::regex ECMAScript without the multiline flag, so "(?:^|\n)" means line start.
_PACKAGE_TYPENAME_RE = re.compile(r"^([a-zA-Z0-9_]+)/(?:msg/)?([a-zA-Z0-9_]+)$")
_MSG_FIELD_TYPE_RE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
# rosbag2's PRIMITIVE_TYPES plus "wstring": rosbag2 would look for a `<pkg>/wstring.msg`, fail,
# and fall back to IDL for the whole type; we keep ros2msg, which Foxglove and mcap_ros2 parse.
_PRIMITIVE_TYPES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
})
_DELIMITER = "=" * 80 + "\n"
_MAX_RECURSION_DEPTH = 50  # ROSBAG2_CPP_LOCAL_MESSAGE_DEFINITION_SOURCE_MAX_RECURSION_DEPTH


class DefinitionNotFoundError(LookupError):
    """No ``<share>/<pkg>/msg/<Type>.msg`` file exists for a type."""


class IncompleteRecordingError(McapError):
    """The file has no summary/footer (never finished); run :func:`recover` on it."""


def _split_type_name(type_name: str) -> tuple[str, str]:
    match = _PACKAGE_TYPENAME_RE.match(type_name)
    if match is None:
        raise ValueError(
            f"type name {type_name!r} not understood; expected 'pkg/msg/Type' or 'pkg/Type'")
    return match.group(1), match.group(2)


def _schema_name(type_name: str) -> str:
    """Return the ``pkg/msg/Type`` form used for MCAP schema names and rosbag2 topic types."""
    package, name = _split_type_name(type_name)
    return f"{package}/msg/{name}"


def _msg_dependencies(text: str, package_context: str) -> list[str]:
    """Field types of a .msg text, as rosbag2's parse_msg_dependencies finds them.

    rosbag2 keeps them in a std::set<std::string>, so they come back sorted bytewise, not in
    field order; a bare ``Type`` becomes ``<package_context>/Type``.
    """
    deps: set[str] = set()
    for match in _MSG_FIELD_TYPE_RE.finditer(text):
        type_ = match.group(1)
        if type_ in _PRIMITIVE_TYPES:
            continue
        deps.add(type_ if "/" in type_ else f"{package_context}/{type_}")
    return sorted(deps, key=lambda s: s.encode())


def _read_msg_file(package: str, name: str, share_dirs: Sequence[str]) -> str:
    candidates = [os.path.join(d, package, "msg", f"{name}.msg") for d in share_dirs]
    for path in candidates:
        if os.path.isfile(path):
            return _read_text(path)
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    from ament_index_python.packages import (  # noqa: PLC0415 - lazy, keeps import cheap
        PackageNotFoundError,
        get_package_share_directory,
    )
    try:
        path = os.path.join(get_package_share_directory(package), "msg", f"{name}.msg")
    except PackageNotFoundError as exc:
        raise DefinitionNotFoundError(f"{package}/{name}: package not found ({exc})") from exc
    if not os.path.isfile(path):
        raise DefinitionNotFoundError(f"{package}/{name}: no file {path}")
    return _read_text(path)


def _read_text(path: str) -> str:
    # Bytes as on disk (the C++ code reads with an ifstream, no newline translation).
    with open(path, "rb") as f:
        return f.read().decode("utf-8")


def ros2_definition_text(type_name: str, share_dirs: list[str] | None = None) -> str:
    """Return the ``ros2msg`` schema data rosbag2 (Jazzy) writes for ``type_name``.

    The top-level .msg text comes first (verbatim: comments, constants and defaults kept), then
    every dependency once, depth-first in rosbag2's sorted order, each as
    ``"\\n" + "=" * 80 + "\\nMSG: " + name + "\\n" + text`` where ``name`` is the type as written
    in its parent (``std_msgs/Header``; ``P/Type`` for a bare ``Type`` inside package ``P``).

    Args:
        type_name: ``pkg/msg/Type`` or ``pkg/Type``.
        share_dirs: ``<prefix>/share`` directories searched before the ament index.

    Raises:
        ValueError: the type name is malformed (services are not supported).
        DefinitionNotFoundError: a .msg file is missing (rosbag2 would fall back to IDL).
    """
    dirs = list(share_dirs or [])
    cache: dict[str, tuple[str, list[str]]] = {}
    seen: set[str] = set()

    def load(name: str) -> tuple[str, list[str]]:
        if name not in cache:
            package, short = _split_type_name(name)
            text = _read_msg_file(package, short, dirs)
            cache[name] = (text, _msg_dependencies(text, package))
        return cache[name]

    def append_recursive(name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(
                f"Reached max recursion depth resolving definition of {type_name}")
        text, deps = load(name)
        parts = [text]
        for dep in deps:
            if dep not in seen:
                seen.add(dep)
                parts.append("\n" + _DELIMITER + "MSG: " + dep + "\n")
                parts.append(append_recursive(dep, depth - 1))
        return "".join(parts)

    return append_recursive(type_name, _MAX_RECURSION_DEPTH)


# ---------------------------------------------------------------------------------------------
# QoS: rosbag2_storage/src/rosbag2_storage/qos.cpp (jazzy), version 9 encoding: policies as the
# rmw_qos_*_policy_to_str strings (rmw/src/qos_string_conversions.c), durations as {sec, nsec}.
# ---------------------------------------------------------------------------------------------

# rmw enum value -> string, so rclpy's IntEnum policies (same values as rmw) are accepted too.
_HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
_RELIABILITY = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown",
                4: "best_available"}
_DURABILITY = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown",
               4: "best_available"}
_LIVELINESS = {0: "system_default", 1: "automatic", 3: "manual_by_topic", 4: "unknown",
               5: "best_available"}


def _policy(value: str | int, table: dict[int, str], what: str) -> str:
    if isinstance(value, int):
        if value not in table:
            raise ValueError(f"unknown {what} policy value {value}; known: {sorted(table)}")
        return table[value]
    name = value.lower()
    if name not in table.values():
        raise ValueError(f"unknown {what} policy {value!r}; known: {sorted(table.values())}")
    return name


def _duration(value: int | tuple[int, int], what: str) -> tuple[int, int]:
    if isinstance(value, tuple):
        sec, nsec = value
    else:
        if value < 0:
            raise ValueError(f"{what} must be >= 0 ns, got {value}")
        sec, nsec = divmod(value, 1_000_000_000)
    return int(sec), int(nsec)


@dataclass(frozen=True)
class QosProfile:
    """One offered QoS profile, as rosbag2 stores it in ``offered_qos_profiles``."""

    reliability: str | int = "reliable"
    """rmw reliability: reliable, best_effort, system_default, best_available (or rmw int)."""
    durability: str | int = "volatile"
    """rmw durability: volatile, transient_local, system_default, best_available (or rmw int)."""
    history: str | int = "keep_last"
    """rmw history: keep_last, keep_all, system_default (or rmw int)."""
    depth: int = 10
    """History depth (written whatever the history kind, as rosbag2 does)."""
    deadline: int | tuple[int, int] = 0
    """Deadline in ns or (sec, nsec); 0 = RMW_DURATION_UNSPECIFIED."""
    lifespan: int | tuple[int, int] = 0
    """Lifespan in ns or (sec, nsec); 0 = unspecified."""
    liveliness: str | int = "system_default"
    """rmw liveliness: system_default, automatic, manual_by_topic, best_available (or rmw int)."""
    liveliness_lease_duration: int | tuple[int, int] = 0
    """Liveliness lease duration in ns or (sec, nsec); 0 = unspecified."""
    avoid_ros_namespace_conventions: bool = False
    """Passed through as-is."""

    def to_yaml_item(self) -> str:
        """Return this profile as one item of yaml-cpp's block sequence (``- history: ...``)."""
        if self.depth < 0:
            raise ValueError(f"depth must be >= 0, got {self.depth}")
        lines = [
            f"history: {_policy(self.history, _HISTORY, 'history')}",
            f"depth: {int(self.depth)}",
            f"reliability: {_policy(self.reliability, _RELIABILITY, 'reliability')}",
            f"durability: {_policy(self.durability, _DURABILITY, 'durability')}",
        ]
        for key, value in (("deadline", self.deadline), ("lifespan", self.lifespan)):
            sec, nsec = _duration(value, key)
            lines += [f"{key}:", f"  sec: {sec}", f"  nsec: {nsec}"]
        lines.append(f"liveliness: {_policy(self.liveliness, _LIVELINESS, 'liveliness')}")
        sec, nsec = _duration(self.liveliness_lease_duration, "liveliness_lease_duration")
        lines += ["liveliness_lease_duration:", f"  sec: {sec}", f"  nsec: {nsec}"]
        lines.append(
            "avoid_ros_namespace_conventions: "
            + ("true" if self.avoid_ros_namespace_conventions else "false"))
        return "- " + "\n  ".join(lines)


def qos_profiles_yaml(profiles: Sequence[QosProfile]) -> str:
    """Serialise several offered profiles (one per publisher) like rosbag2's
    ``serialize_rclcpp_qos_vector`` (YAML::Dump of a block sequence, no trailing newline)."""
    if not profiles:
        return "[]"
    return "\n".join(p.to_yaml_item() for p in profiles)


def qos_profile_yaml(
    reliability: str | int = "reliable",
    durability: str | int = "volatile",
    history: str | int = "keep_last",
    depth: int = 10,
    *,
    deadline: int | tuple[int, int] = 0,
    lifespan: int | tuple[int, int] = 0,
    liveliness: str | int = "system_default",
    liveliness_lease_duration: int | tuple[int, int] = 0,
    avoid_ros_namespace_conventions: bool = False,
) -> str:
    """Return the ``offered_qos_profiles`` channel metadata for one publisher.

    Policies are rmw strings (``"reliable"``, ``"transient_local"``, ...) or rmw/rclpy enum
    ints; durations are ns or ``(sec, nsec)``. The result is a one-item YAML list in rosbag2
    Jazzy's version-9 form, e.g. ``- history: keep_last\\n  depth: 10\\n  reliability: ...``.
    """
    return qos_profiles_yaml([QosProfile(
        reliability=reliability, durability=durability, history=history, depth=depth,
        deadline=deadline, lifespan=lifespan, liveliness=liveliness,
        liveliness_lease_duration=liveliness_lease_duration,
        avoid_ros_namespace_conventions=avoid_ros_namespace_conventions,
    )])


# ---------------------------------------------------------------------------------------------
# rosbag2 metadata record: rosbag2_storage/include/rosbag2_storage/yaml.hpp (jazzy) encode of
# BagMetadata, as MCAPStorage::update_metadata writes it (name "rosbag2", key
# "serialized_metadata").
# ---------------------------------------------------------------------------------------------

@dataclass
class _TopicState:
    topic: str
    schema_name: str
    message_encoding: str
    qos_yaml: str
    type_hash: str
    count: int = 0


def _rosbag2_metadata_yaml(
    file_name: str,
    topics: Iterable[_TopicState],
    start_ns: int,
    end_ns: int,
    message_count: int,
    custom_data: Mapping[str, str],
    ros_distro: str,
) -> str:
    duration = max(0, end_ns - start_ns) if message_count else 0
    starting = start_ns if message_count else 0
    topics_with_count = []
    for t in topics:
        try:
            qos = yaml.safe_load(t.qos_yaml) if t.qos_yaml else []
        except yaml.YAMLError:
            qos = []
        topics_with_count.append({
            "topic_metadata": {
                "name": t.topic,
                "type": t.schema_name,
                "serialization_format": t.message_encoding,
                # version >= 9: a YAML sequence, not the string form of older versions.
                "offered_qos_profiles": qos or [],
                "type_description_hash": t.type_hash,
            },
            "message_count": t.count,
        })
    node = {
        "version": ROSBAG2_METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": starting},
        "message_count": message_count,
        "topics_with_message_count": topics_with_count,
        # MCAP chunk compression is invisible to rosbag2; these name rosbag2's own
        # (file/message) compression, which we do not use. "message" would make it throw.
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{
            "path": file_name,
            "starting_time": {"nanoseconds_since_epoch": starting},
            "duration": {"nanoseconds": duration},
            "message_count": message_count,
        }],
        "custom_data": dict(custom_data),
        "ros_distro": ros_distro,
    }
    return yaml.safe_dump(node, sort_keys=False, default_flow_style=False)


# ---------------------------------------------------------------------------------------------
# Writer
# ---------------------------------------------------------------------------------------------

class RunRecorder:
    """MCAP writer for one run; use as a context manager so the file is always finished.

    Schemas are written once per type (``pkg/msg/Type``, encoding ``ros2msg``), channels use
    message encoding ``cdr`` and carry ``offered_qos_profiles`` (and ``topic_type_hash`` when
    known). On :meth:`finish` a ``rosbag2`` metadata record with per-topic counts is written
    before the summary, so ``ros2 bag info``/``play`` work on the bare file.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_size: int = 1024 * 1024,
        compression: str = "zstd",
        metadata: dict[str, dict[str, str]] | None = None,
        share_dirs: list[str] | None = None,
        custom_data: dict[str, str] | None = None,
        ros_distro: str | None = None,
    ) -> None:
        """Open ``path`` for writing and write the header (profile ``ros2``).

        Args:
            path: output .mcap file (overwritten).
            chunk_size: uncompressed bytes after which a chunk is written.
            compression: ``"zstd"``, ``"lz4"`` or ``"none"``.
            metadata: records written right away, name -> {key: value}.
            share_dirs: extra ``<prefix>/share`` dirs for .msg lookup (before the ament index).
            custom_data: rosbag2 ``custom_data`` (string map) for the rosbag2 record.
            ros_distro: rosbag2 ``ros_distro``; defaults to $ROS_DISTRO or ``"jazzy"``.
        """
        if compression not in _COMPRESSION:
            raise ValueError(f"unknown compression {compression!r}; known: zstd, lz4, none")
        if chunk_size <= 0:
            raise ValueError(f"chunk_size must be > 0, got {chunk_size}")
        self.path = os.fspath(path)
        self._share_dirs = list(share_dirs or [])
        self._custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._ros_distro = ros_distro or os.environ.get("ROS_DISTRO") or "jazzy"
        self._schemas: dict[str, int] = {}
        self._channels: dict[int, _TopicState] = {}
        self._topic_ids: dict[str, int] = {}
        self._start_ns = 0
        self._end_ns = 0
        self._count = 0
        self._finished = False
        self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in finish()
        try:
            self._writer = Writer(
                self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression])
            self._writer.start(profile="ros2", library="espo_ros.recording")
            for name, data in (metadata or {}).items():
                self.add_metadata(name, data)
        except BaseException:
            self._file.close()
            raise

    # -- context manager ------------------------------------------------------------------
    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        # Finish even on error: a finished file with what was recorded beats a broken one.
        self.finish()

    # -- properties -----------------------------------------------------------------------
    @property
    def finished(self) -> bool:
        """True once :meth:`finish` has run."""
        return self._finished

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written so far, per topic."""
        return {t.topic: t.count for t in self._channels.values()}

    def _check_open(self) -> None:
        if self._finished:
            raise RuntimeError(f"recording {self.path} is already finished")

    # -- registration ---------------------------------------------------------------------
    def add_channel(
        self,
        topic: str,
        type_name: str,
        qos_yaml: str,
        type_hash: str | None = None,
        *,
        definition: str | None = None,
    ) -> int:
        """Register ``topic`` with message type ``type_name``; return its channel id.

        Args:
            topic: ROS topic name.
            type_name: ``pkg/msg/Type`` (``pkg/Type`` accepted).
            qos_yaml: ``offered_qos_profiles`` YAML (see :func:`qos_profile_yaml`).
            type_hash: ``RIHS01_...`` type hash, stored as ``topic_type_hash`` when given.
            definition: schema text; default :func:`ros2_definition_text` of ``type_name``.
        """
        self._check_open()
        schema_name = _schema_name(type_name)
        if topic in self._topic_ids:
            channel_id = self._topic_ids[topic]
            if self._channels[channel_id].schema_name != schema_name:
                raise ValueError(
                    f"topic {topic} already registered with type "
                    f"{self._channels[channel_id].schema_name}, not {schema_name}")
            return channel_id
        yaml.safe_load(qos_yaml)  # malformed QoS YAML crashes `ros2 bag play`: fail here
        if schema_name not in self._schemas:
            text = definition if definition is not None else ros2_definition_text(
                schema_name, self._share_dirs)
            self._schemas[schema_name] = self._writer.register_schema(
                name=schema_name, encoding="ros2msg", data=text.encode("utf-8"))
        metadata = {"offered_qos_profiles": qos_yaml}
        if type_hash:
            metadata["topic_type_hash"] = type_hash
        return self._register(topic, schema_name, self._schemas[schema_name], "cdr", metadata)

    def _register(
        self, topic: str, schema_name: str, schema_id: int, message_encoding: str,
        metadata: dict[str, str],
    ) -> int:
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding=message_encoding, schema_id=schema_id,
            metadata=metadata)
        self._channels[channel_id] = _TopicState(
            topic=topic, schema_name=schema_name, message_encoding=message_encoding,
            qos_yaml=metadata.get("offered_qos_profiles", ""),
            type_hash=metadata.get("topic_type_hash", ""))
        self._topic_ids[topic] = channel_id
        return channel_id

    def _add_raw_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Register a schema verbatim (used by :func:`recover`)."""
        schema_id = self._writer.register_schema(name=name, encoding=encoding, data=data)
        self._schemas.setdefault(name, schema_id)
        return schema_id

    # -- data -----------------------------------------------------------------------------
    def write(self, channel_id: int, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Append one message (CDR bytes) with receive (log) and source (publish) times in ns."""
        self._check_open()
        state = self._channels.get(channel_id)
        if state is None:
            raise KeyError(f"unknown channel id {channel_id}")
        if log_time_ns < 0 or publish_time_ns < 0:
            raise ValueError(
                f"times must be >= 0 ns, got log {log_time_ns}, publish {publish_time_ns}")
        self._writer.add_message(
            channel_id=channel_id, log_time=int(log_time_ns), data=bytes(data),
            publish_time=int(publish_time_ns))
        state.count += 1
        if self._count == 0:
            self._start_ns = self._end_ns = int(log_time_ns)
        else:
            self._start_ns = min(self._start_ns, int(log_time_ns))
            self._end_ns = max(self._end_ns, int(log_time_ns))
        self._count += 1

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a metadata record (string map); ``rosbag2`` is reserved for :meth:`finish`."""
        self._check_open()
        if name == ROSBAG2_METADATA_NAME:
            raise ValueError(f"metadata name {name!r} is reserved for the rosbag2 record")
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self._file.flush()  # records outside chunks: hand them to the OS now, chunk stays open

    def add_attachment(
        self,
        name: str,
        data: bytes,
        media_type: str,
        *,
        log_time_ns: int | None = None,
        create_time_ns: int | None = None,
    ) -> None:
        """Write an attachment (e.g. a checkpoint) and hand it to the OS; times default to now.

        Attachments sit outside chunks, so this does not close the open chunk; call
        :meth:`flush_and_fsync` to make it survive a power loss too.
        """
        self._check_open()
        now = time.time_ns()
        self._writer.add_attachment(
            create_time=now if create_time_ns is None else int(create_time_ns),
            log_time=now if log_time_ns is None else int(log_time_ns),
            name=name, media_type=media_type, data=bytes(data))
        self._file.flush()  # a checkpoint should survive a crash of this process at once

    def flush(self) -> None:
        """Write the open chunk (mcap >= 1.6 ``Writer.flush``) and flush Python's buffer."""
        self._check_open()
        self._writer.flush()

    def flush_and_fsync(self) -> None:
        """:meth:`flush`, then ``fsync`` so flushed chunks survive a power loss."""
        self.flush()
        os.fsync(self._file.fileno())

    def finish(self) -> None:
        """Write the rosbag2 metadata record, the summary and the footer; close. Idempotent."""
        if self._finished:
            return
        self._finished = True
        try:
            serialized = _rosbag2_metadata_yaml(
                os.path.basename(self.path), self._channels.values(), self._start_ns,
                self._end_ns, self._count, self._custom_data, self._ros_distro)
            self._writer.add_metadata(
                ROSBAG2_METADATA_NAME, {"serialized_metadata": serialized})
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()


# ---------------------------------------------------------------------------------------------
# Reading: linear scan (tolerates truncation), inspect, recover, iter_messages
# ---------------------------------------------------------------------------------------------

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
    if os.path.abspath(broken_path) == os.path.abspath(fixed_path):
        raise ValueError("recover needs a different output path")
    # Pass 1 reads schemas/channels/metadata (no payloads kept); pass 2 streams messages, so a
    # large file never sits in memory.
    with open(broken_path, "rb") as f:
        first = _linear_scan(f, keep_payloads=False)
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
