"""One sim namespace as the learner sees it: its publisher, subscriptions and reset client,
and the checks that decide which of the StepBatches arriving there is the answer.

Split from remote_env.py, which steps all links in lockstep (docs/ros.md, "The run session
protocol").
"""

from __future__ import annotations

import struct
import threading
import time
from typing import Protocol

from espo_msgs.msg import CommandBatch, EnvSpec, StepBatch
from espo_msgs.srv import Reset
from rclpy.node import Node

from espo_ros.contract import (
    ENV_SPEC_TYPE,
    LEARNER_COMMAND,
    SIM_RESET,
    SIM_SPEC,
    SIM_TRANSITIONS,
    STEP_BATCH_TYPE,
    in_namespace,
)
from espo_ros.envs.groups import LocalGroup
from espo_ros.protocol import SPEC_SIGNED, Signer
from espo_ros.ros.convert import check_answer, spec_to_dict
from espo_ros.ros.fast_cdr import deserialize
from espo_ros.ros.qos import LATCHED_QOS, STEP_QOS
from espo_ros.ros.taker import SubscriptionTaker
from espo_ros.wire.cdr import sequence_key


class Learner(Protocol):
    """What a link needs of the learner's side (RemoteVectorEnv): its session, its key, and
    where rejected and earlier answers are counted."""

    session_id: int
    signer: Signer
    earlier: int

    def reject(self, link: SimLink, step_index: int, problem: tuple[str, str]) -> None: ...


class SimTimeoutError(RuntimeError):
    """A sim node did not answer within its timeout."""


class SimMismatchError(RuntimeError):
    """The sim nodes found do not fit together or do not fit the run's settings."""


class Deadline:
    """A timeout that does not count time this process was stopped (SIGSTOP, a suspended
    terminal) or starved for over a second: the sims had no chance to answer in it."""

    def __init__(self, seconds: float):
        self.last = time.monotonic()
        self.at = self.last + seconds

    def left(self) -> float:
        now = time.monotonic()
        if now - self.last > 1.0:
            self.at += now - self.last
        self.last = now
        return self.at - now


class Pending:
    """A command in flight (CDR bytes, published raw): re-sent until its valid answer is in."""

    __slots__ = ("command", "first", "count", "sent_at", "sent_count", "answer")

    def __init__(self, command: bytes, first: int, count: int):
        self.command, self.first, self.count = command, first, count
        self.sent_at, self.sent_count = 0.0, 0
        self.answer: StepBatch | None = None


