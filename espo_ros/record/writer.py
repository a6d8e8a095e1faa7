"""ROS-free MCAP writer of runs, readable by rosbag2 (Jazzy), Foxglove and the mcap tools.

The writer only handles bytes (CDR as it arrived from DDS, or as espo_ros/wire/cdr.py encodes
it) and integer nanoseconds, like rosbag2's own ``rosbag2_storage_mcap`` plugin; the recorder node
subscribes and hands bytes over.
Compatibility notes live in ``docs/recording.md``; every rosbag2 detail reproduced here cites the
rosbag2 (jazzy branch) source it was checked against.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from types import TracebackType
from typing import IO

import yaml
from mcap.writer import CompressionType, Writer

from espo_ros.record.definitions import ros2_definition_text, schema_type_name
from espo_ros.record.rosbag2 import ROSBAG2_METADATA_NAME, TopicState, rosbag2_metadata_node

_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
    "": CompressionType.NONE,
}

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
        self._channels: dict[int, TopicState] = {}
        self._topic_ids: dict[str, int] = {}
        self._start_ns = 0
        self._end_ns = 0
        self._count = 0
        self._finished = False
        self.rosbag2_node: dict | None = None
        """The file's BagMetadata (rosbag2 record), set by :meth:`finish`."""
        # Created exclusively: a second writer of one name is refused (FileExistsError) and
        # never truncates the first one's file.
        self._file: IO[bytes] = open(self.path, "xb")  # noqa: SIM115 - closed in finish()
        try:
            self._writer = Writer(
                self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression])
            self._writer.start(profile="ros2", library="espo_ros.record.writer")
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
        schema_name = schema_type_name(type_name)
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
        self._channels[channel_id] = TopicState(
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
            self.rosbag2_node = rosbag2_metadata_node(
                os.path.basename(self.path), self._channels.values(), self._start_ns,
                self._end_ns, self._count, self._custom_data, self._ros_distro)
            serialized = yaml.safe_dump(self.rosbag2_node, sort_keys=False,
                                        default_flow_style=False)
            self._writer.add_metadata(
                ROSBAG2_METADATA_NAME, {"serialized_metadata": serialized})
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()

