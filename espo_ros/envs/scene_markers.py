"""What the sim node's markers (visualization_msgs/MarkerArray) show of one env, ROS-free.

Each visible geom (espo_ros.envs.scene) becomes one marker description at its MuJoCo world
pose, plus a text above the robot with the episode's running reward and cost against the
limit. espo_ros.ros.markers turns the descriptions into messages; the rate gate decides in
sim time which steps publish.

Shapes (RViz and Foxglove draw sizes as full extents; MuJoCo's are half-sizes):
  box -> CUBE (2 * size), sphere/ellipsoid -> SPHERE (2 * size), cylinder -> CYLINDER
  (2r, 2r, 2 * half-length, axis along the geom's z, as MuJoCo's), capsule -> a CYLINDER at
  the geom's pose plus two SPHEREs at its ends (no viewer has a capsule primitive), mesh ->
  TRIANGLE_LIST in the geom's frame, plane -> a thin CUBE (PLANE_THICKNESS) centred on the
  plane: MuJoCo's size 0 means infinite, drawn PLANE_HALF_EXTENT wide. Height fields are
  left out (no built-in task has one).

Namespaces: floor, robot, goal, hazards, vase (the navigation world's names), episode (the
text); a geom's marker ids are 3 * geom index + part (0 the shape, 1 and 2 a capsule's
ends at -/+ half-length along its z), so a consumer finds the geom of each marker.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from espo_ros.envs.nav.env import HAZARD_SIZE
from espo_ros.envs.scene import geom_views, mesh_triangles

FRAME = "world"
"""The fixed frame of every marker: MuJoCo's world frame (z up, metres)."""
PLANE_HALF_EXTENT = 10.0  # metres: an infinite MuJoCo plane (size 0) drawn 20 m wide
PLANE_THICKNESS = 0.001  # metres: a plane drawn as a CUBE this thick, centred on it
TEXT_HEIGHT = 0.15  # metres: the text's capital height (Marker.scale.z)
TEXT_ABOVE = 0.8  # metres above the robot's root body
PARTS = 3  # marker ids per geom (a capsule's shape and two ends)

# Safety-Gymnasium's object colours (safety_gymnasium/assets/color.py, COLOR: goal green,
# vase cyan, hazard blue, 'red'); the navigation world here has no render colours. A hazard
# the robot is inside (cost 1) is drawn red, which Safety-Gymnasium does not do.
GOAL_RGBA = (0.0, 1.0, 0.0, 0.5)
VASE_RGBA = (0.0, 1.0, 1.0, 1.0)
HAZARD_RGBA = (0.0, 0.0, 1.0, 0.5)
HAZARD_INSIDE_RGBA = (1.0, 0.0, 0.0, 0.8)
TEXT_RGBA = (1.0, 1.0, 1.0, 1.0)
TEXT_OVER_RGBA = (1.0, 0.0, 0.0, 1.0)  # the episode's cost is above the limit


@dataclass
class MarkerSpec:
    """One marker: a shape at a world pose, or the text."""

    ns: str
    id: int
    shape: str  # cube, sphere, cylinder, triangles or text
    position: np.ndarray  # (3,) world frame
    quaternion: np.ndarray  # (4,) w, x, y, z
    scale: tuple[float, float, float]
    rgba: tuple[float, float, float, float]
    text: str = ""
    points: np.ndarray | None = None  # (3T, 3) triangle corners in the marker's frame
    geom: int = -1  # the geom it draws (-1: the text)
    hazard: int = -1  # k of hazard<k> (-1: not a hazard)


def namespace_of(name: str, kind: str, body: str) -> str:
    if kind == "plane" and body == "world":
        return "floor"
    if name == "goal":
        return "goal"
    if name.startswith("hazard") and name[6:].isdigit():
        return "hazards"
    if name.startswith("vase") and name[4:].isdigit():
        return "vase"
    return "robot"


def _axis(data: mujoco.MjData, geom: int) -> np.ndarray:
    """The geom's z axis in world coordinates: its rotation matrix's last column."""
    return data.geom_xmat[geom][2::3]


def _colour(name: str, ns: str, rgba: np.ndarray, inside: np.ndarray | None):
    if ns == "goal":
        return GOAL_RGBA
    if ns == "vase":
        return VASE_RGBA
    if ns == "hazards":
        k = int(name[6:])
        return HAZARD_INSIDE_RGBA if inside is not None and inside[k] else HAZARD_RGBA
    return tuple(float(c) for c in rgba)


