"""The policy node's parameters: each declared with a description and, where it has one, a
range; read (and checked, one line per problem) at every configure, so they may be changed
while the node is unconfigured."""

from __future__ import annotations

from dataclasses import dataclass

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from espo_ros.config_ranges import SEED_LIMIT
from espo_ros.deploy.joints import FIELDS, parse_layout
from espo_ros.deploy.runtime import COST_SOURCES, RuntimeSettings
from espo_ros.deploy.safety import FALLBACKS, WATCHDOG_FALLBACKS

INPUT_TYPES = ("array", "joint_state")
TRAJECTORY_FIELDS = ("positions", "velocities", "accelerations", "effort")
BIG = 1 << 31

# name: (default or array type, description, range) -- the one list of the node's parameters.
PARAMETERS: dict[str, tuple] = {
    "policy_file": ("", "checkpoint (.safetensors), run folder or record (.mcap) to load", None),
    "policy_epoch": (-1, "a record's PolicyCheckpoint of this epoch (-1: the last)",
                     (-1, BIG)),
    "obs_dim": (0, "declared observation size; configure fails if the policy's differs "
                "(0: the policy's)", (0, 1 << 20)),
    "act_dim": (0, "declared action size; configure fails if the policy's differs "
                "(0: the policy's)", (0, 1 << 20)),
    "input_type": ("array", f"observation message: {' or '.join(INPUT_TYPES)} "
                   "(std_msgs/Float64MultiArray or sensor_msgs/JointState)", None),
    "joint_names": (Parameter.Type.STRING_ARRAY, "joint_state: the joints, in observation "
                    "order", None),
    "joint_fields": (["position", "velocity"], f"joint_state: fields ({', '.join(FIELDS)}) "
                     "taken field by field: all positions, then all velocities", None),
    "joint_layout": (Parameter.Type.STRING_ARRAY, "joint_state: JOINT/FIELD entries in "
                     "observation order (overrides joint_names/joint_fields)", None),
    "observation_topic": ("observation", "observations in", None),
    "observation_reliability": ("reliable", "QoS reliability of the observation (and cost) "
                                "subscription: reliable, best_effort (sensor-data drivers) "
                                "or best_available", None),
    "action_topic": ("action", "actions out (std_msgs/Float64MultiArray)", None),
    "trajectory_topic": ("", "also publish each action as trajectory_msgs/JointTrajectory "
                         "here (empty: off)", None),
    "trajectory_field": ("effort", f"the JointTrajectoryPoint field holding the action: "
                         f"{', '.join(TRAJECTORY_FIELDS)}", None),
    "trajectory_time_from_start": (0.02, "time_from_start of the trajectory point (s)",
                                   (0.0, 3600.0)),
    "action_joint_names": (Parameter.Type.STRING_ARRAY, "joint_names of the trajectory, one "
                           "per action (empty: action_0, action_1, ...)", None),
    "cost_topic": ("cost", "per-step cost in (std_msgs/Float64), cost_source topic", None),
    "episode_cost_topic": ("episode_cost", "running episodic cost out (std_msgs/Float64)",
                           None),
    "deterministic": (True, "act with the mean action (false: sample, seeded)", None),
    "seed": (0, "seed of the sampling generator", (0, SEED_LIMIT - 1)),
    "observation_timeout": (0.5, "seconds without an observation before the watchdog "
                            "commands hold_mode (0: never)", (0.0, 3600.0)),
    "stamp_timeout": (1.0, "joint_state input: the oldest header stamp (seconds behind the "
                      "node's clock, or ahead of it) the watchdog lets reach the policy; a "
                      "zero stamp is taken as no stamp (0: never judged)", (0.0, 3600.0)),
    "hold_mode": ("hold", f"the watchdog's and deactivate's command: "
                  f"{' or '.join(WATCHDOG_FALLBACKS)} (the last command, or zero)", None),
    "cost_source": ("none", f"the safety monitor's cost: {', '.join(COST_SOURCES)} (topic: "
                    "cost_topic; observation: the task's cost of each observation)", None),
    "cost_limit": (-1.0, "episodic cost limit (-1: the run's own)", (-1.0, 1e12)),
    "warn_fraction": (0.8, "WARN on /diagnostics from this fraction of the limit",
                      (0.01, 1.0)),
    "episode_steps": (1000, "steps per episode of the monitor (the tasks' 1000)", (1, BIG)),
    "cost_fallback": ("none", f"above the limit, for the rest of the episode: none, "
                      f"{', '.join(FALLBACKS)}", None),
    "safe_policy_file": ("", "cost_fallback safe_policy: its checkpoint or record", None),
    "autostart": (False, "configure and activate at start (unmanaged)", None),
}
PARAMETER_NAMES = list(PARAMETERS)
RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE,
               "best_effort": ReliabilityPolicy.BEST_EFFORT,
               "best_available": ReliabilityPolicy.BEST_AVAILABLE}
