"""The topic contract in one place: names, message types, QoS, record metadata, modes, exit codes.

Plain data only (no rclpy, no torch): the nodes turn the QoS profiles into rclpy ones
(``espo_ros.ros.qos``), the recorder writes them as rosbag2's ``offered_qos_profiles``
(``espo_ros.record.qos``), and the report finds topics by these names. Topic names are
relative to a namespace (``/espo`` by default, remappable with ``-r __ns:=...``); only the
graph-wide ones (``/clock``, ``/diagnostics``) are absolute.
"""

from __future__ import annotations

from dataclasses import dataclass

# ------------------------------------------------------------------------------ names
DEFAULT_NAMESPACE = "/espo"

SIM_SPEC = "sim/spec"
SIM_TRANSITIONS = "sim/transitions"
SIM_RESET = "sim/reset"
SIM_MARKERS = "sim/markers"  # one env's scene, when the sim node is asked (markers_env)
LEARNER_COMMAND = "learner/command"
LEARNER_STATS = "learner/stats"
LEARNER_POLICY = "learner/policy"
LEARNER_RUN_INFO = "learner/run_info"
CLOCK = "/clock"
DIAGNOSTICS = "/diagnostics"

ENV_SPEC_TYPE = "espo_msgs/msg/EnvSpec"
STEP_BATCH_TYPE = "espo_msgs/msg/StepBatch"
COMMAND_BATCH_TYPE = "espo_msgs/msg/CommandBatch"
UPDATE_STATS_TYPE = "espo_msgs/msg/UpdateStats"
POLICY_CHECKPOINT_TYPE = "espo_msgs/msg/PolicyCheckpoint"
RUN_INFO_TYPE = "espo_msgs/msg/RunInfo"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
RESET_TYPE = "espo_msgs/srv/Reset"
MARKER_ARRAY_TYPE = "visualization_msgs/msg/MarkerArray"

SEED_MAX = 2**63 - 1
"""Seeds travel as int64 (Reset.seed, EnvSpec.seed): env i's seed + offset + i stays below."""


FOREIGN_PREFIX = "/_foreign"
"""Where a recorder writes a learner output (stats, policy, run info) that is not the run's
own: a hidden name (a token with a leading ``_``, as ROS 2 marks hidden topics), so the
record keeps the evidence and no reader takes it for the run's."""


def foreign_topic(topic: str) -> str:
    """The hidden topic a recorder writes ``topic``'s foreign messages on."""
    return FOREIGN_PREFIX + topic


def is_foreign_topic(topic: str) -> bool:
    """Whether ``topic`` holds foreign messages (:func:`foreign_topic`)."""
    return topic.startswith(FOREIGN_PREFIX + "/")


def in_namespace(namespace: str, relative: str) -> str:
    """The absolute name of ``relative`` in ``namespace`` (absolute names stay as they are)."""
    if relative.startswith("/"):
        return relative
    return f"{namespace.rstrip('/')}/{relative}"


# -------------------------------------------------------------------------------- QoS
@dataclass(frozen=True)
class QosProfile:
    """One QoS profile, in rmw's words: what a publisher offers and rosbag2 records.

    Policies are rmw strings (or rmw enum ints, as rclpy's enums carry them); durations are
    nanoseconds or ``(sec, nsec)``, 0 meaning unspecified.
    """

    reliability: str | int = "reliable"
    """reliable, best_effort, system_default, best_available (or the rmw int)."""
    durability: str | int = "volatile"
    """volatile, transient_local, system_default, best_available (or the rmw int)."""
    history: str | int = "keep_last"
    """keep_last, keep_all, system_default (or the rmw int)."""
    depth: int = 10
    """History depth."""
    deadline: int | tuple[int, int] = 0
    """Deadline in ns or (sec, nsec); 0 = unspecified."""
    lifespan: int | tuple[int, int] = 0
    """Lifespan in ns or (sec, nsec); 0 = unspecified."""
    liveliness: str | int = "system_default"
    """system_default, automatic, manual_by_topic, best_available (or the rmw int)."""
    liveliness_lease_duration: int | tuple[int, int] = 0
    """Liveliness lease duration in ns or (sec, nsec); 0 = unspecified."""
    avoid_ros_namespace_conventions: bool = False
    """Passed through as-is."""


# Step and command path: reliable, keep_last. Lockstep keeps one message in flight for the
# learner, but a reliable KEEP_LAST writer drops its oldest sample when the history is full,
# so a recorder that lags (a loaded machine) would lose messages with depth 10. The depth
# is not part of QoS matching: a deep history costs memory only (~2 MB at N = 16).
STEP_QOS = QosProfile(reliability="reliable", durability="volatile", depth=1000)
# Latched: a late subscriber (learner, recorder, dashboard) still gets the last one.
LATCHED_QOS = QosProfile(reliability="reliable", durability="transient_local", depth=1)
STATS_QOS = QosProfile(reliability="reliable", durability="volatile", depth=1000)
DIAGNOSTICS_QOS = QosProfile(reliability="reliable", durability="volatile", depth=10)
# Reliable volatile, as RViz's and Foxglove's marker subscriptions ask; deep, so that a
# recorder behind for a moment keeps every scene (a few KB each).
MARKERS_QOS = QosProfile(reliability="reliable", durability="volatile", depth=100)
# A subscriber that must not drop (the recorder, a replay target) keeps at least this many.
DEEP_HISTORY = 1000
# The recorder's reader history: one queue per topic, shared by every writer of it, so a
# flood of foreign messages fills it too and must not crowd out the run's own messages
# (docs/benchmarks.md, the soak). Memory grows only with the backlog (~2 KB a message at
# N = 16).
RECORDER_HISTORY = 20_000