class SimLink:
    """Publisher, subscriptions and the reset client of one sim namespace, and its commands
    in flight: with env groups (pipelined lockstep) up to one per group, numbered in one
    sequence in the order sent."""

    def __init__(self, node: Node, namespace: str, cond: threading.Condition,
                 taker: SubscriptionTaker, signer: Signer | None = None):
        ns = namespace.rstrip("/")
        self.namespace = ns or "/"
        self.cond = cond
        self.signer = signer or Signer(None)
        self.spec: dict | None = None
        self.spec_fixed = False  # set once connected: later EnvSpecs (a replay) change nothing
        # EnvSpecs without this run key's MAC: sims of another run sharing the namespace.
        self.foreign_specs = 0
        self.spec_topic = in_namespace(ns, SIM_SPEC)
        self.groups: list[LocalGroup] = []  # this sim's parts of the run's env groups
        self.next_step = 0  # the index of the next command sent
        self.pending: dict[int, Pending] = {}  # step index -> command in flight
        self.used: dict[int, StepBatch] = {}  # answers of the last round, by step index
        self.command_pub = node.create_publisher(CommandBatch, in_namespace(ns, LEARNER_COMMAND),
                                                 STEP_QOS)
        node.create_subscription(EnvSpec, self.spec_topic, self._on_spec, LATCHED_QOS)
        self.step_sub = taker.subscribe(StepBatch, in_namespace(ns, SIM_TRANSITIONS), STEP_QOS,
                                        raw=True)
        self.reset_client = node.create_client(Reset, in_namespace(ns, SIM_RESET))

    def _on_spec(self, msg: EnvSpec) -> None:
        with self.cond:
            if not self.signer.verify(ENV_SPEC_TYPE, msg, SPEC_SIGNED):
                self.foreign_specs += 1
                return
            if self.spec_fixed:
                return  # a sim's reset re-publishes it unchanged; anything else is foreign
            self.spec = spec_to_dict(msg)
            self.cond.notify_all()

    def restart(self, next_step: int) -> None:
        """A new session from ``next_step`` on: nothing in flight, nothing used."""
        self.next_step = next_step
        self.pending.clear()
        self.used.clear()

    def done(self, index: int) -> StepBatch:
        """The answer of ``index``, which leaves flight; one round of them is kept."""
        answer = self.pending.pop(index).answer
        self.used[index] = answer
        self.used.pop(index - len(self.groups), None)
        return answer

    def take_all(self, env: Learner) -> None:
        """Takes every StepBatch that has arrived (never blocks) and keeps the valid answers
        to the commands in flight; everything else is dropped, counted and (but answers to
        earlier steps: the sim answering a re-sent command again, or stale) reported.

        Taken as bytes: session and step index are read by offset, so a flood of foreign
        messages costs microseconds each and cannot push the run's own answers out of the
        reader's queue as easily; only an answer of this session to a command in flight is
        decoded and checked in full.
        """
        for data in SubscriptionTaker.take_all(self.step_sub):
            try:
                session, index = sequence_key(STEP_BATCH_TYPE, data)
            except (struct.error, IndexError):
                env.reject(self, -1, ("malformed", "not a StepBatch's bytes"))
                continue
            if session != env.session_id:
                env.reject(self, index, ("session", f"session {session:016x} is not this "
                                                    f"learner's ({env.session_id:016x})"))
                continue
            pending = self.pending.get(index)
            if pending is None:
                if index in self.used:
                    self._check_same(env, data, index)
                if index < self.next_step:
                    env.earlier += 1
                else:
                    env.reject(self, index, ("step_index", f"step index {index} was not asked "
                                                           f"for (next sent: {self.next_step})"))
                continue
            try:
                msg = deserialize(data, StepBatch)
            except Exception:  # noqa: BLE001 - any decoding failure is a malformed message
                env.reject(self, index, ("malformed", "not a StepBatch's bytes"))
                continue
            problem = check_answer(msg, self.spec, env.session_id, index, env.signer,
                                   (pending.first, pending.count))
            if problem is not None:
                env.reject(self, index, problem)
            elif pending.answer is None:
                pending.answer = msg
            else:
                self._refuse_if_different(msg, pending.answer, index)
                env.earlier += 1  # the same answer twice (a re-sent command)

    def _check_same(self, env: Learner, data: bytes, index: int) -> None:
        """A late second answer to a step already used: a repeat, or proof of two sims."""
        try:
            msg = deserialize(data, StepBatch)
        except Exception:  # noqa: BLE001 - malformed: not an answer at all
            return
        used = self.used[index]
        if check_answer(msg, self.spec, env.session_id, index, env.signer,
                        (used.first_env, used.num_envs)) is None:
            self._refuse_if_different(msg, used, index)

    def _refuse_if_different(self, msg: StepBatch, used: StepBatch, index: int) -> None:
        """Two valid answers of this session that differ: two sims in this namespace took
        this learner's session (another run shares the namespace and domain)."""
        fields = ("observations", "rewards", "costs", "terminated", "truncated",
                  "final_env_ids", "final_observations", "reward_vectors")
        if (any(list(getattr(msg, f)) != list(getattr(used, f)) for f in fields)
                or msg.header.stamp != used.header.stamp):
            raise SimMismatchError(
                f"two sims in {self.namespace} answered step {index} of this learner's "
                "session differently: another run shares this ROS domain and namespace; give "
                "each run its own namespace or ROS domain")
