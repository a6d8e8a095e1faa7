"""The sim node's scene markers as visualization_msgs/MarkerArray (what they show:
espo_ros.envs.scene_markers).

Published as CDR bytes written here (MarkerBytes), not as rclpy messages: filling 14 Marker
objects through rclpy's checked setters and converting them to C took 1.7 ms a publish on
a loaded machine (bench/results/markers_cost.md). Between publishes only the stamps, poses,
colours and the text change, so the geoms' bytes are written once and patched in place.
``marker_msg`` builds the same as an rclpy message (tests compare the two byte for byte).
"""

from __future__ import annotations

import struct

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker, MarkerArray

from espo_ros.contract import SIM_MARKERS
from espo_ros.envs.scene import unwrap_mujoco
from espo_ros.envs.scene_markers import FRAME, MarkerSpec, SceneMarkers
from espo_ros.ros.convert import diagnostic_msg
from espo_ros.ros.qos import MARKERS_QOS

_SHAPES = {"cube": Marker.CUBE, "sphere": Marker.SPHERE, "cylinder": Marker.CYLINDER,
           "triangles": Marker.TRIANGLE_LIST, "text": Marker.TEXT_VIEW_FACING}


def marker_msg(spec: MarkerSpec, stamp: Time) -> Marker:
    """``spec`` as an rclpy Marker."""
    m = Marker()
    m.header.frame_id = FRAME
    m.ns, m.id, m.type, m.action = spec.ns, spec.id, _SHAPES[spec.shape], Marker.ADD
    m.scale.x, m.scale.y, m.scale.z = (float(v) for v in spec.scale)
    if spec.points is not None:
        m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in spec.points]
    m.header.stamp = stamp
    p, q = m.pose.position, m.pose.orientation
    p.x, p.y, p.z = (float(v) for v in spec.position)
    q.w, q.x, q.y, q.z = (float(v) for v in spec.quaternion)  # MuJoCo's w first, ROS's last
    c = m.color
    c.r, c.g, c.b, c.a = (float(v) for v in spec.rgba)
    m.text = spec.text
    return m


_STAMP, _POSE, _COLOUR = struct.Struct("<iI"), struct.Struct("<7d"), struct.Struct("<4f")


class _Cdr:
    """Little-endian plain CDR (what rmw_fastrtps writes for ROS 2): each primitive aligned
    to its size, counted from after the 4-byte encapsulation header."""

    def __init__(self, data: bytes = b"\x00\x01\x00\x00"):
        self.b = bytearray(data)

    def align(self, n: int) -> int:
        self.b += bytes(-(len(self.b) - 4) % n)
        return len(self.b)

    def pack(self, fmt: str, size: int, *values) -> int:
        at = self.align(size)
        self.b += struct.pack("<" + fmt, *values)
        return at

    def string(self, text: str) -> None:
        data = text.encode() + b"\0"
        self.pack("I", 4, len(data))
        self.b += data


def write_marker(w: _Cdr, spec: MarkerSpec, sec: int, nanosec: int,
                 upto_text: bool = False) -> tuple[int, int, int]:
    """Appends one Marker (Marker.msg's field order), or its fields before ``text``;
    returns where its stamp, pose and colour are, to patch them later."""
    stamp = w.pack("iI", 4, sec, nanosec)
    w.string(FRAME)
    w.string(spec.ns)
    w.pack("iii", 4, spec.id, _SHAPES[spec.shape], Marker.ADD)
    (x, y, z), (qw, qx, qy, qz) = spec.position, spec.quaternion
    pose = w.pack("7d", 8, x, y, z, qx, qy, qz, qw)
    w.pack("3d", 8, *spec.scale)
    colour = w.pack("4f", 4, *spec.rgba)
    w.pack("iI?", 4, 0, 0, False)  # lifetime 0 (forever: replaced by the next), frame_locked
    points = spec.points if spec.points is not None else ()
    w.pack("I", 4, len(points))
    if len(points):
        w.align(8)
        w.b += np.ascontiguousarray(points, dtype="<f8").tobytes()
    w.pack("I", 4, 0)  # colors
    w.string("")  # texture_resource
    w.pack("iI", 4, 0, 0)  # texture: header stamp, frame_id, format, data
    w.string("")
    w.string("")
    w.pack("II", 4, 0, 0)  # texture data; uv_coordinates
    if not upto_text:
        w.string(spec.text)
        _after_text(w)
    return stamp, pose, colour


