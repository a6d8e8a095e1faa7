"""The sim's side of pipelined lockstep over real DDS: a real sim_node refuses resets whose
group_sizes are bad and commands for the wrong env group (docs/ros.md, "Pipelined lockstep"),
and the session it serves meanwhile steps exactly as an unharmed sim would.

The probe in this test process plays the learner: it resets, sends each group's command and
compares every answer with a SafeVectorEnv stepped here with the same actions.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from conftest import call_service, node_executable

pytestmark = pytest.mark.ros

NS = "/t_groups"
TASK = "SafetyHopperVelocity-v1"
NUM_ENVS = 18  # more than MAX_GROUPS (16), so "too many groups" can add up
GROUPS = [(0, 6), (6, 6), (12, 6)]
ACT_DIM = 3  # Hopper


class Probe:
    """Reset client, command publisher, and what the sim publishes (answers, diagnostics)."""

    def __init__(self, node):
        from diagnostic_msgs.msg import DiagnosticArray
        from espo_msgs.msg import CommandBatch, StepBatch
        from espo_msgs.srv import Reset

        from espo_ros.ros.qos import DIAGNOSTICS_QOS, STEP_QOS

        self.lock = threading.Lock()
        self.answers: dict[int, StepBatch] = {}
        self.diagnostics: list[str] = []
        node.create_subscription(StepBatch, f"{NS}/sim/transitions", self._on_step, STEP_QOS)
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag,
                                 DIAGNOSTICS_QOS)
        self.pub = node.create_publisher(CommandBatch, f"{NS}/learner/command", STEP_QOS)
        self.reset_client = node.create_client(Reset, f"{NS}/sim/reset")
        self.Reset, self.CommandBatch = Reset, CommandBatch

    def _on_step(self, msg) -> None:
        with self.lock:
            self.answers.setdefault(msg.step_index, msg)  # the first answer counts

    def _on_diag(self, msg) -> None:
        with self.lock:
            self.diagnostics += [s.message for s in msg.status if s.name.startswith(NS)]

    def reset(self, session: int, sizes: list[int], seed: int = 3):
        return call_service(self.reset_client, self.Reset.Request(
            seed=seed, session_id=session, learner_id="/test/probe", group_sizes=sizes),
            20, "reset", resend_after=1.0)

    def command(self, session: int, step: int, first: int, count: int,
                actions: np.ndarray) -> None:
        self.pub.publish(self.CommandBatch(
            session_id=session, step_index=step, first_env=first, num_envs=count,
            act_dim=ACT_DIM, actions=[float(a) for a in actions.ravel()]))

    def answer(self, step: int, timeout: float = 15.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if step in self.answers:
                    return self.answers[step]
            time.sleep(0.005)
        raise AssertionError(f"no answer for step {step} within {timeout} s")

    def wait_diagnostics(self, count: int, timeout: float = 15.0) -> list[str]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if len(self.diagnostics) >= count:
                    return list(self.diagnostics)
            time.sleep(0.02)
        with self.lock:
            raise AssertionError(f"{len(self.diagnostics)} diagnostics of {count} expected: "
                                 f"{self.diagnostics}")


def assert_same_step(msg, want, first: int, count: int, where: str) -> None:
    """An answer equals the reference env's step of that group, bit for bit."""
    assert (msg.first_env, msg.num_envs) == (first, count), where
    np.testing.assert_array_equal(np.asarray(msg.observations),
                                  want.observations.ravel(), err_msg=where)
    np.testing.assert_array_equal(np.asarray(msg.rewards), want.rewards, err_msg=where)
    np.testing.assert_array_equal(np.asarray(msg.costs), want.costs, err_msg=where)
    assert list(msg.terminated) == want.terminated.tolist(), where
    assert list(msg.truncated) == want.truncated.tolist(), where
    assert list(msg.final_env_ids) == sorted(want.final_observations), where


