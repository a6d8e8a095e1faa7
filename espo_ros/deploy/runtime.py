"""What the policy node decides for each input, ROS-free: the node only converts messages.

``PolicyRuntime.act`` turns one observation into one command: the watchdog first (a bad
observation gets the hold/zero command and a reason, never the policy's answer), then the
safety monitor (with ``cost_source="observation"`` the task's cost of that observation;
above the limit it can switch to the configured fallback for the rest of the episode), then
the policy (mean action, or a sample from its seeded generator), clipped to its bounds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from espo_ros.deploy.policy import LAST, Policy, check_sizes, load_policy
from espo_ros.deploy.safety import (
    ERROR,
    FALLBACKS,
    WATCHDOG_FALLBACKS,
    CostStatus,
    SafetyMonitor,
    Watchdog,
    fallback_action,
    observation_cost,
)

COST_SOURCES = ("none", "topic", "observation")


@dataclass(frozen=True)
class RuntimeSettings:
    """The node's parameters that the runtime uses (docs/policy-node.md lists them all)."""

    policy_file: str
    policy_epoch: int = LAST
    obs_dim: int = 0  # 0: whatever the policy has
    act_dim: int = 0
    deterministic: bool = True
    seed: int = 0
    observation_timeout: float = 0.5  # 0: no staleness check
    hold_mode: str = "hold"  # the watchdog's and deactivate's command: hold or zero
    cost_source: str = "none"
    cost_limit: float = -1.0  # < 0: the run's own
    warn_fraction: float = 0.8
    episode_steps: int = 1000
    cost_fallback: str = "none"  # none, hold, zero or safe_policy
    safe_policy_file: str = ""

    def check(self) -> None:
        """Refuses settings that do not fit together, in one line each."""
        if not self.policy_file:
            raise ValueError("parameter policy_file is empty; expected a checkpoint "
                             "(.safetensors), a run folder or a record (.mcap)")
        if self.hold_mode not in WATCHDOG_FALLBACKS:
            raise ValueError(f"parameter hold_mode:={self.hold_mode} is invalid; expected "
                             f"one of {', '.join(WATCHDOG_FALLBACKS)}")
        if self.cost_source not in COST_SOURCES:
            raise ValueError(f"parameter cost_source:={self.cost_source} is invalid; expected "
                             f"one of {', '.join(COST_SOURCES)}")
        if self.cost_fallback not in ("none", *FALLBACKS):
            raise ValueError(f"parameter cost_fallback:={self.cost_fallback} is invalid; "
                             f"expected one of none, {', '.join(FALLBACKS)}")
        if self.cost_fallback != "none" and self.cost_source == "none":
            raise ValueError(f"parameter cost_fallback:={self.cost_fallback} needs a cost: "
                             "set cost_source to topic or observation")
        if (self.cost_fallback == "safe_policy") != bool(self.safe_policy_file):
            raise ValueError("parameters cost_fallback:=safe_policy and safe_policy_file go "
                             "together: set both or neither")


@dataclass(frozen=True)
class Decision:
    """One command and why: ``by`` is policy, safe_policy, hold or zero."""

    action: np.ndarray
    by: str
    problem: str | None = None  # the watchdog's reason for a fallback
    cost: CostStatus | None = None  # the monitor after this observation's cost


class PolicyRuntime:
    """A loaded policy (and optional safe policy) with its monitor and watchdog."""

    def __init__(self, settings: RuntimeSettings, policy: Policy,
                 safe_policy: Policy | None = None):
        self.settings = settings
        self.policy = policy
        self.safe_policy = safe_policy
        limit = settings.cost_limit if settings.cost_limit >= 0 else policy.cost_limit
        self.monitor = SafetyMonitor(limit, settings.warn_fraction, settings.episode_steps)
        self.watchdog = Watchdog(policy.obs_dim, settings.observation_timeout)
        self.cost_of = (observation_cost(policy.task)
                        if settings.cost_source == "observation" else None)
        self.generator = (None if settings.deterministic
                          else torch.Generator().manual_seed(settings.seed))
        self.last_action: np.ndarray | None = None
        self.last_obs_s: float | None = None
        self.started_s = 0.0
        self.stale_reported = False  # the stale command is sent once per silence

    @classmethod
    def load(cls, settings: RuntimeSettings) -> PolicyRuntime:
        """Loads and checks everything ``configure`` needs; raises a one-line ValueError."""
        settings.check()
        policy = load_policy(settings.policy_file, settings.policy_epoch)
        check_sizes(policy, settings.obs_dim, settings.act_dim)
        safe = None
        if settings.safe_policy_file:
            safe = load_policy(settings.safe_policy_file)
            check_sizes(safe, policy.obs_dim, policy.act_dim, what="safe policy")
        return cls(settings, policy, safe)

    # ------------------------------------------------------------------ lifecycle
    def start(self, now_s: float) -> None:
        """Activation: a new episode for the monitor; the watchdog's clock starts now."""
        self.monitor.reset()
        self.last_obs_s = None
        self.started_s = now_s
        self.stale_reported = False

    def hold_command(self) -> Decision:
        mode = self.settings.hold_mode
        return Decision(fallback_action(mode, self.last_action, self.policy.action_low,
                                        self.policy.action_high), mode)

    # ------------------------------------------------------------------- inputs
    def _command(self, decision: Decision) -> Decision:
        self.last_action = decision.action
        return decision

    def act(self, obs: np.ndarray, now_s: float) -> Decision:
        """The command for one observation received at ``now_s`` (seconds, any clock)."""
        obs = np.asarray(obs, dtype=np.float64).reshape(-1)
        problem = self.watchdog.problem(obs)
        if problem is not None:
            hold = self.hold_command()
            return self._command(Decision(hold.action, hold.by, problem))
        self.last_obs_s = now_s
        self.stale_reported = False
        status = self.monitor.add(self.cost_of(obs)) if self.cost_of is not None else None
        if self.settings.cost_fallback != "none" and self.monitor.level == ERROR:
            mode = self.settings.cost_fallback
            if mode == "safe_policy":
                action = self.safe_policy.act(obs, self.generator)
            else:
                action = fallback_action(mode, self.last_action, self.policy.action_low,
                                         self.policy.action_high)
            return self._command(Decision(action, mode, None, status))
        return self._command(Decision(self.policy.act(obs, self.generator), "policy", None,
                                      status))

    def on_cost(self, cost: float) -> CostStatus:
        """One step's cost from the cost topic."""
        return self.monitor.add(float(cost))

    def check_stale(self, now_s: float) -> Decision | None:
        """The hold command with the reason when the observations have just stopped, else
        None: once per silence (a command that repeats would answer no observation, and
        the robot keeps the last command it got, or stops on its own command timeout)."""
        if self.stale_reported:
            return None
        age = None if self.last_obs_s is None else now_s - self.last_obs_s
        if age is None and now_s - self.started_s <= self.watchdog.timeout_s:
            return None  # just activated: the first observation may still be on its way
        problem = self.watchdog.stale(age)
        if problem is None:
            return None
        self.stale_reported = True
        hold = self.hold_command()
        return self._command(Decision(hold.action, hold.by, problem))