CHOICES = {"input_type": INPUT_TYPES, "trajectory_field": TRAJECTORY_FIELDS,
           "observation_reliability": tuple(RELIABILITY)}


@dataclass(frozen=True)
class NodeSettings:
    runtime: RuntimeSettings
    input_type: str
    layout: list[tuple[str, str]]
    observation_topic: str
    observation_reliability: str
    action_topic: str
    trajectory_topic: str
    trajectory_field: str
    trajectory_time_from_start: float
    action_joint_names: list[str]
    cost_topic: str
    episode_cost_topic: str
    stamp_timeout: float = 1.0


def declare_parameters(node) -> None:
    """Declares every parameter; only ``autostart`` is read-only (it acts at start)."""
    for name, (default, description, bounds) in PARAMETERS.items():
        descriptor = ParameterDescriptor(description=description,
                                         read_only=name == "autostart")
        if isinstance(bounds, tuple) and isinstance(default, float):
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(bounds[0]), to_value=float(bounds[1]), step=0.0)]
            descriptor.description += f" ({bounds[0]:g} to {bounds[1]:g})"
        elif isinstance(bounds, tuple):
            descriptor.integer_range = [IntegerRange(from_value=bounds[0],
                                                     to_value=bounds[1], step=1)]
        node.declare_parameter(name, default, descriptor)
    node.add_on_set_parameters_callback(lambda params: _only_unconfigured(node, params))


def _only_unconfigured(node, params) -> SetParametersResult:
    """Parameters take effect at configure: refuse a change that would silently not."""
    if node.settings is not None:
        return SetParametersResult(successful=False, reason=(
            "parameters are read at configure: clean up the node (ros2 lifecycle set "
            "... cleanup), set them, then configure again"))
    return SetParametersResult(successful=True)


def _value(node, name: str):
    try:
        return node.get_parameter(name).value
    except ParameterUninitializedException:  # an array parameter nobody set
        return []


def read_settings(node) -> NodeSettings:
    v = {name: _value(node, name) for name in PARAMETERS}
    for name, choices in CHOICES.items():
        if v[name] not in choices:
            raise ValueError(f"parameter {name}:={v[name]} is invalid; expected one of "
                             f"{', '.join(choices)}")
    for name in ("observation_topic", "action_topic", "cost_topic", "episode_cost_topic"):
        if not v[name]:
            raise ValueError(f"parameter {name} is empty; expected a topic name")
    runtime = RuntimeSettings(
        policy_file=v["policy_file"], policy_epoch=v["policy_epoch"], obs_dim=v["obs_dim"],
        act_dim=v["act_dim"], deterministic=v["deterministic"], seed=v["seed"],
        observation_timeout=v["observation_timeout"], hold_mode=v["hold_mode"],
        cost_source=v["cost_source"], cost_limit=v["cost_limit"],
        warn_fraction=v["warn_fraction"], episode_steps=v["episode_steps"],
        cost_fallback=v["cost_fallback"], safe_policy_file=v["safe_policy_file"])
    layout = (parse_layout(v["joint_names"], v["joint_fields"], v["joint_layout"])
              if v["input_type"] == "joint_state" else [])
    return NodeSettings(runtime, v["input_type"], layout, v["observation_topic"],
                        v["observation_reliability"], v["action_topic"], v["trajectory_topic"],
                        v["trajectory_field"],
                        float(v["trajectory_time_from_start"]), list(v["action_joint_names"]),
                        v["cost_topic"], v["episode_cost_topic"], float(v["stamp_timeout"]))


def observation_qos(reliability: str, depth: int = 1) -> QoSProfile:
    """The newest observation only (depth 1); a reliable reader never matches a best-effort
    (sensor data) publisher, and the mismatch is silent: hence the parameter."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=RELIABILITY[reliability])