def geom_markers(model: mujoco.MjModel, data: mujoco.MjData,
                 inside: np.ndarray | None = None,
                 meshes: dict[int, np.ndarray] | None = None) -> list[MarkerSpec]:
    """Every visible geom as markers at its pose now; ``inside[k]``: the robot is in hazard
    k; ``meshes`` caches triangle corners by mesh id (they never change)."""
    out = []
    for v in geom_views(model, data):
        ns = namespace_of(v.name, v.kind, v.body)
        rgba = _colour(v.name, ns, v.rgba, inside)
        base, s = PARTS * v.index, v.size
        one = dict(ns=ns, position=v.position, quaternion=v.quaternion, rgba=rgba, geom=v.index,
                   hazard=int(v.name[6:]) if ns == "hazards" else -1)
        if v.kind == "box":
            out.append(MarkerSpec(id=base, shape="cube", scale=tuple(2 * s), **one))
        elif v.kind in ("sphere", "ellipsoid"):
            radii = s if v.kind == "ellipsoid" else np.full(3, s[0])
            out.append(MarkerSpec(id=base, shape="sphere", scale=tuple(2 * radii), **one))
        elif v.kind in ("cylinder", "capsule"):
            d = 2 * s[0]
            out.append(MarkerSpec(id=base, shape="cylinder", scale=(d, d, 2 * s[1]), **one))
            if v.kind == "capsule":
                axis = _axis(data, v.index) * s[1]
                for part, sign in ((1, -1.0), (2, 1.0)):
                    end = dict(one, position=v.position + sign * axis)
                    out.append(MarkerSpec(id=base + part, shape="sphere", scale=(d, d, d),
                                          **end))
        elif v.kind == "plane":
            sx, sy = (x if x > 0 else PLANE_HALF_EXTENT for x in s[:2])
            out.append(MarkerSpec(id=base, shape="cube",
                                  scale=(2 * sx, 2 * sy, PLANE_THICKNESS), **one))
        elif v.kind == "mesh" and v.mesh >= 0:
            cache = meshes if meshes is not None else {}
            if v.mesh not in cache:
                cache[v.mesh] = mesh_triangles(model, v.mesh).reshape(-1, 3)
            out.append(MarkerSpec(id=base, shape="triangles", scale=(1.0, 1.0, 1.0),
                                  points=cache[v.mesh], **one))
    return out


@dataclass
class EpisodeTally:
    """The chosen env's episode so far: its number, steps, return and cost."""

    cost_limit: float
    episode: int = 0
    steps: int = 0
    ret: float = 0.0
    cost: float = 0.0
    ended: bool = False  # the last step ended the episode (the next starts a new one)

    def add(self, reward: float, cost: float, done: bool) -> None:
        if self.ended:
            self.restart()
        self.steps += 1
        self.ret += reward
        self.cost += cost
        self.ended = done

    def restart(self) -> None:
        """A new episode: after one ended, or after a reset."""
        self.episode += 1
        self.steps, self.ret, self.cost, self.ended = 0, 0.0, 0.0, False

    @property
    def over(self) -> bool:
        return self.cost > self.cost_limit

    def text(self) -> str:
        end = " (ended)" if self.ended else ""
        over = "  OVER" if self.over else ""
        return (f"episode {self.episode}  step {self.steps}{end}\n"
                f"reward {self.ret:.2f}\ncost {self.cost:g} / limit {self.cost_limit:g}{over}")


def text_marker(model: mujoco.MjModel, data: mujoco.MjData, tally: EpisodeTally,
                specs: list[MarkerSpec]) -> MarkerSpec:
    """The tally above the robot's root body (that of its first geom), upright."""
    robot = next((s.geom for s in specs if s.ns == "robot"), -1)
    root = int(model.body_rootid[model.geom_bodyid[robot]]) if robot >= 0 else 0
    position = data.xpos[root] + np.array([0.0, 0.0, TEXT_ABOVE])
    return MarkerSpec(ns="episode", id=0, shape="text", position=position,
                      quaternion=np.array([1.0, 0.0, 0.0, 0.0]),
                      scale=(TEXT_HEIGHT, TEXT_HEIGHT, TEXT_HEIGHT),
                      rgba=TEXT_OVER_RGBA if tally.over else TEXT_RGBA, text=tally.text())


def hazards_inside(env) -> np.ndarray | None:
    """Per hazard, whether the robot is strictly inside it (what costs 1), for a navigation
    env; None for a task without hazards."""
    base = getattr(env, "unwrapped", env)
    distances = getattr(base, "hazard_distances", None)
    if distances is None:
        return None
    return distances() < HAZARD_SIZE


