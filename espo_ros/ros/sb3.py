"""Stable-Baselines3 over ROS: the envs of sim nodes as an SB3 ``VecEnv``, cost in infos.

SB3 takes its own VecEnv, not a gymnasium VectorEnv, so
``PPO("MlpPolicy", gymnasium.make_vec("espo_ros/RosSim-v0", ...))`` fails. Here:

    from espo_ros.ros.sb3 import ros_sim_vec_env
    vec = ros_sim_vec_env(sim="/espo", num_envs=8)
    PPO("MlpPolicy", vec).learn(100_000)

:class:`RosSimVecEnv` wraps a :class:`espo_ros.ros.gym_env.RosSimVectorEnv` and maps its
SAME_STEP autoreset onto SB3's convention: the finished env's last observation in
``infos[i]["terminal_observation"]``, ``infos[i]["TimeLimit.truncated"]`` for a time limit
that is no termination, the step's cost in ``infos[i]["cost"]`` (Safety-Gymnasium's key, so
a cost callback or a Lagrangian wrapper reads it as it does there).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from espo_ros.ros.gym_env import ENV_ID, register_envs


class RosSimVecEnv(VecEnv):
    """An SB3 VecEnv over a ``gymnasium.make_vec("espo_ros/RosSim-v0", ...)`` env."""

    def __init__(self, envs: gymnasium.vector.VectorEnv):
        self.envs = envs
        super().__init__(envs.num_envs, envs.single_observation_space,
                         envs.single_action_space)

    def reset(self) -> np.ndarray:
        seed = None if self._seeds[0] is None else list(self._seeds)
        obs, _ = self.envs.reset(seed=seed)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self.actions = actions

    def step_wait(self):
        obs, rew, term, trunc, info = self.envs.step(self.actions)
        finals = info.get("final_obs", [None] * self.num_envs)
        infos = [{"cost": float(info["cost"][i]),
                  "TimeLimit.truncated": bool(trunc[i] and not term[i])}
                 for i in range(self.num_envs)]
        for i, final in enumerate(finals):
            if final is not None:
                infos[i]["terminal_observation"] = final
        return obs, rew.astype(np.float32), term | trunc, infos

    def close(self) -> None:
        self.envs.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self.envs, attr_name)] * len(list(self._get_indices(indices)))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        raise AttributeError(f"{attr_name}: the sims' envs have no settable attributes")

    def env_method(self, method_name: str, *args: Any, indices: Any = None,
                   **kwargs: Any) -> list[Any]:
        raise AttributeError(f"{method_name}: the sims' envs have no methods to call")

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * len(list(self._get_indices(indices)))


def ros_sim_vec_env(sim: str | Sequence[str], num_envs: int, **kwargs: Any) -> RosSimVecEnv:
    """The envs of the sim node(s) ``sim`` (namespaces) as an SB3 VecEnv; ``kwargs`` go to
    ``gymnasium.make_vec`` (RosSimVectorEnv's options)."""
    register_envs()
    return RosSimVecEnv(gymnasium.make_vec(ENV_ID, num_envs=num_envs, sim=sim, **kwargs))
