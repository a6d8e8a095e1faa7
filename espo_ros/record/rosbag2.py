"""rosbag2's own metadata record, so ``ros2 bag info``/``play`` work on the bare MCAP file.

rosbag2_storage/include/rosbag2_storage/yaml.hpp (jazzy) encode of BagMetadata, as
MCAPStorage::update_metadata writes it (name "rosbag2", key "serialized_metadata").
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import yaml

ROSBAG2_METADATA_NAME = "rosbag2"
"""Metadata record name rosbag2_storage_mcap reads (``metadataIndexes().equal_range``)."""

ROSBAG2_METADATA_VERSION = 9
"""``BagMetadata::version`` on jazzy (rosbag2_storage/bag_metadata.hpp)."""


@dataclass
class TopicState:
    topic: str
    schema_name: str
    message_encoding: str
    qos_yaml: str
    type_hash: str
    count: int = 0


def rosbag2_metadata_node(
    file_name: str,
    topics: Iterable[TopicState],
    start_ns: int,
    end_ns: int,
    message_count: int,
    custom_data: Mapping[str, str],
    ros_distro: str,
) -> dict:
    """BagMetadata as yaml.hpp's ``convert<BagMetadata>::encode`` builds it, for one file."""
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
    return {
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

