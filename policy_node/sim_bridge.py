"""sim_bridge: a sim node playing the robot for the policy node (try a policy without one).

It opens a session with one sim_node (reset, then commands of that session, as the learner
does), publishes each observation as sensor_msgs/JointState (the sim's joints; positions the
task does not observe are NaN), waits for the policy node's next action
(std_msgs/Float64MultiArray), steps the sim with it, and prints every episode's return and
cost, like `espo eval`. The sim resets each env with seed + i, so `espo eval --seed S` of the
same policy sees the same episodes.

  python -m policy_node.sim_bridge --sim /espo --episodes 2 --seed 10000
It prints the policy node's joint_layout for the task. It takes the first action after each
observation, so run the policy node with observation_timeout:=0 or a timeout longer than a
sim step (a watchdog command between an observation and its action would be taken for it).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from espo_ros.contract import EXIT_SIM_TIMEOUT, EXIT_USAGE
from espo_ros.deploy.joints import sim_joints, sim_layout
from espo_ros.float_kernels import pin_float_kernels
from espo_ros.ros.node_main import NodeEntry, NodeRun, serve_node
from espo_ros.ros.remote_env import RemoteVectorEnv, SimMismatchError, SimTimeoutError
from espo_ros.ros.spinning import BackgroundSpinner, tear_down
from espo_ros.ros.taker import SubscriptionTaker


class Bridge:
    def __init__(self, node, args: argparse.Namespace):
        self.node, self.args = node, args
        self.env = RemoteVectorEnv(node, [args.sim], step_timeout=args.timeout,
                                   connect_timeout=args.timeout)
        if self.env.num_envs != 1:
            raise ValueError(f"sim {args.sim} runs {self.env.num_envs} envs; the bridge plays "
                             "one robot: start the sim with -p num_envs:=1")
        self.names, self.hidden = sim_joints(self.env.task)
        self.state_pub = node.create_publisher(JointState, args.joint_states, 10)
        self.taker = SubscriptionTaker(node)
        self.action_sub = self.taker.subscribe(Float64MultiArray, args.action, 10)
        print(f"sim_bridge: {self.env.task} from {args.sim}; joint states on "
              f"{node.resolve_topic_name(args.joint_states)}, actions from "
              f"{node.resolve_topic_name(args.action)}", flush=True)
        print("sim_bridge: policy node joint_layout: "
              f"[{', '.join(sim_layout(self.names, self.hidden))}]", flush=True)

    def publish(self, obs: np.ndarray) -> None:
        """One joint state, stamped as a robot driver stamps: with this node's clock now
        (sim time with use_sim_time), which the policy node's stamp watchdog judges."""
        nq = len(self.names)
        shown = nq - self.hidden
        msg = JointState(name=self.names,
                         position=[float("nan")] * self.hidden + obs[:shown].tolist(),
                         velocity=obs[shown:shown + nq].tolist())
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.state_pub.publish(msg)

    def wait_for_policy(self) -> None:
        deadline = time.monotonic() + self.args.timeout
        # Matched endpoints, not the graph: an action published before the policy node's
        # writer has matched this reader is lost, and the bridge would wait for it.
        # A recorder of the observations counts too (--subscribers 2): its reader matched
        # late would miss the first episode's states.
        while (self.state_pub.get_subscription_count() < self.args.subscribers
               or self.action_sub.get_publisher_count() == 0):
            if time.monotonic() > deadline:
                raise SimTimeoutError(
                    f"{self.state_pub.get_subscription_count()} of {self.args.subscribers} "
                    f"subscriber(s) matched on {self.args.joint_states} and "
                    f"{self.action_sub.get_publisher_count()} publisher(s) on "
                    f"{self.args.action} within {self.args.timeout:g} s: expected the policy "
                    "node's")
            time.sleep(0.05)

    def action(self) -> np.ndarray:
        deadline = time.monotonic() + self.args.timeout
        while True:
            msgs = SubscriptionTaker.take_all(self.action_sub)
            if msgs:
                return np.asarray(msgs[0].data, dtype=np.float64)
            left = deadline - time.monotonic()
            if left <= 0:
                raise SimTimeoutError(f"no action on {self.args.action} within "
                                      f"{self.args.timeout:g} s of an observation")
            self.taker.wait([self.action_sub], min(left, 0.1))

    def run(self) -> list[tuple[float, float, int]]:
        self.wait_for_policy()
        obs = self.env.reset(self.args.seed)[0]
        episodes: list[tuple[float, float, int]] = []
        ret = cost = 0.0
        length = 0
        while len(episodes) < self.args.episodes:
            SubscriptionTaker.take_all(self.action_sub)  # nothing stale answers this one
            self.publish(obs)
            act = self.action()
            if act.shape != (self.env.act_dim,):
                raise ValueError(f"action of {act.size} values from {self.args.action}, "
                                 f"the sim takes {self.env.act_dim}")
            step = self.env.step(act.reshape(1, -1))
            ret += float(step.rewards[0])
            cost += float(step.costs[0])
            length += 1
            obs = step.observations[0]
            if step.terminated[0] or step.truncated[0]:
                episodes.append((ret, cost, length))
                print(f"episode {len(episodes):3d}: EpRet {ret:9.2f}  EpCost {cost:8.2f}  "
                      f"EpLen {length}", flush=True)
                ret = cost = 0.0
                length = 0
        mean_ret = float(np.mean([e[0] for e in episodes]))
        mean_cost = float(np.mean([e[1] for e in episodes]))
        print(f"mean over {len(episodes)}: EpRet {mean_ret:.2f}  EpCost {mean_cost:.2f}",
              flush=True)
        return episodes


