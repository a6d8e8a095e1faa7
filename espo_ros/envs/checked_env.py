"""An in-process vector env whose every output is checked as the learner checks a sim's
answer over ROS: finite observations, rewards, costs and reward vectors, costs >= 0.

Over ROS a sim's answer with a NaN is refused by the learner (espo_ros/ros/convert.py); in
one process nothing stood between an env module's NaN and the trainer, which trained on it
and ended with EpRet nan and exit 0. Here the first bad output stops the run with one line
naming the env, the step and the field; what was recorded before it stays recorded.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from espo_ros.envs.vector_env import SafeVectorEnv, VectorStep


class EnvOutputError(ValueError):
    """An env gave an observation, reward or cost the trainer cannot use."""


def _bad_rows(values: np.ndarray) -> list[int]:
    finite = np.isfinite(values)
    return np.flatnonzero(~finite.reshape(len(values), -1).all(axis=1)).tolist()


class CheckedVectorEnv:
    """``env`` (a SafeVectorEnv), with every reset and step checked."""

    def __init__(self, env: SafeVectorEnv):
        self.env = env
        self.steps = 0

    def __getattr__(self, name: str) -> Any:  # num_envs, obs_dim, action bounds, spec ...
        return getattr(self.env, name)

    def _fail(self, what: str, envs: list[int]) -> None:
        offset = self.env.env_index_offset
        shown = ", ".join(str(offset + i) for i in envs[:8]) + (", ..." if len(envs) > 8 else "")
        raise EnvOutputError(f"{self.env.task}: env {shown} gave {what} at step {self.steps}; "
                             "expected finite observations, rewards and costs, costs >= 0 "
                             "(check the env's step and reset)")

    def reset(self, seed: int) -> np.ndarray:
        obs = self.env.reset(seed)
        if bad := _bad_rows(obs):
            self._fail("a non-finite observation (NaN or inf) at reset", bad)
        return obs

    def step(self, actions: np.ndarray) -> VectorStep:
        return self.check(self.env.step(actions))

    def step_range(self, first: int, count: int, actions: np.ndarray) -> VectorStep:
        return self.check(self.env.step_range(first, count, actions), first)

    def check(self, step: VectorStep, first: int = 0) -> VectorStep:
        self.steps += 1
        for name in ("observations", "rewards", "costs", "reward_vectors"):
            values = getattr(step, name)
            if values is not None and (bad := _bad_rows(np.asarray(values))):
                self._fail(f"non-finite {name} (NaN or inf)", [first + i for i in bad])
        for i, obs in step.final_observations.items():
            if not np.all(np.isfinite(obs)):
                self._fail("a non-finite final observation (NaN or inf)", [first + i])
        if (negative := np.flatnonzero(step.costs < 0).tolist()):
            self._fail("a negative cost", [first + i for i in negative])
        return step

    def close(self) -> None:
        self.env.close()
