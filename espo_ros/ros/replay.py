"""``espo replay``: a record's messages published on ROS 2 in log-time order, as by
``ros2 bag play``."""

from __future__ import annotations

import math
import time
from pathlib import Path

import rclpy
import yaml
from mcap.reader import make_reader
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from espo_ros.contract import DEEP_HISTORY
from espo_ros.record.reader import require_complete
from espo_ros.ros.qos import message_class


def qos_from_metadata(qos_yaml: str):
    """rclpy QoSProfile of the first offered profile (rosbag2's offered_qos_profiles)."""
    profiles = yaml.safe_load(qos_yaml) if qos_yaml else None
    if not profiles:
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


def replay(path: str | Path, rate: float = 1.0, topics: list[str] | None = None,
           loop: bool = False, wait_for_subscribers: float = 0.0, log=print) -> int:
    """Publishes the recorded messages in log-time order, like `ros2 bag play`.

    Returns the number of messages published. ``rate`` scales time (2 = twice as fast;
    0 = as fast as possible). ``wait_for_subscribers`` waits (bounded) until every
    publisher is matched before the first message.
    """
    if rate < 0 or math.isnan(rate):
        raise ValueError(f"--rate {rate} is invalid: expected >= 0 (0 = as fast as possible)")
    require_complete(path)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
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
        pubs = {}
        for cid, ch in channels.items():
            type_name = summary.schemas[ch.schema_id].name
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
                for _, channel, message in make_reader(f).iter_messages(
                        topics=[c.topic for c in channels.values()], log_time_order=True):
                    if first_log is None:
                        first_log = message.log_time
                    if rate > 0:
                        due = start_wall + (message.log_time - first_log) / 1e9 / rate
                        pause = due - time.monotonic()
                        if pause > 0:
                            time.sleep(pause)
                    pubs[channel.id].publish(bytes(message.data))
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
