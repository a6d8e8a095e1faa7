"""A MuJoCo scene drawn flat with matplotlib: each geom's projected outline, one Axes a frame.

Torch-free and ROS-free: it draws :class:`espo_ros.envs.scene.GeomView` lists, whether they
come from replaying a policy in-process (``espo report``'s filmstrip,
espo_ros/deploy/filmstrip.py) or from elsewhere. The projection drops one world axis: a
side view (x-z, seen from -y, MuJoCo's default camera side) or a top view (x-y). Every geom
becomes the exact 2D outline of its projection (spheres discs, capsules stadiums, the
rest the convex hull of their corners or rim points); each patch's ``gid`` is its geom's
name, so a test can find what was drawn.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Circle, Polygon, Rectangle

from espo_ros.envs.scene import GeomView

# (horizontal, vertical, depth) world axes of each view; depth orders the patches.
PROJECTIONS = {"side": (0, 2, 1), "top": (0, 1, 2)}
# Safety-Gymnasium's hazard blue, and red while the robot is inside it (the step's cost).
HAZARD_OUTSIDE = (0.25, 0.35, 0.95, 0.45)
HAZARD_INSIDE = (0.95, 0.15, 0.1, 0.75)
FLOOR = (0.82, 0.82, 0.78, 1.0)
# The navigation world's other objects in Safety-Gymnasium's colours (its MJCF sets none).
GOAL, VASE, ROBOT = (0.1, 0.8, 0.1, 0.6), (0.0, 0.75, 0.75, 0.8), (0.8, 0.15, 0.15, 1.0)
_RIM = 32  # points on a circle: a multiple of 4, so its extremes along each axis are exact


def _rotation(q: np.ndarray) -> np.ndarray:
    """3x3 rotation of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _circle(radius: float) -> np.ndarray:
    a = np.linspace(0.0, 2 * np.pi, _RIM, endpoint=False)
    return radius * np.stack([np.cos(a), np.sin(a)], axis=1)


def _turn(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """z of (a - o) x (b - o): > 0 for a left turn."""
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise hull of 2D points (Andrew's monotone chain)."""
    pts = np.unique(np.round(points, 12), axis=0)
    if len(pts) < 3:
        return pts

    def half(seq: np.ndarray) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for p in seq:
            while len(out) >= 2 and _turn(out[-2], out[-1], p) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def _local_points(view: GeomView, mesh_vertices: np.ndarray | None) -> np.ndarray:
    """Points of the geom's surface in its own frame whose hull is the shape's hull."""
    sx, sy, sz = view.size
    if view.kind == "box":
        return np.array([[a * sx, b * sy, c * sz] for a in (-1, 1) for b in (-1, 1)
                         for c in (-1, 1)])
    if view.kind == "cylinder":
        rim = _circle(sx)
        return np.concatenate([np.column_stack([rim, np.full(_RIM, h)]) for h in (-sy, sy)])
    if view.kind == "ellipsoid":
        lat, lon = np.meshgrid(np.linspace(-np.pi / 2, np.pi / 2, 17),
                               np.linspace(0, 2 * np.pi, _RIM, endpoint=False))
        unit = np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)],
                        axis=-1).reshape(-1, 3)
        return unit * view.size
    if view.kind == "mesh" and mesh_vertices is not None:
        return mesh_vertices
    return np.zeros((1, 3))  # hfield or a mesh without vertices: its position only


def outline(view: GeomView, projection: str,
            mesh_vertices: np.ndarray | None = None) -> np.ndarray:
    """(K, 2) polygon of the geom's projection in the view's (horizontal, vertical) axes.

    A sphere's is a disc, a capsule's the projected segment widened by its radius (a
    stadium), any other shape's the hull of its projected corners or rims. Not for planes.
    """
    h, v, _ = PROJECTIONS[projection]
    rot = _rotation(view.quaternion)
    if view.kind == "sphere":
        return view.position[[h, v]] + _circle(view.size[0])
    if view.kind == "capsule":
        half = rot[:, 2] * view.size[1]  # the capsule's axis is its frame's z
        ends = [(view.position + s * half)[[h, v]] for s in (-1, 1)]
        return convex_hull(np.concatenate([e + _circle(view.size[0]) for e in ends]))
    world = _local_points(view, mesh_vertices) @ rot.T + view.position
    return convex_hull(world[:, [h, v]])