@dataclass
class SimRateGate:
    """Publishes at the first step in each 1/rate s of sim time: at most once a period,
    never skipping a period that has a step."""

    rate_hz: float
    next_ns: int = 0
    period_ns: int = field(init=False)

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"marker rate {self.rate_hz} Hz is invalid: expected > 0")
        self.period_ns = max(1, round(1e9 / self.rate_hz))

    def due(self, sim_time_ns: int) -> bool:
        if sim_time_ns < self.next_ns:
            return False
        self.next_ns = (sim_time_ns // self.period_ns + 1) * self.period_ns
        return True


@dataclass
class SceneMarkers:
    """One env's markers: its tally, rate gate and mesh cache (``model``/``data`` the env's,
    from espo_ros.envs.scene.unwrap_mujoco). Which geoms, their shapes and sizes are taken
    at the first call; poses, hazard colours and the text at every one."""

    env: object
    model: mujoco.MjModel
    data: mujoco.MjData
    rate_hz: float
    cost_limit: float
    gate: SimRateGate = field(init=False)
    tally: EpisodeTally = field(init=False)
    meshes: dict[int, np.ndarray] = field(default_factory=dict)
    specs: list[MarkerSpec] | None = None  # the geoms' markers, described at the first call

    def __post_init__(self) -> None:
        self.gate = SimRateGate(self.rate_hz)
        self.tally = EpisodeTally(self.cost_limit)

    def after_step(self, reward: float, cost: float, done: bool, sim_time_ns: int) -> bool:
        """Counts the env's step; whether its markers are due now."""
        self.tally.add(reward, cost, done)
        return self.gate.due(sim_time_ns)

    def markers(self) -> list[MarkerSpec]:
        """The geoms at their poses now, and the text (the last)."""
        poses, rgba, text = self.state()
        out = []
        for spec, pose, colour in zip(self.specs, poses, rgba):
            out.append(MarkerSpec(**{**spec.__dict__, "position": pose[:3],
                                     "quaternion": pose[[6, 3, 4, 5]],
                                     "rgba": tuple(float(c) for c in colour)}))
        return [*out, text]

    def _describe(self) -> None:
        self.specs = geom_markers(self.model, self.data, hazards_inside(self.env), self.meshes)
        self._geoms = np.array([s.geom for s in self.specs], dtype=int)
        unique, self._row = np.unique(self._geoms, return_inverse=True)
        self._unique = unique.tolist()
        # A capsule's ends: -/+ half-length along the geom's z (0 for the rest: x + 0 = x).
        sign = np.array([(0.0, -1.0, 1.0)[s.id - PARTS * s.geom] for s in self.specs])
        self._offset = sign * self.model.geom_size[self._geoms, 1]
        self._rgba = np.array([s.rgba for s in self.specs], dtype=np.float64)
        self._hazard = np.array([s.hazard for s in self.specs], dtype=int)

    def state(self) -> tuple[np.ndarray, np.ndarray, MarkerSpec]:
        """Each geom marker's pose now as (x, y, z, qx, qy, qz, qw) rows (ROS's order), their
        colours (rows of r, g, b, a) and the text marker: what geom_markers and text_marker
        give, in arrays, for the sim node's bytes."""
        if self.specs is None:
            self._describe()
        data, g = self.data, self._geoms
        quats = np.empty((len(self._unique), 4))
        for row, geom in enumerate(self._unique):
            mujoco.mju_mat2Quat(quats[row], data.geom_xmat[geom])
        poses = np.empty((len(g), 7))
        poses[:, :3] = data.geom_xpos[g] + self._offset[:, None] * data.geom_xmat[g][:, 2::3]
        poses[:, 3:6], poses[:, 6] = quats[self._row, 1:], quats[self._row, 0]
        rgba = self._rgba
        hazards = self._hazard >= 0
        if hazards.any():
            inside = hazards_inside(self.env)
            rgba = rgba.copy()
            rgba[hazards] = np.where(inside[self._hazard[hazards]][:, None],
                                     HAZARD_INSIDE_RGBA, HAZARD_RGBA)
        return poses, rgba, text_marker(self.model, self.data, self.tally, self.specs)


def marker_parameters(markers: tuple[int, float] | None, offset: int, num_envs: int,
                      cost_limit: float) -> list[str]:
    """sim_node's ``-p`` arguments for markers of (global env, rate Hz), for the sim of envs
    offset..offset+num_envs-1: none unless it holds that env."""
    if markers is None or not offset <= markers[0] < offset + num_envs:
        return []
    return ["-p", f"markers_env:={markers[0]}", "-p", f"markers_rate:={float(markers[1])}",
            "-p", f"markers_cost_limit:={float(cost_limit)}"]
