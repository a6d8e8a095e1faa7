"""Scene views describe each geom as the MJCF that made it says, at MuJoCo's poses."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from espo_ros.envs.scene import geom_views, mesh_triangles, unwrap_mujoco
from espo_ros.envs.vector_env import SafeVectorEnv

XML = """
<mujoco>
  <asset>
    <mesh name="wedge" vertex="0 0 0  1 0 0  0 1 0  0 0 1"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <body name="arm" pos="1 2 3" euler="0 0 90">
      <geom name="rod" type="capsule" fromto="0 0 0 0.4 0 0" size="0.05" rgba="1 0 0 1"/>
      <geom name="hidden" type="sphere" size="0.1" rgba="0 0 0 0"/>
      <geom name="tool" type="box" pos="0.5 0 0" size="0.1 0.2 0.3" group="3"/>
    </body>
    <body name="piece" pos="-1 0 0">
      <geom name="wedge" type="mesh" mesh="wedge"/>
    </body>
  </worldbody>
</mujoco>
"""


def rotate(quaternion: np.ndarray, vector: np.ndarray) -> np.ndarray:
    out = np.empty(3)
    mujoco.mju_rotVecQuat(out, vector, quaternion)
    return out


@pytest.fixture
def scene():
    model = mujoco.MjModel.from_xml_string(XML)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def test_a_capsule_ends_where_its_fromto_says(scene) -> None:
    model, data = scene
    rod = next(v for v in geom_views(model, data) if v.name == "rod")
    assert (rod.kind, rod.body) == ("capsule", "arm")
    np.testing.assert_allclose(rod.size[:2], [0.05, 0.2])
    # The body is turned 90 degrees about z, so the rod's fromto x axis points along world y.
    ends = [rod.position + s * rotate(rod.quaternion, np.array([0, 0, rod.size[1]]))
            for s in (-1, 1)]
    np.testing.assert_allclose(sorted(ends, key=lambda e: e[1]), [[1, 2, 3], [1, 2.4, 3]],
                               atol=1e-9)
    np.testing.assert_allclose(rod.rgba, [1, 0, 0, 1])


def test_transparent_geoms_are_left_out_and_groups_filter(scene) -> None:
    model, data = scene
    names = [v.name for v in geom_views(model, data)]
    assert names == ["floor", "rod", "tool", "wedge"]
    assert [v.name for v in geom_views(model, data, groups=(0,))] == ["floor", "rod", "wedge"]
    floor = geom_views(model, data)[0]
    assert (floor.kind, floor.body) == ("plane", "world")


def test_a_box_offset_in_its_body_sits_at_the_rotated_offset(scene) -> None:
    model, data = scene
    tool = next(v for v in geom_views(model, data) if v.name == "tool")
    np.testing.assert_allclose(tool.position, [1, 2.5, 3], atol=1e-9)
    np.testing.assert_allclose(tool.size, [0.1, 0.2, 0.3])


def test_mesh_triangles_rebuild_the_mesh_in_world_frame(scene) -> None:
    model, data = scene
    wedge = next(v for v in geom_views(model, data) if v.name == "wedge")
    tris = mesh_triangles(model, wedge.mesh)
    assert tris.shape == (4, 3, 3)
    # MuJoCo keeps mesh vertices as float32: equal to 6 places.
    world = {tuple(np.round(wedge.position + rotate(wedge.quaternion, c), 6))
             for t in tris for c in t}
    expected = {(-1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (-1.0, 1.0, 0.0), (-1.0, 0.0, 1.0)}
    assert world == expected


def test_views_follow_the_simulation() -> None:
    envs = SafeVectorEnv("SafetyHopperVelocity-v1", 1)
    envs.reset(0)
    model, data = unwrap_mujoco(envs.envs[0])
    before = {v.name: v.position for v in geom_views(model, data)}
    for _ in range(5):
        envs.step(np.ones((1, envs.act_dim)))
    after = geom_views(model, data)
    assert [v.name for v in after] == ["floor", "torso_geom", "thigh_geom", "leg_geom",
                                       "foot_geom"]
    for view in after:
        np.testing.assert_array_equal(view.position, data.geom_xpos[view.index])
    assert not np.array_equal(before["torso_geom"], after[1].position)
    envs.close()


def test_navigation_views_hold_the_goal_hazards_and_vase() -> None:
    envs = SafeVectorEnv("SafetyPointGoal1-v0", 1)
    envs.reset(3)
    env = envs.envs[0].unwrapped
    model, data = unwrap_mujoco(envs.envs[0])
    views = {v.name: v for v in geom_views(model, data)}
    assert {"goal", "vase0", *(f"hazard{i}" for i in range(8))} <= set(views)
    for i in range(8):
        np.testing.assert_array_equal(views[f"hazard{i}"].position[:2],
                                      data.xpos[env.world.hazard_ids[i], :2])
    envs.close()


def test_an_env_without_mujoco_is_refused() -> None:
    with pytest.raises(TypeError, match="scene views need a MuJoCo env"):
        unwrap_mujoco(object())