def hazards_inside(views: Sequence[GeomView], robot_body: str = "agent") -> dict[str, bool]:
    """For each hazard geom (name ``hazard*``), whether the robot's body origin is strictly
    inside its disc in x-y: the navigation task's cost (d < radius, espo_ros/envs/nav)."""
    robot = [v for v in views if v.body == robot_body]
    if not robot:
        return {}
    xy = robot[0].position[:2]
    return {v.name: bool(np.hypot(*(xy - v.position[:2])) < v.size[0])
            for v in views if v.name.startswith("hazard")}


@dataclass(frozen=True)
class Window:
    """The data limits of a panel: centre and half-extents in the view's axes."""

    centre: tuple[float, float]
    half: tuple[float, float]


def robot_window(frames: Sequence[Sequence[GeomView]], projection: str, follow: bool,
                 margin: float = 0.3) -> list[Window]:
    """One window per frame, all of the same size: around the geoms not fixed to the world
    (the robot) in each frame when ``follow``, else around every non-plane geom of every
    frame (a navigation layout, a reacher's arena)."""
    h, v, _ = PROJECTIONS[projection]

    def extent(views: Sequence[GeomView]) -> np.ndarray:
        pts = [outline(g, projection) for g in views
               if g.kind != "plane" and (not follow or g.body != "world")]
        pts = np.concatenate(pts) if pts else np.zeros((1, 2))
        return np.array([pts.min(axis=0), pts.max(axis=0)])

    boxes = [extent(f) for f in frames]
    if not follow:
        lo = np.min([b[0] for b in boxes], axis=0) - margin
        hi = np.max([b[1] for b in boxes], axis=0) + margin
        c, r = (lo + hi) / 2, (hi - lo) / 2
        r[:] = r.max()  # square: a top view keeps its aspect
        return [Window((c[0], c[1]), (r[0], r[1]))] * len(frames)
    half = np.max([(b[1] - b[0]) / 2 for b in boxes], axis=0) + margin
    centres = [(b[0] + b[1]) / 2 for b in boxes]
    if projection == "side":  # the camera follows in x only; the floor stays in view
        bottom = min(0.0, min(float(b[0][1]) for b in boxes)) - margin / 2
        top = max(float(b[1][1]) for b in boxes) + margin
        half[1] = (top - bottom) / 2
        for c in centres:
            c[1] = (top + bottom) / 2
    r = float(half.max())  # square panels
    return [Window((float(c[0]), float(c[1])), (r, r)) for c in centres]


def draw_scene(ax: Axes, views: Sequence[GeomView], projection: str, window: Window,
               mesh_vertices: dict[int, np.ndarray] | None = None) -> None:
    """Draws one instant into ``ax`` (data coordinates are metres)."""
    h, v, depth = PROJECTIONS[projection]
    (cx, cy), (rx, ry) = window.centre, window.half
    ax.set_xlim(cx - rx, cx + rx)
    ax.set_ylim(cy - ry, cy + ry)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    inside = hazards_inside(views)
    for g in views:
        if g.kind == "plane":
            if projection == "side":  # the ground below the plane's height
                top = g.position[v]
                ax.add_patch(Rectangle((cx - rx, cy - ry), 2 * rx, top - (cy - ry),
                                       color=FLOOR, zorder=-1e6, gid=g.name))
            else:
                ax.set_facecolor(FLOOR)
            continue
        if g.name in inside:
            color = HAZARD_INSIDE if inside[g.name] else HAZARD_OUTSIDE
        elif inside:  # a navigation world: goal, vase, the rest is the robot
            color = GOAL if g.name == "goal" else VASE if g.name.startswith("vase") else ROBOT
        else:
            color = (*g.rgba[:3], max(float(g.rgba[3]), 0.35))
        sign = -1.0 if projection == "side" else 1.0  # nearer the camera: on top
        zorder = sign * float(g.position[depth])
        poly = outline(g, projection, (mesh_vertices or {}).get(g.mesh))
        if g.kind == "sphere":
            ax.add_patch(Circle(tuple(g.position[[h, v]]), g.size[0], facecolor=color,
                                edgecolor="black", linewidth=0.4, zorder=zorder, gid=g.name))
        else:
            ax.add_patch(Polygon(poly, closed=True, facecolor=color, edgecolor="black",
                                 linewidth=0.4, zorder=zorder, gid=g.name))
