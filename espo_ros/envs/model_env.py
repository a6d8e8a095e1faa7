"""Your own MuJoCo model as a safe task: an MJCF file plus its task YAML (model_spec.py).

The action is the actuators' controls (bounded by their ctrlrange), the observation the
sensors the YAML names (every sensor by default), and after each step the reward and the
cost are computed from MuJoCo's sensor data of the new state; the cost goes in
``info["cost"]`` like every task's. No time limit here: the vector env's EnvSpec adds it.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium
import mujoco
import numpy as np

from espo_ros.envs.model_spec import QUANTITIES, ModelSpec, ModelSpecError, Term, load_model_spec

Source = Callable[[mujoco.MjData], np.ndarray]


def _reducer(term: Term, size: int, where: str) -> Callable[[np.ndarray], float]:
    if term.reduce == "value":
        if size != 1:
            raise ModelSpecError(f"{where}: {'+'.join(term.sources)} has {size} values; "
                                 "reduce 'value' needs exactly 1 (use norm, max_abs or "
                                 "sum_squares)")
        return lambda v: float(v[0])
    return {"norm": lambda v: float(np.linalg.norm(v)),
            "max_abs": lambda v: float(np.max(np.abs(v))),
            "sum_squares": lambda v: float(np.dot(v, v))}[term.reduce]


class ModelEnv(gymnasium.Env):
    """One MuJoCo model stepped as the task YAML at ``spec_path`` says."""

    metadata = {"render_modes": []}

    def __init__(self, spec_path: str):
        self.task = load_model_spec(spec_path)
        self.model = self._compile(self.task)
        self.data = mujoco.MjData(self.model)
        sensors = [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_SENSOR, i)
                   for i in range(self.model.nsensor)]
        names = self.task.observation or tuple(n for n in sensors if n)
        if not names:
            raise ModelSpecError(f"{self.task.path}: the model has no named sensor to "
                                 "observe; expected sensors in the MJCF or an observation: "
                                 "list")
        self._obs = [self._source((n,), n in QUANTITIES, f"{self.task.path}: observation")
                     for n in names]
        self._reward = [self._term(t, f"{self.task.path}: reward[{i}]")
                        for i, t in enumerate(self.task.reward)]
        self._cost = [self._term(t, f"{self.task.path}: cost[{i}]")
                      for i, t in enumerate(self.task.cost)]
        low, high = self._action_bounds()
        self.action_space = gymnasium.spaces.Box(low, high, dtype=np.float64)
        obs_dim = sum(len(s(self.data)) for s in self._obs)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float64)
        self.dt = float(self.model.opt.timestep) * self.task.frame_skip

    @staticmethod
    def _compile(task: ModelSpec) -> mujoco.MjModel:
        try:
            return mujoco.MjModel.from_xml_path(str(task.model))
        except ValueError as err:  # MuJoCo's XML and compile errors
            raise ModelSpecError(f"{task.path}: the MJCF {task.model} does not load: "
                                 f"{' '.join(str(err).split())}") from None

    def _source(self, names: tuple[str, ...], is_quantity: bool, where: str) -> Source:
        if is_quantity:
            field = names[0]
            return lambda d: getattr(d, field)
        slices = []
        for name in names:
            i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SENSOR, name)
            if i < 0:
                known = [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_SENSOR, k)
                         for k in range(self.model.nsensor)]
                raise ModelSpecError(
                    f"{where}: no sensor named {name!r} in {self.task.model.name}; expected "
                    f"one of its sensors ({', '.join(n for n in known if n) or 'none'}) or "
                    f"a quantity ({', '.join(QUANTITIES)})")
            adr, dim = int(self.model.sensor_adr[i]), int(self.model.sensor_dim[i])
            slices.append(slice(adr, adr + dim))
        if len(slices) == 1:
            only = slices[0]
            return lambda d: d.sensordata[only]
        return lambda d: np.concatenate([d.sensordata[s] for s in slices])

    def _term(self, term: Term, where: str) -> Callable[[mujoco.MjData], float]:
        source = self._source(term.sources, term.is_quantity, where)
        reduce = _reducer(term, len(source(self.data)), where)
        weight, above = term.weight, term.above
        if above is None:
            return lambda d: weight * reduce(source(d))
        return lambda d: weight * float(reduce(source(d)) > above)

    def _action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        if self.model.nu == 0:
            raise ModelSpecError(f"{self.task.path}: {self.task.model.name} has no actuator; "
                                 "expected at least one (the actions are their controls)")
        for i in range(self.model.nu):
            if not self.model.actuator_ctrllimited[i]:
                name = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_ACTUATOR, i) or i
                raise ModelSpecError(f"{self.task.path}: actuator {name} has no ctrlrange; "
                                     "expected ctrlrange=\"lo hi\" (the action bounds)")
        bounds = self.model.actuator_ctrlrange.astype(np.float64)
        return bounds[:, 0].copy(), bounds[:, 1].copy()

    # ---------------------------------------------------------------- values
    def observation(self) -> np.ndarray:
        return np.concatenate([np.asarray(s(self.data), dtype=np.float64)
                               for s in self._obs])

    def reward(self) -> float:
        """The YAML's reward of the current state (sensors as ``mj_forward`` left them)."""
        return float(sum(term(self.data) for term in self._reward))

    def cost(self) -> float:
        return float(sum(term(self.data) for term in self._cost))

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Puts the model in a state and computes its sensors (tests, resets)."""
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self.data)

    # ---------------------------------------------------------------- gymnasium
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        noise = self.task.reset_noise
        self.set_state(
            self.model.qpos0 + self.np_random.uniform(-noise, noise, self.model.nq),
            self.np_random.uniform(-noise, noise, self.model.nv))
        return self.observation(), {}

    def step(self, action):
        self.data.ctrl[:] = np.clip(action, self.action_space.low, self.action_space.high)
        for _ in range(self.task.frame_skip):
            mujoco.mj_step(self.model, self.data)
        # mj_step computes the sensors before it integrates: recompute them for the new state.
        mujoco.mj_forward(self.model, self.data)
        return self.observation(), self.reward(), False, False, {"cost": self.cost()}