# ------------------------------------------------------------------- the run's topics
@dataclass(frozen=True)
class Topic:
    """One topic of a run: absolute name, message type (pkg/msg/Type) and QoS."""

    name: str
    type_name: str
    qos: QosProfile


def sim_topics(namespace: str) -> list[Topic]:
    """The topics one sim node and the learner exchange in ``namespace``."""
    return [Topic(in_namespace(namespace, SIM_SPEC), ENV_SPEC_TYPE, LATCHED_QOS),
            Topic(in_namespace(namespace, SIM_TRANSITIONS), STEP_BATCH_TYPE, STEP_QOS),
            Topic(in_namespace(namespace, LEARNER_COMMAND), COMMAND_BATCH_TYPE, STEP_QOS),
            # Only when the sim publishes markers (off by default): no channel otherwise.
            Topic(in_namespace(namespace, SIM_MARKERS), MARKER_ARRAY_TYPE, MARKERS_QOS)]


def learner_topics(namespace: str) -> list[Topic]:
    """What the learner in ``namespace`` publishes for everyone."""
    return [Topic(in_namespace(namespace, LEARNER_STATS), UPDATE_STATS_TYPE, STATS_QOS),
            Topic(in_namespace(namespace, LEARNER_POLICY), POLICY_CHECKPOINT_TYPE, LATCHED_QOS),
            # Latched: any recorder (ros2 bag record too) gets what the run is, however late.
            Topic(in_namespace(namespace, LEARNER_RUN_INFO), RUN_INFO_TYPE, LATCHED_QOS)]


def run_topics(sim_namespaces: list[str],
               learner_namespace: str = DEFAULT_NAMESPACE) -> list[Topic]:
    """Every topic of a run whose sims are in ``sim_namespaces``: what a record holds."""
    topics = [t for ns in sim_namespaces for t in sim_topics(ns)]
    return topics + learner_topics(learner_namespace) + [
        Topic(CLOCK, CLOCK_TYPE, STEP_QOS),
        Topic(DIAGNOSTICS, DIAGNOSTICS_TYPE, DIAGNOSTICS_QOS)]


# ----------------------------------------------------------------- record metadata
RUN_METADATA = "espo_run"
"""MCAP metadata record: what the run was (task, algo, seed, settings, versions, ...)."""
RECORDING_REPORT = "espo_recording"
"""MCAP metadata record: per topic what the recorder received, wrote, found missing in the
run's own session and received from outside it (foreign); see docs/recording.md."""

# ---------------------------------------------------------------------- update modes
REWARD, COST, SOFT, LAGRANGIAN = "reward", "cost", "soft", "lagrangian"
MODES = (REWARD, SOFT, COST, LAGRANGIAN)
"""What an update's policy step optimised: reward only, both (soft region), cost only, or
the Lagrangian of the two."""

# ------------------------------------------------------------------------ exit codes
# docs/ros.md ("Exit codes") has the table of which command or node exits with which.
EXIT_OK = 0
"""Done; for a node also stopped by SIGINT or SIGTERM (ROS convention)."""
EXIT_RECORD_INCOMPLETE = 1
"""espo info: the file has no summary/footer (repair a copy with espo recover)."""
EXIT_USAGE = 2
"""Bad input: a setting, a file, a task, sims that do not fit the run."""
EXIT_SIM_TIMEOUT = 3
"""A sim node did not answer, none was found within its timeout, or its process died."""
EXIT_IDLE = 4
"""sim_node: no command within idle_timeout."""
EXIT_RECORD_FAILED = 5
"""The record is broken or lost messages: the recorder died, hung or could not write."""
RESTART_ENV = "ESPO_RESTART"
"""Set by `espo train --restarts` for a learner it starts again: "K of N: why"."""
RESTART_STATUS = ": restart"
"""How the /diagnostics status a restarted learner publishes at its start is named ends
(``<learner>: restart``): the record of each restarted session says why it began."""
EXIT_NO_RECORDER = 6
"""learner_node (wait_for_recorder): no recorder subscribed within connect_timeout."""
EXIT_CHECKPOINT_FAILED = 7
"""A checkpoint could not be written (disk full, a file size limit, an I/O error); the last
whole checkpoint, if any, stays."""
EXIT_SIGNAL_BASE = 128
"""A process ended by signal N is reported as 128 + N (137 for SIGKILL), as shells do."""
EXIT_INTERRUPTED = 130
"""espo: stopped by Ctrl-C / SIGINT (128 + SIGINT)."""
EXIT_TERMINATED = 143
"""espo: stopped by SIGTERM (128 + SIGTERM)."""
