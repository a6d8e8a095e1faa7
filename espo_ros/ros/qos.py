"""The contract's QoS profiles (plain data) as rclpy QoS profiles, and back."""

from __future__ import annotations

import importlib

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from espo_ros import contract
from espo_ros.contract import QosProfile

_HISTORY = {"keep_last": HistoryPolicy.KEEP_LAST, "keep_all": HistoryPolicy.KEEP_ALL,
            "system_default": HistoryPolicy.SYSTEM_DEFAULT}
_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE,
                "best_effort": ReliabilityPolicy.BEST_EFFORT,
                "system_default": ReliabilityPolicy.SYSTEM_DEFAULT,
                "best_available": ReliabilityPolicy.BEST_AVAILABLE}
_DURABILITY = {"volatile": DurabilityPolicy.VOLATILE,
               "transient_local": DurabilityPolicy.TRANSIENT_LOCAL,
               "system_default": DurabilityPolicy.SYSTEM_DEFAULT,
               "best_available": DurabilityPolicy.BEST_AVAILABLE}


def rclpy_qos(profile: QosProfile, min_depth: int = 0) -> QoSProfile:
    """rclpy's QoSProfile of a contract profile (string or rmw-int policies).

    History, depth, reliability and durability: what the contract's profiles set (deadline,
    lifespan and liveliness stay rclpy's defaults, as the contract leaves them unspecified).

    ``min_depth`` deepens the history of a subscriber that must not drop (depth is not part
    of QoS matching, so a deeper reader still matches every writer).
    """
    def policy(value, table, enum):
        return enum(value) if isinstance(value, int) else table[value]

    return QoSProfile(history=policy(profile.history, _HISTORY, HistoryPolicy),
                      depth=max(int(profile.depth), min_depth),
                      reliability=policy(profile.reliability, _RELIABILITY, ReliabilityPolicy),
                      durability=policy(profile.durability, _DURABILITY, DurabilityPolicy))


def offered_profile(qos: QoSProfile) -> QosProfile:
    """What one publisher offers (rclpy QoSProfile), as the contract's plain data."""
    def ns(duration) -> int:
        return int(duration.nanoseconds) if duration.nanoseconds > 0 else 0

    return QosProfile(reliability=int(qos.reliability), durability=int(qos.durability),
                      history=int(qos.history), depth=int(qos.depth),
                      deadline=ns(qos.deadline), lifespan=ns(qos.lifespan),
                      liveliness=int(qos.liveliness),
                      liveliness_lease_duration=ns(qos.liveliness_lease_duration),
                      avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions))


def message_class(type_name: str) -> type:
    """``espo_msgs/msg/StepBatch`` -> the generated class (imported by name)."""
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


STEP_QOS = rclpy_qos(contract.STEP_QOS)
LATCHED_QOS = rclpy_qos(contract.LATCHED_QOS)
STATS_QOS = rclpy_qos(contract.STATS_QOS)
DIAGNOSTICS_QOS = rclpy_qos(contract.DIAGNOSTICS_QOS)
MARKERS_QOS = rclpy_qos(contract.MARKERS_QOS)
