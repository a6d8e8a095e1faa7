"""policy_node: a trained policy acting on a robot (or a sim) as an rclpy lifecycle node.

configure loads the policy (policy_file: a checkpoint, a run folder or a record's
PolicyCheckpoint, safetensors only) and checks obs_dim/act_dim; activate starts acting on
each observation; deactivate publishes the hold (or zero) command and stops; cleanup and
shutdown free everything. autostart:=true configures and activates at start (unmanaged).

Topics (relative to the node's namespace; remap with -r observation:=/my/topic):
  observation (std_msgs/Float64MultiArray, or sensor_msgs/JointState with input_type
  joint_state), action (std_msgs/Float64MultiArray), optionally trajectory_topic
  (trajectory_msgs/JointTrajectory), cost (std_msgs/Float64, in, cost_source topic),
  episode_cost (std_msgs/Float64, out), /diagnostics (safety monitor and watchdog).
"""

from __future__ import annotations

import sys
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleNode, State, TransitionCallbackReturn
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from espo_ros.contract import DIAGNOSTICS, EXIT_USAGE
from espo_ros.deploy.joints import JointLayout
from espo_ros.deploy.runtime import Decision, PolicyRuntime
from espo_ros.deploy.safety import ERROR, OK, WARN, CostStatus, stamp_problem
from espo_ros.protocol import RateLimit
from espo_ros.ros.convert import diagnostic_msg
from espo_ros.ros.node_main import NodeEntry, NodeRun, destroy_and_shut_down, node_main
from espo_ros.ros.qos import DIAGNOSTICS_QOS
from policy_node.params import (
    PARAMETER_NAMES,
    NodeSettings,
    declare_parameters,
    observation_qos,
    read_settings,
)


