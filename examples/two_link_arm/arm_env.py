"""The two-link arm reach task as a plain Gymnasium MuJoCo env, registered by id.

What an existing Gymnasium codebase looks like: a MujocoEnv subclass that puts its cost in
``info["cost"]`` (Safety-Gymnasium's convention). Importing this module registers
``TwoLinkArmReachPy-v0``; sim_node serves it with ``env_module:=two_link_arm.arm_env``.
It is the task reach.yaml describes, written by hand: reward -|fingertip - target|, cost 1
where a joint turns faster than SPEED_LIMIT rad/s, the same 7 observations.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium
import mujoco
import numpy as np
from gymnasium.envs.mujoco import MujocoEnv

SPEED_LIMIT = 1.0
MODEL = Path(__file__).resolve().parent / "two_link_arm.xml"


class TwoLinkArmEnv(MujocoEnv):
    metadata = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 50}

    def __init__(self, reset_noise: float = 0.1, **kwargs):
        self.reset_noise = reset_noise
        obs_space = gymnasium.spaces.Box(-np.inf, np.inf, (7,), np.float64)
        super().__init__(str(MODEL), frame_skip=2, observation_space=obs_space, **kwargs)

    def _tip_to_target(self) -> np.ndarray:
        return self.data.site("fingertip").xpos - self.data.site("target").xpos

    def _get_obs(self) -> np.ndarray:
        return np.concatenate([self.data.qpos, self.data.qvel, self._tip_to_target()])

    def step(self, action):
        self.do_simulation(action, self.frame_skip)
        # mj_step leaves positions of the state before its last integration: recompute them.
        mujoco.mj_forward(self.model, self.data)
        reward = -float(np.linalg.norm(self._tip_to_target()))
        speed = float(np.max(np.abs(self.data.qvel)))
        info = {"cost": float(speed > SPEED_LIMIT), "speed": speed}
        return self._get_obs(), reward, False, False, info

    def reset_model(self) -> np.ndarray:
        n = self.reset_noise
        qpos = self.init_qpos + self.np_random.uniform(-n, n, self.model.nq)
        qvel = self.np_random.uniform(-n, n, self.model.nv)
        self.set_state(qpos, qvel)
        return self._get_obs()


if "TwoLinkArmReachPy-v0" not in gymnasium.registry:
    gymnasium.register(id="TwoLinkArmReachPy-v0", entry_point=f"{__name__}:TwoLinkArmEnv",
                       max_episode_steps=200)
