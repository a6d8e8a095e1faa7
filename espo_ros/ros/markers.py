"""The sim node's scene markers as visualization_msgs/MarkerArray (what they show:
espo_ros.envs.scene_markers)."""

from __future__ import annotations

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


def marker_msg(spec: MarkerSpec, stamp: Time, marker: Marker | None = None) -> Marker:
    """``spec`` as a Marker (into ``marker`` when given: only poses, colours and the text
    change between steps, so the sim node refills the same messages)."""
    m = marker if marker is not None else Marker()
    if marker is None:  # what never changes for one geom: set once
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
        self.array = MarkerArray()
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
        specs = self.scene.after_step(float(step.rewards[i]), float(step.costs[i]),
                                      bool(step.terminated[i] or step.truncated[i]),
                                      sim_time_ns)
        if specs is None:
            return
        sec, nanosec = divmod(sim_time_ns, 1_000_000_000)
        stamp = Time(sec=sec, nanosec=nanosec)
        if len(self.array.markers) != len(specs):  # first time: build the messages
            self.array.markers = [marker_msg(s, stamp) for s in specs]
        else:
            for spec, m in zip(specs, self.array.markers):
                marker_msg(spec, stamp, m)
        self.publisher.publish(self.array)
        if self.announce:
            self.announce_once()

    def reset(self) -> None:
        """The env was reset: a new episode."""
        self.scene.tally.restart()
        self.announce = True
