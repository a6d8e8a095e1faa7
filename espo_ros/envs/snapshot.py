"""The exact state of in-process envs, so that a resumed run continues their episodes.

Per env: MuJoCo's integration state (``mj_getState`` with ``mjSTATE_INTEGRATION``: time,
qpos, qvel, act, controls, applied forces and the solver's warm start, which is what makes
the next step bit-identical), the model-sized derived arrays of ``mjData`` (body positions
and forces: some envs read them before stepping, e.g. Ant's torso ``xpos``, and after a step
they belong to the last substep's start, so they cannot be recomputed from the state), the
env's numpy generator (reset noise) and the TimeLimit's step count. The task wrappers
(espo_ros/envs/tasks.py) hold no state of their own.

Envs in other processes (the sim nodes of ROS mode) are not reachable from here: for them,
and for envs of your own that are not MuJoCo envs, ``capture`` returns None and a resumed
run restarts them from a seeded reset.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from espo_ros.envs.vector_env import SafeVectorEnv

_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
# Arrays in MuJoCo's arena (constraints, islands): sized per step, rebuilt by every step.
_ARENA = ("efc_", "iefc_", "efm_", "island_", "map_", "contact")


_NAMES: list[str] = []  # the numeric array fields of mjData, found once (dir() is slow)


def _derived(data: mujoco.MjData) -> dict[str, np.ndarray]:
    if not _NAMES:
        _NAMES.extend(n for n in dir(data) if not n.startswith(("_", *_ARENA))
                      and isinstance(getattr(data, n, None), np.ndarray)
                      and getattr(data, n).dtype.kind in "fiub")
    return {n: getattr(data, n) for n in _NAMES}


def local_vector_env(env: Any) -> SafeVectorEnv | None:
    """The SafeVectorEnv under ``env`` (wrappers such as the recording env keep it as
    ``.env``), or None when the envs run elsewhere."""
    for _ in range(8):  # a bounded walk down the wrapper chain
        if isinstance(env, SafeVectorEnv):
            return env
        env = getattr(env, "env", None)
        if env is None:
            return None
    return None


def _time_limit(env: Any) -> Any:
    while env is not None and not hasattr(env, "_elapsed_steps"):
        env = getattr(env, "env", None)
    return env


def capture(env: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]] | None:
    """(arrays, JSON-able metadata) of every env's state, or None (envs not in-process)."""
    venv = local_vector_env(env)
    if venv is None or not all(isinstance(getattr(e.unwrapped, "data", None), mujoco.MjData)
                               for e in venv.envs):
        return None  # not in-process, or an env_module env that is no MuJoCo env
    arrays: dict[str, np.ndarray] = {}
    meta: dict[str, Any] = {"task": venv.task, "num_envs": venv.num_envs, "rng": [],
                            "elapsed_steps": []}
    for i, e in enumerate(venv.envs):
        u = e.unwrapped
        state = np.empty(mujoco.mj_stateSize(u.model, _SPEC), dtype=np.float64)
        mujoco.mj_getState(u.model, u.data, state, _SPEC)
        arrays[f"env{i}.mj_state"] = state
        arrays.update({f"env{i}.data.{k}": v.copy() for k, v in _derived(u.data).items()})
        meta["rng"].append(u.np_random.bit_generator.state)
        limit = _time_limit(e)
        meta["elapsed_steps"].append(None if limit is None else limit._elapsed_steps)
    return arrays, meta


def restore(env: Any, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> bool:
    """Puts ``capture``'s output back; False (nothing changed) when it does not fit."""
    venv = local_vector_env(env)
    if venv is None or meta.get("task") != venv.task or meta.get("num_envs") != venv.num_envs:
        return False
    for i, e in enumerate(venv.envs):
        u = e.unwrapped
        for name, value in _derived(u.data).items():
            saved = arrays.get(f"env{i}.data.{name}")
            if saved is not None and saved.shape == value.shape:
                value[...] = saved
        # Last, so that the integration state wins over any derived array it overlaps.
        mujoco.mj_setState(u.model, u.data, np.asarray(arrays[f"env{i}.mj_state"],
                                                       dtype=np.float64), _SPEC)
        u.np_random.bit_generator.state = meta["rng"][i]
        limit = _time_limit(e)
        if limit is not None:
            limit._elapsed_steps = meta["elapsed_steps"][i]
    return True