def test_sim_refuses_bad_group_sizes_and_wrong_group_commands(procs, ros_node) -> None:
    from espo_ros.envs.vector_env import SafeVectorEnv  # mujoco: only when this test runs

    sim = procs([node_executable("sim_node"), "--ros-args", "-r", f"__ns:={NS}",
                 "-p", f"task:={TASK}", "-p", f"num_envs:={NUM_ENVS}"])
    probe = Probe(ros_node)
    sim.wait_for("ready", timeout=60)

    # 1. Resets with bad group_sizes are refused, say why, and open no lease.
    bad_sizes = {
        "do not add up": [6, 6, 5],
        "a zero size": [6, 0, 12],
        # -1 as an int32 on the wire: adds up to 18 modulo 2**32, not as integers
        "a 'negative' size": [2**32 - 1, 19],
        "too many groups": [1] * NUM_ENVS,  # adds up, but 18 > MAX_GROUPS
    }
    for what, sizes in bad_sizes.items():
        refused = probe.reset(5, sizes)
        assert not refused.success, what
        assert f"group_sizes {sizes[:17]} are invalid: expected at most 16 sizes >= 1 that " \
               f"add up to this sim's {NUM_ENVS} envs" in refused.message, (what, refused.message)
        assert len(refused.observations) == 0, what
    # None of them leased the sim to session 5: session 6 opens at once.
    opened = probe.reset(6, [n for _, n in GROUPS])
    assert opened.success, opened.message
    reference = SafeVectorEnv(TASK, NUM_ENVS)
    np.testing.assert_array_equal(np.asarray(opened.observations),
                                  reference.reset(3).ravel())
    diagnostics = probe.wait_diagnostics(len(bad_sizes))
    assert all("group_sizes" in d and "are invalid" in d for d in diagnostics), diagnostics
    time.sleep(1.1)  # a fresh window of the sim's report limit (10 a second)

    deadline = time.monotonic() + 20
    while probe.pub.get_subscription_count() == 0:
        assert time.monotonic() < deadline, "the sim did not subscribe to its commands"
        time.sleep(0.05)
    rng = np.random.default_rng(0)
    step = opened.next_step_index
    rejected = len(bad_sizes)
    wrong_group = [  # (first_env, num_envs) for the step of group 0
        (6, 6),    # the next group's, a step early
        (12, 6),   # the last group's
        (3, 6),    # no group starts there
        (0, 5),    # group 0's start, another size
        (0, NUM_ENVS),  # the whole sim (one group): not this session's layout
        (100, 6),  # beyond the sim's envs
    ]
    for rnd in range(4):
        for g, (first, count) in enumerate(GROUPS):
            where = f"round {rnd} group {g} (step {step})"
            if rnd == 1 and g == 0:
                # 2. Commands of the session for the wrong group: refused, nothing stepped
                # (their actions differ from the right ones: a step with them would show).
                for f, n in wrong_group:
                    probe.command(6, step, f, n, np.full((n, ACT_DIM), 0.9))
                rejected += len(wrong_group)
            if rnd == 2 and g == 1:
                # 3. The session's own reset with bad sizes, mid-round: refused, and the
                # session goes on with its groups and schedule (and its envs not reset).
                refused = probe.reset(6, [9, 9, 1])
                assert not refused.success and "group_sizes [9, 9, 1]" in refused.message
                assert refused.next_step_index == step, (refused.next_step_index, step)
                rejected += 1
            actions = rng.uniform(-1, 1, size=(count, ACT_DIM))
            probe.command(6, step, first, count, actions)
            assert_same_step(probe.answer(step), reference.step_range(first, count, actions),
                             first, count, where)
            step += 1
    reasons = probe.wait_diagnostics(rejected)[len(bad_sizes):]
    assert len(reasons) == rejected - len(bad_sizes), reasons
    for (f, n), reason in zip(wrong_group, reasons):
        if f != 0:
            assert f"wrong env group first_env={f}: step" in reason and \
                "is for the envs from first_env=0 on" in reason, reason
        else:
            assert f"wrong shape num_envs={n} act_dim={ACT_DIM}: expected num_envs=6" \
                in reason, reason
    assert "group_sizes [9, 9, 1] are invalid" in reasons[-1], reasons
    with probe.lock:
        assert sorted(probe.answers) == list(range(opened.next_step_index, step))
    sim.stop()
    assert sim.popen.returncode == 0, sim.output
    assert "Traceback" not in sim.output, sim.output
    # Every refusal counted once, and nothing else refused or answered twice.
    assert f"rejected messages: {rejected}, commands answered again: 0" in sim.output, \
        sim.output
