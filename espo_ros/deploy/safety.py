"""Safety monitor, observation cost, watchdog and fallback commands, ROS-free.

The monitor sums the per-step cost of the running episode and compares it with the run's
cost limit: WARN from ``warn_fraction`` of the limit, ERROR above it. The watchdog decides
whether an observation may reach the policy (its size, finite values, its age); when it may
not, the command is the fallback (the last command held, or zero), never the policy's
answer to a bad input. Levels are DiagnosticStatus's numbers (0 OK, 1 WARN, 2 ERROR) as
plain ints, so this module needs no ROS.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from espo_ros.envs.tasks import VelocityCost, make_safe_env, task_spec, velocity_cost

OK, WARN, ERROR = 0, 1, 2
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR"}
FALLBACKS = ("hold", "zero", "safe_policy")
WATCHDOG_FALLBACKS = ("hold", "zero")  # a safe policy needs the valid observation missing


@dataclass(frozen=True)
class CostStatus:
    """Where the running episode stands against the limit after one step's cost."""

    level: int
    episode_cost: float
    limit: float
    steps: int
    message: str


class SafetyMonitor:
    """Running episodic cost against ``limit``; an episode is ``episode_steps`` costs."""

    def __init__(self, limit: float, warn_fraction: float = 0.8, episode_steps: int = 1000):
        if not (math.isfinite(limit) and limit >= 0):
            raise ValueError(f"cost limit {limit} is invalid: expected a finite number >= 0")
        if not 0.0 < warn_fraction <= 1.0:
            raise ValueError(f"warn_fraction {warn_fraction} is invalid: expected "
                             "0 < warn_fraction <= 1")
        self.limit = float(limit)
        self.warn_fraction = float(warn_fraction)
        self.episode_steps = int(episode_steps)
        self.episode_cost = 0.0
        self.steps = 0
        self.episodes = 0
        self.bad_costs = 0

    def reset(self) -> None:
        """A new episode (activation, or ``episode_steps`` costs summed)."""
        self.episode_cost = 0.0
        self.steps = 0

    @property
    def level(self) -> int:
        if self.episode_cost > self.limit:
            return ERROR
        if self.episode_cost >= self.warn_fraction * self.limit:
            return WARN
        return OK

    def add(self, cost: float) -> CostStatus:
        """Adds one step's cost (a cost that is not finite and >= 0 is counted, not
        summed, and reported as ERROR: the monitor cannot vouch for that step)."""
        if self.steps >= self.episode_steps:
            self.episodes += 1
            self.reset()
        if not (math.isfinite(cost) and cost >= 0.0):
            self.bad_costs += 1
            return CostStatus(ERROR, self.episode_cost, self.limit, self.steps,
                              f"cost {cost} is invalid (expected a finite number >= 0); "
                              f"{self.bad_costs} such cost(s) ignored")
        self.episode_cost += float(cost)
        self.steps += 1
        level = self.level
        where = (f"episode cost {self.episode_cost:g} after {self.steps} of "
                 f"{self.episode_steps} steps, limit {self.limit:g}")
        message = {OK: where, WARN: f"near the cost limit: {where}",
                   ERROR: f"above the cost limit: {where}"}[level]
        return CostStatus(level, self.episode_cost, self.limit, self.steps, message)


def observation_cost(task: str) -> Callable[[np.ndarray], float]:
    """The task's own cost, computed from one observation.

    For the velocity tasks (Safety-Gymnasium's cost: 1 when the speed is above the task's
    threshold) whose observation is joint positions (all but the root's x or x, y) and
    velocities: the speed is the root's velocity in the observation, the threshold and
    the planar/forward choice the task's own (its VelocityCost wrapper). The sim measures
    the speed as the displacement over the step, the observation holds the velocity at its
    end, so a step close to the threshold can differ; a cost topic from the robot is exact.
    """
    spec = task_spec(task)
    env = make_safe_env(task)
    try:
        if not isinstance(env, VelocityCost):
            raise ValueError(f"{task}'s cost ({spec.cost_description}) is not a function of "
                             "the observation; use cost_source:=topic")
        model, data = env.unwrapped.model, env.unwrapped.data
        obs_dim = int(np.prod(env.observation_space.shape))
        excluded = model.nq + model.nv - obs_dim
        if excluded not in (1, 2):
            raise ValueError(f"{task}'s observation is not joint positions and velocities "
                             "alone, so its speed is not read from it; use "
                             "cost_source:=topic")
        index = model.nq - excluded  # the first velocity: the root's x
        obs, _ = env.reset(seed=0)
        obs, *_ = env.step(np.zeros(env.action_space.shape))
        if not np.isclose(obs[index], np.clip(data.qvel[0], -10, 10)):
            raise ValueError(f"{task}: the root's x velocity is not observation[{index}]")
        threshold, planar = float(env.threshold), bool(env.planar)
    finally:
        env.close()

    def cost(observation: np.ndarray) -> float:
        vx = float(observation[index])
        speed = math.hypot(vx, float(observation[index + 1])) if planar else vx
        return velocity_cost(speed, threshold)

    return cost


class Watchdog:
    """Whether an observation may reach the policy: its size, its values, its age."""

    def __init__(self, obs_dim: int, timeout_s: float):
        self.obs_dim = int(obs_dim)
        self.timeout_s = float(timeout_s)  # 0: no staleness check

    def problem(self, obs: np.ndarray) -> str | None:
        """Why ``obs`` must not reach the policy, or None."""
        if obs.shape != (self.obs_dim,):
            return (f"observation of {obs.size} values, expected {self.obs_dim} (size "
                    "mismatch)")
        bad = np.flatnonzero(~np.isfinite(obs))
        if bad.size:
            return (f"non-finite observation: {bad.size} value(s) not finite, first at index "
                    f"{int(bad[0])} ({obs[bad[0]]})")
        return None

    def stale(self, age_s: float | None) -> str | None:
        """Why the newest observation is too old (None: none since activation), or None."""
        if self.timeout_s <= 0:
            return None
        if age_s is None:
            return f"no observation within the timeout of {self.timeout_s:g} s"
        if age_s > self.timeout_s:
            return (f"stale observation: the last one is {age_s:.3f} s old (timeout "
                    f"{self.timeout_s:g} s)")
        return None


def stamp_problem(age_s: float | None, timeout_s: float) -> str | None:
    """Why an observation whose header stamp is ``age_s`` behind the receiver's clock must
    not reach the policy (None: no stamp, or fresh enough). A message can arrive at once and
    still be old: a driver's stale buffer, a replayed bag, a clock that jumped. A stamp ahead
    of the clock by more than the timeout is refused too (clocks that disagree)."""
    if age_s is None or timeout_s <= 0 or abs(age_s) <= timeout_s:
        return None
    if age_s < 0:
        return (f"observation stamped {-age_s:.3f} s ahead of this node's clock (stamp_timeout "
                f"{timeout_s:g} s): are the clocks synchronised?")
    return (f"stale stamp: the observation was stamped {age_s:.3f} s ago (stamp_timeout "
            f"{timeout_s:g} s)")


def fallback_action(mode: str, last: np.ndarray | None, low: np.ndarray,
                    high: np.ndarray) -> np.ndarray:
    """``hold``: the last command (zero before any); ``zero``: zero, both within bounds."""
    if mode == "hold" and last is not None:
        return np.clip(last, low, high)
    if mode not in ("hold", "zero"):
        raise ValueError(f"fallback {mode!r} has no fixed command; expected hold or zero")
    return np.clip(np.zeros_like(low), low, high)
