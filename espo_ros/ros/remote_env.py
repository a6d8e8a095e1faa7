"""A VectorEnvLike whose environments live in sim nodes: the trainer never knows the difference.

One or more sim nodes (each in its own namespace) are stepped in lockstep: the command for
step k goes to every sim, and ``step`` returns once each has answered step k, matched by
step index (never by time). Every wait has a timeout and raises SimTimeoutError naming the
sim and the step.

The StepBatch answers are taken by the thread that calls ``step`` (its own wait set), not by
the executor: one thread hop, and the executor's Python wait-set rebuild, fewer per step.
"""

from __future__ import annotations

import threading
import time

import numpy as np
from espo_msgs.msg import CommandBatch, EnvSpec, StepBatch
from espo_msgs.srv import Reset
from rclpy.node import Node

from espo_ros.contract import LEARNER_COMMAND, SIM_RESET, SIM_SPEC, SIM_TRANSITIONS, in_namespace
from espo_ros.envs.vector_env import VectorStep
from espo_ros.ros.convert import command_msg, msg_to_step, spec_to_dict
from espo_ros.ros.qos import LATCHED_QOS, STEP_QOS
from espo_ros.ros.taker import SubscriptionTaker


class SimTimeoutError(RuntimeError):
    """A sim node did not answer within its timeout."""


class SimMismatchError(RuntimeError):
    """The sim nodes found do not fit together or do not fit the run's settings."""


class _SimLink:
    """Publisher, subscriptions and the reset client of one sim namespace."""

    def __init__(self, node: Node, namespace: str, cond: threading.Condition,
                 taker: SubscriptionTaker):
        ns = namespace.rstrip("/")
        self.namespace = ns or "/"
        self.cond = cond
        self.spec: dict | None = None
        self.answers: dict[int, StepBatch] = {}
        self.next_step = 0
        self.command_pub = node.create_publisher(CommandBatch, in_namespace(ns, LEARNER_COMMAND),
                                                 STEP_QOS)
        node.create_subscription(EnvSpec, in_namespace(ns, SIM_SPEC), self._on_spec,
                                 LATCHED_QOS)
        self.step_sub = taker.subscribe(StepBatch, in_namespace(ns, SIM_TRANSITIONS), STEP_QOS)
        self.reset_client = node.create_client(Reset, in_namespace(ns, SIM_RESET))

    def _on_spec(self, msg: EnvSpec) -> None:
        with self.cond:
            self.spec = spec_to_dict(msg)
            self.cond.notify_all()

    def take_all(self) -> None:
        """Moves every StepBatch that has arrived into ``answers`` (never blocks)."""
        for msg in SubscriptionTaker.take_all(self.step_sub):
            self.answers[msg.step_index] = msg


