"""A VectorEnvLike whose environments live in sim nodes: the trainer never knows the difference.

One or more sim nodes (each in its own namespace) are stepped in lockstep: the command for
step k goes to every sim, and ``step`` returns once each has answered step k, matched by
step index (never by time). Every wait has a timeout and raises SimTimeoutError naming the
sim and the step.

The session protocol (docs/ros.md): ``reset`` opens a session (a random 64-bit id) with every
sim; commands carry it and, with a run key, a MAC. Every answer is checked (session, sim,
the step asked for, MAC, shapes, finite values) before it is used; anything else is counted
and reported on /diagnostics, never trained on. A command that got no answer within
``resend_after`` is sent again (the sim answers a repeated command from its cache), so a lost
or displaced message delays a step instead of ending the run.

The StepBatch answers are taken by the thread that calls ``step`` (its own wait set), not by
the executor: one thread hop, and the executor's Python wait-set rebuild, fewer per step.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Callable

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from espo_msgs.srv import Reset
from rclpy.node import Node

from espo_ros.contract import (
    DIAGNOSTICS,
    RESET_TYPE,
)
from espo_ros.envs.groups import local_groups, merge_steps
from espo_ros.envs.vector_env import VectorStep
from espo_ros.protocol import (
    LEASED,
    RESET_RESPONSE_SIGNED,
    RateLimit,
    Signer,
    new_session_id,
)
from espo_ros.ros.convert import command_bytes, diagnostic_msg, msg_to_step
from espo_ros.ros.leases import release, reset_request
from espo_ros.ros.qos import DIAGNOSTICS_QOS
from espo_ros.ros.sim_link import (  # noqa: F401 - the errors are this module's API too
    Deadline,
    Pending,
    SimLink,
    SimMismatchError,
    SimTimeoutError,
)
from espo_ros.ros.sim_specs import (
    check_alone,
    check_fit,
    spec_publishers,
    strangers_told_apart,
)
from espo_ros.ros.taker import SubscriptionTaker

# A reset answer not back within this is taken as lost and asked for again.
RESET_RESEND_S = 1.0
# With a run key: how long after the settle second a second sim in a namespace may take to
# send its EnvSpec, which tells it apart as another run's: on a loaded machine a latched
# sample can lag its publisher's discovery by seconds.
STRANGER_SPEC_WAIT_S = 15.0


class RemoteVectorEnv:
    """The envs of K sim nodes as one vector env (env order: sim by sim, by env offset)."""

    def __init__(self, node: Node, namespaces: list[str], step_timeout: float = 10.0,
                 connect_timeout: float = 30.0, signer: Signer | None = None,
                 resend_after: float = 0.5):
        self.node = node
        self.step_timeout = step_timeout
        self.resend_after = resend_after
        self.signer = signer or Signer(None)
        self.session_id = new_session_id()
        self.learner_id = node.get_fully_qualified_name()
        self.rejected: Counter[str] = Counter()  # by reason, without the numbers in it
        self.earlier = 0  # answers to earlier steps: repeats of re-sent commands, or stale
        self.resent = 0
        self.resent_resets = 0
        self.stranger_resets = 0  # reset answers of another run's sim in a shared namespace
        self.leased: set[str] = set()  # namespaces whose sim a reset leased to this session
        self.on_leased: Callable[[], object] | None = None  # once every sim is leased
        self.report_limit = RateLimit(per_second=10)
        self.diag_pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS, DIAGNOSTICS_QOS)
        self.cond = threading.Condition()
        self.taker = SubscriptionTaker(node)
        self.links = [SimLink(node, ns, self.cond, self.taker, self.signer)
                      for ns in namespaces]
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
        # Discovery of a second sim in a namespace may lag the first EnvSpec a little; with
        # a run key, its EnvSpec (another run's, without our MAC) may lag its discovery.
        settle = time.monotonic() + 1.0
        told_by = settle + (STRANGER_SPEC_WAIT_S if self.signer.enabled else 0.0)
        while True:
            untold = [link for link in self.links
                      if not strangers_told_apart(self.node, link)]
            now = time.monotonic()
            if untold and (now > told_by or not self.signer.enabled):
                check_alone(self.node, untold[0])
            if now > settle and not untold:
                break
            time.sleep(0.1)
        for link in self.links:
            link.spec_fixed = True
        self.links.sort(key=lambda link: link.spec["env_index_offset"])
        self.num_envs = check_fit(self.links)
        first = self.links[0].spec
        self.task = first["task"]
        self.objectives = first["objectives"]  # a multi-objective task's reward names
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
        self.set_groups([slice(0, self.num_envs)])
        # The command publisher must be matched before the first command, or it is lost.
        self._wait(lambda: all(link.command_pub.get_subscription_count() > 0
                               for link in self.links),
                   timeout, "sim node(s) not subscribed to their command topic")

    def set_groups(self, slices: list[slice]) -> None:
        """The run's env groups (espo_ros/envs/groups.py); each sim serves its parts of them
        from the next reset on."""
        self.groups = list(slices)
        for link, sl in zip(self.links, self._slices):
            link.groups = local_groups(self.groups, sl.start, sl.stop - sl.start)
        self._members = [[(link, part) for link in self.links for part in link.groups
                          if part.group == g] for g in range(len(self.groups))]
        self._sent: list[dict[int, int]] = [{} for _ in self.groups]  # link id -> index

    def _reset_call(self, link: SimLink, seed: int):
        """A reset of ``link``'s sim opening this session, sent; its future."""
        return link.reset_client.call_async(reset_request(
            self.signer, self.learner_id, self.session_id, seed, link))

    def release_predecessor(self, session: int, timeout: float = 2.0) -> int:
        """Ends the lease of ``session``, this run folder's previous learner (a killed one:
        the run folder's lock says it is gone), on every sim, so this learner's reset need
        not wait out its lease_timeout. How many sims released it; never raising."""
        deadline = time.monotonic() + timeout
        for link in self.links:  # just connected: the reset service may be unmatched yet
            link.reset_client.wait_for_service(
                timeout_sec=max(0.0, deadline - time.monotonic()))
        answers = release(self.signer, self.learner_id, self.links, session,
                          max(0.1, deadline - time.monotonic()))
        return sum(result is not None and result.success and signed
                   for result, signed in answers.values())

    def _checked_reset(self, link: SimLink, result: Reset.Response) -> Reset.Response:
        if not self.signer.verify(RESET_TYPE + "_Response", result, RESET_RESPONSE_SIGNED):
            raise SimMismatchError(f"the reset answer of sim {link.namespace} is not signed "
                                   "with this run's key: is the sim started with the same "
                                   "key_file?")
        if not result.success:
            raise SimMismatchError(f"sim {link.namespace} refused reset: {result.message}")
        if result.session_id != self.session_id:
            raise SimMismatchError(f"sim {link.namespace} answered reset for session "
                                   f"{result.session_id:016x}, not {self.session_id:016x}")
        if len(result.observations) != link.spec["num_envs"] * self.obs_dim:
            raise SimMismatchError(f"sim {link.namespace} answered reset with "
                                   f"{len(result.observations)} observation values: "
                                   f"expected {link.spec['num_envs'] * self.obs_dim}")
        return result

    def reset(self, seed: int) -> np.ndarray:
        """Opens (or renews) this learner's session with every sim, resetting its envs.

        A sim still leased to another session (a learner that just stopped, until its lease
        lapses) is asked again every 0.5 s until the step timeout."""
        obs = np.zeros((self.num_envs, self.obs_dim))
        deadline = Deadline(self.step_timeout)
        for link in self.links:
            if not link.reset_client.wait_for_service(timeout_sec=self.step_timeout):
                raise SimTimeoutError(f"reset service {link.reset_client.srv_name} not available "
                                      f"within {self.step_timeout:g} s")
        calls = {id(link): self._reset_call(link, seed)
                 for link in self.links}
        for link, sl in zip(self.links, self._slices):
            while True:
                future = calls[id(link)]
                sent = time.monotonic()
                while not future.done():
                    if deadline.left() <= 0:
                        raise SimTimeoutError(f"sim {link.namespace} did not answer reset "
                                              f"within {self.step_timeout:g} s")
                    if time.monotonic() - sent > RESET_RESEND_S:
                        # An answer sent before the sim matched our reply reader is lost
                        # (a loaded machine); a repeated reset gives the same state.
                        link.reset_client.remove_pending_request(future)
                        future = calls[id(link)] = self._reset_call(link, seed)
                        sent = time.monotonic()
                        self.resent_resets += 1
                    time.sleep(0.001)
                result = future.result()
                if (deadline.left() > 0.5 and self.signer.enabled and not self.signer.verify(
                        RESET_TYPE + "_Response", result, RESET_RESPONSE_SIGNED)
                        and (link.foreign_specs or len(spec_publishers(self.node, link)) > 1)):
                    # Another run's sim shares the reset service and answered first (it
                    # refuses an unknown key): ask again until our own sim's answer comes.
                    self.stranger_resets += 1
                    calls[id(link)] = self._reset_call(link, seed)
                    continue
                if (result.success or not result.message.startswith(LEASED)
                        or deadline.left() < 0.5):
                    break
                check_alone(self.node, link)  # leased to a run that shares this namespace?
                time.sleep(0.5)
                calls[id(link)] = self._reset_call(link, seed)
            result = self._checked_reset(link, result)
            self.leased.add(link.namespace)
            link.restart(int(result.next_step_index))
            with self.cond:
                link.take_all(self)  # answers from before the reset: repeats or foreign
                link.used.clear()
            obs[sl] = np.frombuffer(result.observations, dtype=np.float64).reshape(
                -1, self.obs_dim)
        if self.on_leased is not None:
            self.on_leased()
        return obs

    def reject(self, link: SimLink, step_index: int, problem: tuple[str, str]) -> None:
        """Counts an answer that is not used and reports it (at most 10 a second)."""
        kind, problem = problem
        self.rejected[kind] += 1
        if not self.report_limit.allow(time.monotonic()):
            return
        self.diag_pub.publish(diagnostic_msg(
            f"{self.learner_id}: answers of {link.namespace}", self.learner_id, problem,
            {"step_index": step_index, "next_step_index": link.next_step,
             "rejected_total": sum(self.rejected.values()),
             "not_reported": self.report_limit.suppressed},
            self.node.get_clock().now().to_msg()))

    def _send(self, link: SimLink, pending: Pending) -> None:
        link.command_pub.publish(pending.command)
        pending.sent_at = time.monotonic()
        pending.sent_count += 1

    def _resend_from(self, link: SimLink, index: int) -> None:
        """Sends ``index`` and every later command of ``link`` still unanswered again, in
        order (a sim steps one sequence: a later command reached it first was refused)."""
        for later in sorted(i for i in link.pending if i >= index):
            pending = link.pending[later]
            if pending.answer is None:
                self.resent += 1
                self._send(link, pending)

    def _gone(self, link: SimLink) -> bool:
        """Whether the sim node of ``link`` has left the ROS graph."""
        ns, _, name = link.spec["sim_id"].rpartition("/")
        return (name, ns or "/") not in self.node.get_node_names_and_namespaces()

    def send(self, group: int, actions: np.ndarray) -> None:
        """Sends the actions of env group ``group`` (its envs' rows, in env order) to the sims
        that hold its envs; ``receive(group)`` waits for their answers."""
        sl = self.groups[group]
        actions = np.asarray(actions, dtype=np.float64).reshape(sl.stop - sl.start,
                                                                 self.act_dim)
        stamp = self.node.get_clock().now().nanoseconds
        for link, part in self._members[group]:
            offset = link.spec["env_index_offset"] + part.first - sl.start
            index = link.next_step
            pending = Pending(command_bytes(actions[offset:offset + part.count], index, stamp,
                                            self.session_id, self.signer, part.first),
                              part.first, part.count)
            link.pending[index] = pending
            link.next_step += 1
            self._sent[group][id(link)] = index
            self._send(link, pending)

    def receive(self, group: int) -> VectorStep:
        """The step of env group ``group`` once every sim holding its envs has answered the
        command ``send`` sent (final observations keyed by index within the group)."""
        members = self._members[group]
        sent = self._sent[group]
        deadline = Deadline(self.step_timeout)
        while True:
            for link, _ in members:
                link.take_all(self)
            waiting = [link for link, _ in members if link.pending[sent[id(link)]].answer is None]
            if not waiting:
                break
            left = deadline.left()
            now = time.monotonic()
            if left <= 0:
                raise SimTimeoutError(self._silence_message(waiting, group))
            for link in waiting:
                if now - link.pending[sent[id(link)]].sent_at >= self.resend_after:
                    self._resend_from(link, sent[id(link)])
            # Short slices: a SIGINT is seen within 0.1 s (the wait itself is event-driven).
            self.taker.wait([link.step_sub for link in waiting],
                            min(left, self.resend_after, 0.1))
        start = self.groups[group].start
        parts, starts = [], []
        for link, part in members:
            parts.append(msg_to_step(link.done(sent.pop(id(link)))))
            starts.append(link.spec["env_index_offset"] + part.first - start)
        return merge_steps(parts, starts)

    def step(self, actions: np.ndarray) -> VectorStep:
        """One step of every env: each group sent, then each received."""
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, self.act_dim)
        for g, sl in enumerate(self.groups):
            self.send(g, actions[sl])
        return merge_steps([self.receive(g) for g in range(len(self.groups))],
                       [sl.start for sl in self.groups])

    def _silence_message(self, waiting: list[SimLink], group: int) -> str:
        parts = []
        for link in waiting:
            index = self._sent[group][id(link)]
            # A killed process stays listed until its DDS participant lease ends (~20 s).
            state = ("its node has left the ROS graph" if self._gone(link) else
                     "its node is still listed on the ROS graph, which keeps a killed "
                     "process for its DDS lease of about 20 s: it died, hung, is overloaded, "
                     "or refuses this learner's messages (see /diagnostics)")
            parts.append(f"{link.namespace} gave no valid answer for step {index} "
                         f"to {link.pending[index].sent_count} sends ({state})")
        rejected = sum(self.rejected.values())
        extra = (f"; {rejected} answers rejected so far ({self.rejection_summary()})"
                 if rejected else "")
        return (f"sim node(s) stopped answering within the step timeout of "
                f"{self.step_timeout:g} s: {'; '.join(parts)}{extra}")

    def rejection_summary(self) -> str:
        return ", ".join(f"{reason}: {count}" for reason, count in self.rejected.most_common())

    def close(self, release_timeout: float = 2.0) -> None:
        """Ends this session's lease with every sim it holds (so another session may reset
        them at once, not after their lease_timeout) and frees the wait set. Best effort: at
        most ``release_timeout`` in all, never raising; a sim that is gone is fine."""
        try:
            self._release(release_timeout)
        except Exception as err:  # noqa: BLE001 - closing goes on (a shut-down context)
            self.node.get_logger().warn(f"could not release the sims' leases: {err}")
        finally:
            self.taker.close()

    def _release(self, timeout: float) -> None:
        leased = [link for link in self.links if link.namespace in self.leased]
        self.leased.clear()  # released or not, this session is over
        for ns, (result, signed) in release(self.signer, self.learner_id, leased, self.session_id,
                                                timeout).items():
            if result is not None and not (signed and result.success):
                why = result.message if signed else "its answer is not signed with this key"
                self.node.get_logger().warn(f"sim {ns} did not release session "
                                            f"{self.session_id:016x}: {why}")

