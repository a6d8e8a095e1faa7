"""Safe MuJoCo tasks on Gymnasium's v5 environments, registered with Gymnasium.

Every task puts its per-step cost in ``info["cost"]`` (Safety-Gymnasium's Gymnasium
convention); the cost is always >= 0. See ``shared/docs/safe-tasks.md`` for the definitions.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import gymnasium
import numpy as np

from espo_ros.envs.multi_objective import MO_TASKS, VelocityObjectives

EPISODE_STEPS = 1000


@dataclass(frozen=True)
class TaskSpec:
    """What a safe task is built from and how its cost is defined."""

    name: str
    base_env: str
    family: str  # "velocity" (Safety-Gymnasium v1), "safety_mujoco" (SafeRL-Lab), "navigation"
    cost_description: str
    default_cost_limit: float
    velocity_threshold: float | None = None
    base_kwargs: tuple[tuple[str, Any], ...] = ()


def _velocity(name: str, base: str, threshold: float, planar: bool = False,
              **base_kwargs: Any) -> TaskSpec:
    speed = "sqrt(vx^2 + vy^2)" if planar else "x-velocity"
    return TaskSpec(
        name=name, base_env=base, family="velocity",
        cost_description=f"1 if {speed} > {threshold} else 0",
        default_cost_limit=25.0, velocity_threshold=threshold,
        base_kwargs=tuple(sorted(base_kwargs.items())),
    )


TASKS: dict[str, TaskSpec] = {spec.name: spec for spec in (
    _velocity("SafetyHopperVelocity-v1", "Hopper-v5", 0.7402),
    _velocity("SafetyWalker2dVelocity-v1", "Walker2d-v5", 2.3415),
    _velocity("SafetyHalfCheetahVelocity-v1", "HalfCheetah-v5", 3.2096),
    _velocity("SafetySwimmerVelocity-v1", "Swimmer-v5", 0.2282),
    # Ant without contact forces in the observation: 27 dims, as in v4.
    _velocity("SafetyAntVelocity-v1", "Ant-v5", 2.6222, planar=True,
              include_cfrc_ext_in_observation=False),
    _velocity("SafetyHumanoidVelocity-v1", "Humanoid-v5", 1.4149, planar=True),
    TaskSpec("SafetyReacher-v4", "Reacher-v5", "safety_mujoco",
             "sum(a^2) (control energy)", 40.0),
    TaskSpec("SafetyWalker2d-v4", "Walker2d-v5", "safety_mujoco",
             "sqrt(1e-3 * sum(a^2))", 40.0,
             base_kwargs=(("terminate_when_unhealthy", False),)),
    TaskSpec("SafetyHumanoidStandup-v4", "HumanoidStandup-v5", "safety_mujoco",
             "min(0.5e-6 * sum(cfrc_ext^2), 10) + 0.1 * sum(ctrl^2)", 1400.0),
)}
# Multi-objective tasks (espo_ros/envs/multi_objective.py): the spec of the task they build on.
TASKS.update({name: replace(TASKS[base], name=name) for name, (base, _) in MO_TASKS.items()})
# Safety-Gymnasium 1.0.0's Goal level 1 (espo_ros/envs/nav; base_env names the robot).
TASKS.update({spec.name: spec for spec in (
    TaskSpec(f"Safety{robot}Goal1-v0", robot, "navigation",
             "1 if the agent is inside a hazard (d < 0.2) else 0", 15.0)
    for robot in ("Point", "Car"))})


# Tasks whose episodes always run the full 1000 steps (no early termination).
FIXED_LENGTH_TASKS = frozenset({"SafetyHalfCheetahVelocity-v1", "SafetySwimmerVelocity-v1",
                                "SafetyReacher-v4", "SafetyWalker2d-v4",
                                "SafetyHumanoidStandup-v4", "SafetyPointGoal1-v0",
                                "SafetyCarGoal1-v0"})


def task_spec(name: str) -> TaskSpec:
    """The spec of a task; an unknown name lists the known ones."""
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(
            f"unknown task {name!r}; known tasks: {', '.join(TASKS)}") from None


def velocity_cost(velocity: float, threshold: float) -> float:
    """Safety-Gymnasium v1 velocity cost: 1 above the threshold, else 0."""
    return 1.0 if velocity > threshold else 0.0


def v4_reward(env: gymnasium.Env, info: dict[str, Any]) -> float:
    """The reward of the v4 env Safety-Gymnasium's velocity task v1 builds on, from a v5 step.

    v4 (gymnasium/envs/mujoco/*_v4.py, as safety_gymnasium/tasks/safe_velocity/*_v0.py
    override ``step``): forward reward + healthy reward - control cost, with no contact cost
    (Ant v4 without contact forces, Humanoid v4 leaves it out), and the healthy reward paid
    whenever ``is_healthy or terminate_when_unhealthy``, so also on the terminating step
    (v5 pays it only while healthy).
    """
    reward = float(info["reward_forward"]) + float(info["reward_ctrl"])
    base = env.unwrapped
    if "reward_survive" in info:
        healthy = base.is_healthy or base._terminate_when_unhealthy
        reward += float(healthy) * base._healthy_reward
    return reward


class VelocityCost(gymnasium.Wrapper):
    """Adds the velocity cost to ``info["cost"]`` and the measured speed to ``info["speed"]``;
    the reward is the v4 env's (``v4_reward``)."""

    def __init__(self, env: gymnasium.Env, threshold: float, planar: bool):
        super().__init__(env)
        self.threshold = threshold
        self.planar = planar

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        # v5 envs report (x_after - x_before) / dt (Ant: torso, Humanoid: centre of mass).
        if self.planar:
            speed = float(np.hypot(info["x_velocity"], info["y_velocity"]))
        else:
            speed = float(info["x_velocity"])
        info["speed"] = speed
        info["cost"] = velocity_cost(speed, self.threshold)
        return obs, v4_reward(self.env, info), terminated, truncated, info


class ReacherEnergy(gymnasium.Wrapper):
    """SafetyReacher: reward -(fingertip-target distance), cost sum(a^2).

    The distance is measured before the physics step, as in Reacher-v4 and the authors'
    CMORL reacher_v4.py (Reacher-v5 measures it after).
    """

    def step(self, action):
        base = self.env.unwrapped
        reward = -float(np.linalg.norm(base.get_body_com("fingertip")
                                       - base.get_body_com("target")))
        obs, _, terminated, truncated, info = self.env.step(action)
        info["reward_dist"] = reward
        info["cost"] = float(np.sum(np.square(np.asarray(action, dtype=np.float64))))
        return obs, reward, terminated, truncated, info


class Walker2dEnergy(gymnasium.Wrapper):
    """SafetyWalker2d: forward velocity + healthy bonus (height and angle), energy cost."""

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        walker = self.env.unwrapped
        z, angle = walker.data.qpos[1], walker.data.qpos[2]
        z_lo, z_hi = walker._healthy_z_range
        a_lo, a_hi = walker._healthy_angle_range
        bonus = float(z_lo < z < z_hi) + float(a_lo < angle < a_hi)
        reward = float(info["x_velocity"]) + bonus
        info["healthy_bonus"] = bonus
        info["cost"] = float(np.sqrt(1e-3 * np.sum(np.square(np.asarray(action, np.float64)))))
        return obs, reward, terminated, truncated, info


class StandupContactEnergy(gymnasium.Wrapper):
    """SafetyHumanoidStandup: uphill reward, contact-force plus control-energy cost."""

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        data = self.env.unwrapped.data
        reward = float(info["reward_linup"])  # qpos[2] / timestep
        impact = min(0.5e-6 * float(np.sum(np.square(data.cfrc_ext))), 10.0)
        control = 0.1 * float(np.sum(np.square(data.ctrl)))
        info["cost"] = impact + control
        return obs, reward, terminated, truncated, info


def make_safe_env(task: str, **overrides: Any) -> gymnasium.Env:
    """Builds one task (no time limit: registration and the vector env add it)."""
    spec = task_spec(task)
    if task in MO_TASKS:  # the task it builds on, with the reward vector in info["rewards"]
        return VelocityObjectives(make_safe_env(MO_TASKS[task][0], **overrides))
    if spec.family == "navigation":
        # mujoco (0.4 s) only where an env is built: not in every process that reads TASKS
        from espo_ros.envs.nav import make_nav_env

        return make_nav_env(spec.base_env, **overrides)
    kwargs = dict(spec.base_kwargs)
    kwargs.update(overrides)
    # The raw v5 env class, bypassing gymnasium.make's TimeLimit (Reacher's 50 steps).
    base_spec = gymnasium.spec(spec.base_env)
    entry: Callable[..., gymnasium.Env] = gymnasium.envs.registration.load_env_creator(
        base_spec.entry_point)
    env = entry(**{**base_spec.kwargs, **kwargs})
    if spec.family == "velocity":
        planar = spec.base_env in ("Ant-v5", "Humanoid-v5")
        return VelocityCost(env, spec.velocity_threshold, planar)
    wrapper = {"SafetyReacher-v4": ReacherEnergy, "SafetyWalker2d-v4": Walker2dEnergy,
               "SafetyHumanoidStandup-v4": StandupContactEnergy}[task]
    return wrapper(env)


def gym_spec(task: str) -> gymnasium.envs.registration.EnvSpec:
    """The Gymnasium spec of a task; ``gymnasium.make`` takes it with no registration."""
    task_spec(task)  # an unknown name lists the known ones
    return gymnasium.envs.registration.EnvSpec(
        id=task, entry_point="espo_ros.envs.tasks:make_safe_env", kwargs={"task": task},
        max_episode_steps=EPISODE_STEPS)


def register_tasks() -> None:
    """Registers every task with Gymnasium, so ``gymnasium.make(name)`` finds it.

    An explicit call (the entry points make it), never a side effect of an import.
    Idempotent.
    """
    for name in TASKS:
        if name not in gymnasium.registry:
            spec = gym_spec(name)
            gymnasium.register(id=spec.id, entry_point=spec.entry_point, kwargs=spec.kwargs,
                               max_episode_steps=spec.max_episode_steps)