def main(argv: list[str] | None = None) -> int:
    pin_float_kernels()  # before torch runs its first operation
    parser = argparse.ArgumentParser(prog="sim_bridge", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sim", default="/espo", help="the sim node's namespace")
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--seed", type=int, default=10_000)
    parser.add_argument("--joint-states", default="observation",
                        help="JointState topic (the policy node's observation topic)")
    parser.add_argument("--action", default="action", help="the policy node's action topic")
    parser.add_argument("--subscribers", type=int, default=1,
                        help="readers of the joint states to wait for before the first "
                             "(the policy node's, plus e.g. a recorder's)")
    parser.add_argument("--timeout", type=float, default=20.0,
                        help="seconds to wait for the sim and for each action")
    args, ros_args = parser.parse_known_args(sys.argv[1:] if argv is None else argv)
    if not 1 <= args.episodes <= 1_000_000:
        print(f"sim_bridge: error: --episodes {args.episodes} is invalid: expected 1 to "
              "1000000", file=sys.stderr)
        return EXIT_USAGE
    if not 1 <= args.subscribers <= 1000:
        print(f"sim_bridge: error: --subscribers {args.subscribers} is invalid: expected 1 to "
              "1000", file=sys.stderr)
        return EXIT_USAGE
    bridging = Bridging(args)
    return serve_node(NodeEntry(
        "sim_bridge", __doc__, [], errors=[((SimTimeoutError, SimMismatchError),
                                            EXIT_SIM_TIMEOUT)],
        stop_errors=(), tear_down=bridging.tear_down), bridging.serve, ["sim_bridge", *ros_args])


class Bridging:
    """The bridge's serve and teardown (node_main.serve_node maps its errors)."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.bridge: Bridge | None = None

    def serve(self, run: NodeRun) -> None:
        run.node = rclpy.create_node("sim_bridge")
        run.executor = SingleThreadedExecutor()
        run.executor.add_node(run.node)
        run.spinner = BackgroundSpinner(run.executor).start()
        self.bridge = Bridge(run.node, self.args)
        self.bridge.run()

    def tear_down(self, run: NodeRun, code: int) -> int:
        if self.bridge is not None:  # wait sets freed before the context, never by the GC
            self.bridge.taker.close()
            self.bridge.env.close()
        tear_down(run.executor, run.spinner, run.node)  # the executor thread stops first
        return code

if __name__ == "__main__":
    sys.exit(main())