class PolicyNode(LifecycleNode):
    def __init__(self) -> None:
        super().__init__("policy_node")
        self.finished = Future()  # done a moment after shutdown: the process ends, exit 0
        declare_parameters(self)
        self.settings: NodeSettings | None = None
        self.runtime: PolicyRuntime | None = None
        self.layout: JointLayout | None = None
        self.active = False
        self.entities: list = []  # what configure created and cleanup destroys
        self.fqn = self.get_fully_qualified_name()
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, DIAGNOSTICS_QOS)
        self.diag_limit = RateLimit(per_second=5)
        self.last_levels: dict[str, int] = {}
        self.counts = {"actions": 0, "fallbacks": 0}
        self.failure: str | None = None  # why the last configure failed
        if self.get_parameter("autostart").value:
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise ValueError(self.failure or "configure failed")
            self.trigger_activate()

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: State) -> TransitionCallbackReturn:
        self.failure = None
        try:
            settings = read_settings(self)
            runtime = PolicyRuntime.load(settings.runtime)
            layout = (JointLayout(settings.layout) if settings.input_type == "joint_state"
                      else None)
            if layout is not None and len(layout) != runtime.policy.obs_dim:
                raise ValueError(f"the joint layout gives {len(layout)} observation values, "
                                 f"the policy takes {runtime.policy.obs_dim}")
            if settings.trajectory_topic and len(settings.action_joint_names) not in (
                    0, runtime.policy.act_dim):
                raise ValueError(f"action_joint_names has {len(settings.action_joint_names)} "
                                 f"names, the policy has {runtime.policy.act_dim} actions")
        except (ValueError, OSError) as err:  # CheckpointError, RecordError are ValueErrors
            self.failure = " ".join(str(err).split())
            if not self.get_parameter("autostart").value:  # else main prints the one line
                self.get_logger().error(f"configure failed: {self.failure}")
            # ChangeState answers only success=false: the reason goes on /diagnostics too.
            self.diagnose("configure", ERROR, f"configure failed: {self.failure}", {},
                          log=False)
            return TransitionCallbackReturn.FAILURE
        self.settings, self.runtime, self.layout = settings, runtime, layout
        self._create_entities(settings)
        p = runtime.policy
        self.get_logger().info(
            f"configured: {p.task} policy from {p.source} (obs {p.obs_dim}, act {p.act_dim}, "
            f"{'mean action' if settings.runtime.deterministic else 'sampled actions'}); "
            f"cost limit {runtime.monitor.limit:g} ({settings.runtime.cost_source}); "
            f"observations on {self.resolve_topic_name(settings.observation_topic)}")
        return super().on_configure(state)

    def _create_entities(self, s: NodeSettings) -> None:
        qos = observation_qos(s.observation_reliability)
        msg_type = JointState if s.input_type == "joint_state" else Float64MultiArray
        self.action_pub = self.create_lifecycle_publisher(Float64MultiArray, s.action_topic, 10)
        self.cost_pub = self.create_lifecycle_publisher(Float64, s.episode_cost_topic, 10)
        self.traj_pub = (self.create_lifecycle_publisher(JointTrajectory, s.trajectory_topic, 10)
                         if s.trajectory_topic else None)
        self.entities = [self.action_pub, self.cost_pub] + (
            [self.traj_pub] if self.traj_pub else [])
        self.subs = [self.create_subscription(msg_type, s.observation_topic,
                                              self.on_observation, qos)]
        if s.runtime.cost_source == "topic":
            # Every cost counts: a deep history, not the newest-only of observations.
            deep = observation_qos(s.observation_reliability, depth=100)
            self.subs.append(self.create_subscription(Float64, s.cost_topic, self.on_cost,
                                                      deep))
        timeout = s.runtime.observation_timeout
        self.watchdog_timer = (self.create_timer(max(timeout / 4, 0.005), self.on_watchdog)
                               if timeout > 0 else None)
        self.dims = [MultiArrayDimension(label="action", size=self.runtime.policy.act_dim,
                                         stride=self.runtime.policy.act_dim)]

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        self.runtime.start(time.monotonic())
        self.active = True
        self.get_logger().info("active: acting on every observation")
        return super().on_activate(state)

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        self.active = False
        hold = self.runtime.hold_command()
        self.publish_action(hold)  # publishers are still active until super() below
        self.get_logger().info(f"inactive: published the {hold.by} command and stopped")
        return super().on_deactivate(state)

    def on_cleanup(self, state: State) -> TransitionCallbackReturn:
        self._free()
        self.get_logger().info("cleaned up: policy and topics freed")
        return super().on_cleanup(state)

    def on_shutdown(self, state: State) -> TransitionCallbackReturn:
        if self.active:
            self.on_deactivate(state)
        self._free()
        # Finalized is the end of a lifecycle node's life: the process exits, as the sim
        # node's does. A moment later, so that the ChangeState answer goes out first; on
        # the steady clock (with use_sim_time the ROS clock may stand still).
        self.create_timer(0.2, lambda: self.finished.done() or self.finished.set_result(True),
                          clock=RosClock(clock_type=ClockType.STEADY_TIME))
        return super().on_shutdown(state)

    def _free(self) -> None:
        for sub in getattr(self, "subs", []):
            self.destroy_subscription(sub)
        for pub in self.entities:
            self.destroy_lifecycle_publisher(pub)
        if getattr(self, "watchdog_timer", None) is not None:
            self.destroy_timer(self.watchdog_timer)
        self.subs, self.entities, self.watchdog_timer = [], [], None
        self.runtime = self.layout = self.settings = None
        self.active = False

    # --------------------------------------------------------------------- inputs
    def on_observation(self, msg) -> None:
        if not self.active:
            return
        now = time.monotonic()
        if self.layout is not None:
            obs, problem = self.layout.extract(msg.name, (msg.position, msg.velocity,
                                                          msg.effort))
            problem = problem or stamp_problem(self.stamp_age(msg.header.stamp),
                                               self.settings.stamp_timeout)
            if problem is not None:
                hold = self.runtime.hold_command()
                decision = Decision(hold.action, hold.by, problem)
                self.runtime.last_action = hold.action
            else:
                decision = self.runtime.act(obs, now)
        else:
            decision = self.runtime.act(np.asarray(msg.data, dtype=np.float64), now)
        self.publish_action(decision)
        self.report(decision)

    def stamp_age(self, stamp) -> float | None:
        """Seconds from a header stamp to this node's clock (sim time with use_sim_time);
        None for a zero stamp, which drivers leave when they stamp nothing."""
        if stamp.sec == 0 and stamp.nanosec == 0:
            return None
        return (self.get_clock().now().nanoseconds - (stamp.sec * 10**9 + stamp.nanosec)) / 1e9

    def on_cost(self, msg: Float64) -> None:
        if self.active:
            self.report_cost(self.runtime.on_cost(msg.data))

    def on_watchdog(self) -> None:
        if not self.active:
            return
        decision = self.runtime.check_stale(time.monotonic())
        if decision is not None:
            self.publish_action(decision)
            self.report(decision)

    # -------------------------------------------------------------------- outputs
    def publish_action(self, decision: Decision) -> None:
        action = decision.action.tolist()
        msg = Float64MultiArray(data=action)
        msg.layout.dim = self.dims
        self.action_pub.publish(msg)
        self.counts["actions"] += 1
        if decision.by != "policy":
            self.counts["fallbacks"] += 1
        if self.traj_pub is not None:
            s = self.settings
            names = s.action_joint_names or [f"action_{i}" for i in range(len(action))]
            point = JointTrajectoryPoint()
            setattr(point, s.trajectory_field, action)
            sec = int(s.trajectory_time_from_start)
            point.time_from_start.sec = sec
            point.time_from_start.nanosec = int((s.trajectory_time_from_start - sec) * 1e9)
            traj = JointTrajectory(joint_names=names, points=[point])
            traj.header.stamp = self.get_clock().now().to_msg()
            self.traj_pub.publish(traj)

    def report(self, decision: Decision) -> None:
        if decision.problem is not None:
            self.diagnose("watchdog", ERROR, decision.problem, {"command": decision.by})
        elif self.last_levels.get("watchdog", OK) != OK:
            self.diagnose("watchdog", OK, "observations valid again", {})
        if decision.cost is not None:
            self.report_cost(decision.cost, decision.by)

    def report_cost(self, status: CostStatus, by: str | None = None) -> None:
        self.cost_pub.publish(Float64(data=status.episode_cost))
        if status.level != OK or self.last_levels.get("safety", OK) != OK:
            values = {"episode_cost": f"{status.episode_cost:g}", "limit": f"{status.limit:g}",
                      "steps": str(status.steps)}
            if by is not None:
                values["command"] = by
            self.diagnose("safety", status.level, status.message, values)

    def diagnose(self, what: str, level: int, message: str, values: dict[str, str],
                 log: bool = True) -> None:
        """A DiagnosticStatus on /diagnostics: at once when the level changes, else at most
        5 a second (a flood of bad observations must not flood the graph)."""
        changed = self.last_levels.get(what, OK) != level
        self.last_levels[what] = level
        if not changed and not self.diag_limit.allow(time.monotonic()):
            return
        # rclpy fixes a call site's severity at its first call: one site per level.
        if changed and log and level == ERROR:
            self.get_logger().error(f"{what}: ERROR: {message}")
        elif changed and log and level == WARN:
            self.get_logger().warn(f"{what}: WARN: {message}")
        self.diag_pub.publish(diagnostic_msg(f"{self.fqn}: {what}", self.fqn, message, values,
                                             self.get_clock().now().to_msg(), bytes([level])))

    def destroy_node(self) -> None:
        if self.counts["actions"]:
            # Printed, not logged: after Ctrl-C the context (and /rosout) is already gone.
            print(f"policy_node {self.fqn}: {self.counts['actions']} commands, "
                  f"{self.counts['fallbacks']} of them fallbacks", flush=True)
        super().destroy_node()


def serve(run: NodeRun) -> None:
    run.node = PolicyNode()  # a bad parameter, or autostart's configure failed: ValueError
    rclpy.spin_until_future_complete(run.node, run.node.finished)  # or a stop signal


# An RCLError is the stop once a stop signal shut the context down; before the node exists
# it is --ros-args that rcl cannot parse (a -p value's YAML): a usage error.
ENTRY = NodeEntry("policy_node", __doc__, PARAMETER_NAMES,
                  errors=[(_rclpy.RCLError, EXIT_USAGE)], stop_errors=_rclpy.RCLError,
                  tear_down=destroy_and_shut_down)


def main(args: list[str] | None = None) -> int:
    return node_main(ENTRY, serve, args)

if __name__ == "__main__":
    sys.exit(main())
