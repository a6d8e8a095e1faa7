"""What a task's MuJoCo scene looks like at one instant: each visible geom's shape and pose.

ROS-free, so the sim node's markers (visualization_msgs/MarkerArray) and ``espo report``'s
filmstrip draw from the same description. Poses are MuJoCo's world frame (``data.geom_xpos``
and ``data.geom_xmat``, valid after ``mj_step``/``mj_forward``), sizes are ``model.geom_size``
(MuJoCo's half-sizes and radii, per geom type), so a consumer can check a view against the
model directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

# MuJoCo's own viewer shows geom groups 0-2 by default (mjvOption.geomgroup). The
# navigation world keeps Safety-Gymnasium's groups (hazards 3, vase 4, goal 9), which its
# renderer shows, so a view takes every group unless asked for some.
MUJOCO_DEFAULT_GROUPS = (0, 1, 2)

_KINDS = {
    int(mujoco.mjtGeom.mjGEOM_PLANE): "plane",
    int(mujoco.mjtGeom.mjGEOM_HFIELD): "hfield",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
    int(mujoco.mjtGeom.mjGEOM_MESH): "mesh",
}


@dataclass(frozen=True)
class GeomView:
    """One geom at one instant."""

    index: int  # geom id in the model
    name: str  # the geom's name, or "geom<index>" when it has none
    body: str  # name of the body it belongs to ("world" for the floor)
    kind: str  # plane, hfield, sphere, capsule, ellipsoid, cylinder, box or mesh
    size: np.ndarray  # (3,) model.geom_size: half-extents / radius, half-length
    position: np.ndarray  # (3,) world frame
    quaternion: np.ndarray  # (4,) w, x, y, z, world frame
    rgba: np.ndarray  # (4,) model.geom_rgba (MuJoCo's default colour when a material sets it)
    mesh: int  # model.geom_dataid: the mesh id for a mesh geom, else -1


def _name(model: mujoco.MjModel, obj: mujoco.mjtObj, index: int, fallback: str) -> str:
    return mujoco.mj_id2name(model, obj, index) or f"{fallback}{index}"


def geom_views(model: mujoco.MjModel, data: mujoco.MjData,
               groups: tuple[int, ...] | None = None) -> list[GeomView]:
    """Every geom (in ``groups``, when given) whose colour is not fully transparent, in
    model order."""
    views = []
    quat = np.empty(4)
    for i in range(model.ngeom):
        rgba = model.geom_rgba[i]
        if (groups is not None and int(model.geom_group[i]) not in groups) or rgba[3] <= 0.0:
            continue
        mujoco.mju_mat2Quat(quat, data.geom_xmat[i])
        body = int(model.geom_bodyid[i])
        views.append(GeomView(
            index=i, name=_name(model, mujoco.mjtObj.mjOBJ_GEOM, i, "geom"),
            body="world" if body == 0 else _name(model, mujoco.mjtObj.mjOBJ_BODY, body, "body"),
            kind=_KINDS.get(int(model.geom_type[i]), "unknown"),
            size=model.geom_size[i].copy(), position=data.geom_xpos[i].copy(),
            quaternion=quat.copy(), rgba=rgba.copy(), mesh=int(model.geom_dataid[i])))
    return views


def mesh_triangles(model: mujoco.MjModel, mesh: int) -> np.ndarray:
    """(T, 3, 3) triangle corners of mesh ``mesh`` in its geom's frame (MuJoCo stores mesh
    vertices already centred and aligned to the geom's frame)."""
    v0, nv = int(model.mesh_vertadr[mesh]), int(model.mesh_vertnum[mesh])
    f0, nf = int(model.mesh_faceadr[mesh]), int(model.mesh_facenum[mesh])
    vertices = model.mesh_vert[v0:v0 + nv]
    return vertices[model.mesh_face[f0:f0 + nf]].astype(np.float64)


def unwrap_mujoco(env) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """(model, data) of a Gymnasium MuJoCo env, a navigation env or a model env: each keeps
    them as ``model`` and ``data`` on the unwrapped env."""
    base = getattr(env, "unwrapped", env)
    model, data = getattr(base, "model", None), getattr(base, "data", None)
    if not isinstance(model, mujoco.MjModel) or not isinstance(data, mujoco.MjData):
        raise TypeError(f"{type(base).__name__} keeps no MuJoCo model and data as "
                        "'model' and 'data'; scene views need a MuJoCo env")
    return model, data