class RemoteVectorEnv:
    """The envs of K sim nodes as one vector env (env order: sim by sim, by env offset)."""

    def __init__(self, node: Node, namespaces: list[str], step_timeout: float = 10.0,
                 connect_timeout: float = 30.0):
        self.node = node
        self.step_timeout = step_timeout
        self.cond = threading.Condition()
        self.taker = SubscriptionTaker(node)
        self.links = [_SimLink(node, ns, self.cond, self.taker) for ns in namespaces]
        try:
            self._connect(connect_timeout)
        except BaseException:
            self.close()
            raise

    def _wait(self, predicate, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        with self.cond:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise SimTimeoutError(f"{what} (waited {timeout:g} s)")
                self.cond.wait(min(left, 0.5))

    def _connect(self, timeout: float) -> None:
        """Waits for every sim's EnvSpec and subscription, then checks they fit together."""
        def missing() -> list[str]:
            return [link.namespace for link in self.links if link.spec is None]

        try:
            self._wait(lambda: not missing(), timeout, "no EnvSpec from sim node(s)")
        except SimTimeoutError as err:
            raise SimTimeoutError(f"{err}: {', '.join(missing())} (is sim_node running in "
                                  "that namespace, in this ROS_DOMAIN_ID?)") from None
        self.links.sort(key=lambda link: link.spec["env_index_offset"])
        first = self.links[0].spec
        offset = 0
        for link in self.links:
            spec = link.spec
            for key in ("task", "obs_dim", "act_dim"):
                if spec[key] != first[key]:
                    raise SimMismatchError(
                        f"sim {link.namespace} has {key}={spec[key]!r} but "
                        f"{self.links[0].namespace} has {first[key]!r}: all sims of one run "
                        "must run the same task")
            if spec["env_index_offset"] != offset:
                raise SimMismatchError(
                    f"sim {link.namespace} has env_index_offset={spec['env_index_offset']}, "
                    f"expected {offset} (offsets must tile 0..num_envs-1 without gaps)")
            offset += spec["num_envs"]
        self.task = first["task"]
        self.num_envs = offset
        self.obs_dim, self.act_dim = first["obs_dim"], first["act_dim"]
        self.action_low, self.action_high = first["action_low"], first["action_high"]
        self.max_episode_steps = first["max_episode_steps"]
        self.dt = first["dt"]
        self._slices = []
        start = 0
        for link in self.links:
            n = link.spec["num_envs"]
            self._slices.append(slice(start, start + n))
            start += n
        # The command publisher must be matched before the first command, or it is lost.
        self._wait(lambda: all(link.command_pub.get_subscription_count() > 0
                               for link in self.links),
                   timeout, "sim node(s) not subscribed to their command topic")

    def reset(self, seed: int) -> np.ndarray:
        obs = np.zeros((self.num_envs, self.obs_dim))
        futures = []
        for link in self.links:
            if not link.reset_client.wait_for_service(timeout_sec=self.step_timeout):
                raise SimTimeoutError(f"reset service {link.reset_client.srv_name} not available "
                                      f"within {self.step_timeout:g} s")
            futures.append(link.reset_client.call_async(Reset.Request(seed=int(seed))))
        deadline = time.monotonic() + self.step_timeout
        for link, future, sl in zip(self.links, futures, self._slices):
            while not future.done():
                if time.monotonic() > deadline:
                    raise SimTimeoutError(f"sim {link.namespace} did not answer reset within "
                                          f"{self.step_timeout:g} s")
                time.sleep(0.001)
            result = future.result()
            if not result.success:
                raise SimMismatchError(f"sim {link.namespace} refused reset: {result.message}")
            link.next_step = int(result.next_step_index)
            with self.cond:
                link.take_all()
                link.answers.clear()
            obs[sl] = np.frombuffer(result.observations, dtype=np.float64).reshape(
                -1, self.obs_dim)
        return obs

    def step(self, actions: np.ndarray) -> VectorStep:
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, self.act_dim)
        for link, sl in zip(self.links, self._slices):
            link.command_pub.publish(command_msg(actions[sl], link.next_step))
        pending = [link for link in self.links if link.next_step not in link.answers]
        deadline = time.monotonic() + self.step_timeout
        while pending:
            for link in pending:
                link.take_all()
            pending = [link for link in pending if link.next_step not in link.answers]
            if not pending:
                break
            left = deadline - time.monotonic()
            if left <= 0:
                names = ", ".join(f"{link.namespace} (step {link.next_step})" for link in pending)
                raise SimTimeoutError(
                    f"sim node(s) stopped answering: {names} gave no StepBatch within the "
                    f"step timeout of {self.step_timeout:g} s")
            # Short slices: a SIGINT is seen within 0.1 s (the wait itself is event-driven).
            self.taker.wait([link.step_sub for link in pending], min(left, 0.1))
        msgs = [link.answers.pop(link.next_step) for link in self.links]
        for link in self.links:
            link.next_step += 1
        if len(msgs) == 1:
            return msg_to_step(msgs[0])
        parts = [msg_to_step(m) for m in msgs]
        finals: dict[int, np.ndarray] = {}
        for sl, part in zip(self._slices, parts):
            finals.update({sl.start + i: o for i, o in part.final_observations.items()})
        return VectorStep(
            observations=np.concatenate([p.observations for p in parts]),
            rewards=np.concatenate([p.rewards for p in parts]),
            costs=np.concatenate([p.costs for p in parts]),
            terminated=np.concatenate([p.terminated for p in parts]),
            truncated=np.concatenate([p.truncated for p in parts]),
            final_observations=finals,
            clipped_actions=sum(p.clipped_actions for p in parts))

    def close(self) -> None:
        self.taker.close()