def _after_text(w: _Cdr) -> None:
    w.string("")  # mesh_resource
    w.string("")  # mesh_file: filename, data
    w.pack("I?", 4, 0, False)  # mesh_file data; mesh_use_embedded_materials


_TAIL = _Cdr(b"\x00" * 4)
_after_text(_TAIL)
_TAIL = bytes(_TAIL.b[4:])  # the same bytes wherever it starts, 4-aligned


class MarkerBytes:
    """A MarkerArray's CDR bytes for markers like ``template`` (geoms, then the text last):
    written once, then stamps, poses and colours are copied into place and the text, whose
    bytes end the array, is appended."""

    def __init__(self, template: list[MarkerSpec]):
        if not template or template[-1].shape != "text":
            raise ValueError("MarkerBytes needs the geoms' markers and the text marker last")
        self.head = _Cdr()
        self.head.pack("I", 4, len(template))
        self.slots = [write_marker(self.head, s, 0, 0, upto_text=i == len(template) - 1)
                      for i, s in enumerate(template)]

    def encode(self, poses: np.ndarray, rgba: np.ndarray, text: MarkerSpec, sec: int,
               nanosec: int) -> bytes:
        """``poses`` (x, y, z, qx, qy, qz, qw) and ``rgba`` rows of the geom markers (as
        SceneMarkers.state gives them), then the text marker."""
        (x, y, z), (qw, qx, qy, qz) = text.position, text.quaternion
        pose_bytes = np.ascontiguousarray(poses, dtype="<f8").tobytes() + _POSE.pack(
            x, y, z, qx, qy, qz, qw)
        colour_bytes = np.ascontiguousarray(rgba, dtype="<f4").tobytes() + _COLOUR.pack(
            *text.rgba)
        stamp_bytes = _STAMP.pack(sec, nanosec)
        buf = self.head.b
        for k, (stamp, pose, colour) in enumerate(self.slots):
            buf[stamp:stamp + 8] = stamp_bytes
            buf[pose:pose + 56] = pose_bytes[56 * k:56 * k + 56]
            buf[colour:colour + 16] = colour_bytes[16 * k:16 * k + 16]
        data = text.text.encode() + b"\0"
        pad = -(len(buf) + len(data)) % 4  # from the payload's start, after the length
        return b"".join((buf, struct.pack("<I", len(data)), data, bytes(pad), _TAIL))


class MarkerPublisher:
    """Publishes env ``index`` of ``vector_env`` on sim/markers at ``rate_hz`` of sim time.

    With a session's first markers it says on /diagnostics (node.diag_pub, level OK) which
    env they show, so a record's diagnostics name it too."""

    def __init__(self, node, vector_env, index: int, rate_hz: float, cost_limit: float):
        env = vector_env.envs[index]
        model, data = unwrap_mujoco(env)
        self.scene = SceneMarkers(env, model, data, rate_hz, cost_limit)
        self.index, self.node = index, node
        self.publisher = node.create_publisher(MarkerArray, SIM_MARKERS, MARKERS_QOS)
        self.encoder: MarkerBytes | None = None  # at the first publish
        self.announce = True

    def announce_once(self) -> None:
        self.announce = False
        env = self.index + self.node.params.env_index_offset
        self.node.diag_pub.publish(diagnostic_msg(
            f"{self.node.sim_id}: markers", self.node.sim_id,
            f"env {env} on {self.publisher.topic_name} at {self.scene.rate_hz:g} Hz of sim "
            f"time, frame {FRAME}", {"env": env, "rate_hz": self.scene.rate_hz,
                                     "cost_limit": self.scene.cost_limit},
            self.node.get_clock().now().to_msg(), level=DiagnosticStatus.OK))

    def after_step(self, first: int, step, sim_time_ns: int) -> None:
        """After a step of envs first.. (``step`` a VectorStep): counts the env's step and
        publishes its markers when due; nothing when the env is not in the step's group."""
        i = self.index - first
        if not 0 <= i < len(step.rewards):
            return
        if not self.scene.after_step(float(step.rewards[i]), float(step.costs[i]),
                                     bool(step.terminated[i] or step.truncated[i]),
                                     sim_time_ns):
            return
        if self.encoder is None:
            self.encoder = MarkerBytes(self.scene.markers())
        sec, nanosec = divmod(sim_time_ns, 1_000_000_000)
        self.publisher.publish(self.encoder.encode(*self.scene.state(), sec, nanosec))
        if self.announce:
            self.announce_once()

    def reset(self) -> None:
        """The env was reset: a new episode."""
        self.scene.tally.restart()
        self.announce = True
