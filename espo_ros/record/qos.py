"""QoS profiles as rosbag2 stores them in a channel's ``offered_qos_profiles``.

rosbag2_storage/src/rosbag2_storage/qos.cpp (jazzy), version 9 encoding: policies as the
rmw_qos_*_policy_to_str strings (rmw/src/qos_string_conversions.c), durations as {sec, nsec}.
The profiles themselves are the contract's plain data (:class:`espo_ros.contract.QosProfile`).
"""

from __future__ import annotations

from collections.abc import Sequence

from espo_ros.contract import QosProfile

DURATION_INFINITE_NS = 9223372036854775807 * 1_000_000_000 + 999_999_999
"""RMW_DURATION_INFINITE ({INT64_MAX s, 999999999 ns}) expressed in nanoseconds."""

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



def qos_yaml_item(profile: QosProfile) -> str:
    """One profile as one item of yaml-cpp's block sequence (``- history: ...``)."""
    if profile.depth < 0:
        raise ValueError(f"depth must be >= 0, got {profile.depth}")
    lines = [
        f"history: {_policy(profile.history, _HISTORY, 'history')}",
        f"depth: {int(profile.depth)}",
        f"reliability: {_policy(profile.reliability, _RELIABILITY, 'reliability')}",
        f"durability: {_policy(profile.durability, _DURABILITY, 'durability')}",
    ]
    for key, value in (("deadline", profile.deadline), ("lifespan", profile.lifespan)):
        sec, nsec = _duration(value, key)
        lines += [f"{key}:", f"  sec: {sec}", f"  nsec: {nsec}"]
    lines.append(f"liveliness: {_policy(profile.liveliness, _LIVELINESS, 'liveliness')}")
    sec, nsec = _duration(profile.liveliness_lease_duration, "liveliness_lease_duration")
    lines += ["liveliness_lease_duration:", f"  sec: {sec}", f"  nsec: {nsec}"]
    lines.append(
        "avoid_ros_namespace_conventions: "
        + ("true" if profile.avoid_ros_namespace_conventions else "false"))
    return "- " + "\n  ".join(lines)


def qos_profiles_yaml(profiles: Sequence[QosProfile]) -> str:
    """Serialise several offered profiles (one per publisher) like rosbag2's
    ``serialize_rclcpp_qos_vector`` (YAML::Dump of a block sequence, no trailing newline)."""
    if not profiles:
        return "[]"
    return "\n".join(qos_yaml_item(p) for p in profiles)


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

