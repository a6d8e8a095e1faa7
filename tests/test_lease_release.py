"""Ending a lease (Reset.release, docs/ros.md "The run session protocol") with real sim_node
processes over DDS: a closed learner's session is released at once, a hostile release is
refused, and a released session never steps or resets again.

Every sim runs with lease_timeout 30 s, so nothing here can pass by a lease timing out.
"""

from __future__ import annotations

import array
import secrets
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import Proc, call_service, node_executable

from espo_ros.protocol import NO_SESSION, write_key_file

pytestmark = pytest.mark.ros

LEASE = 30.0
OPEN, HOSTILE, ENDED = "/lease_open", "/lease_hostile", "/lease_ended"


@pytest.fixture(scope="module")
def key(tmp_path_factory) -> Path:
    return write_key_file(tmp_path_factory.mktemp("lease") / "run.key")


@pytest.fixture(scope="module")
def sims(key):
    """Three sims started at once: one without a key, two with the run key."""
    started = {ns: Proc([node_executable("sim_node"), "--ros-args", "-r", f"__ns:={ns}",
                         "-p", "num_envs:=2", "-p", f"lease_timeout:={LEASE:g}",
                         "-p", "publish_clock:=false",
                         *(["-p", f"key_file:={key}"] if ns != OPEN else [])])
               for ns in (OPEN, HOSTILE, ENDED)}
    try:
        for proc in started.values():
            proc.wait_for("ready", timeout=60)
        yield started
    finally:
        for proc in started.values():
            proc.stop()


def remote(node, ns: str, key: Path | None = None, step_timeout: float = 4.0):
    from espo_ros.protocol import Signer
    from espo_ros.ros.remote_env import RemoteVectorEnv

    return RemoteVectorEnv(node, [ns], step_timeout=step_timeout, connect_timeout=20.0,
                           signer=Signer.from_key_file(key))


def steps(env, n: int) -> None:
    for _ in range(n):
        out = env.step(np.zeros((env.num_envs, env.act_dim)))
        assert out.observations.shape == (env.num_envs, env.obs_dim)


def call(node, ns: str, request, timeout: float = 5.0):
    """One Reset call by hand (a peer speaking the protocol without RemoteVectorEnv)."""
    from espo_msgs.srv import Reset

    client = node.create_client(Reset, f"{ns}/sim/reset")
    try:
        return call_service(client, request, timeout, what=f"{ns}'s reset call",
                            resend_after=1.0)
    finally:
        node.destroy_client(client)


def release_request(session: int, signer=None, seed: int = 0, release: bool = True,
                    signed_release: bool | None = None):
    """A release of ``session``; its MAC (with ``signer``) over ``signed_release`` (default:
    the flag sent), so a reset's MAC can be put on a release."""
    from espo_msgs.srv import Reset

    from espo_ros.contract import RESET_TYPE
    from espo_ros.protocol import RESET_REQUEST_SIGNED

    fields = {"session_id": session, "learner_id": "/rogue", "seed": seed,
              "group_sizes": array.array("I"),
              "release": release if signed_release is None else signed_release}
    request = Reset.Request(seed=seed, session_id=session, learner_id="/rogue",
                            release=release)
    if signer is not None:
        request.mac = signer.sign(RESET_TYPE + "_Request", fields, RESET_REQUEST_SIGNED)["mac"]
    return request


def test_a_closed_learner_releases_its_sim_at_once(sims, ros_node) -> None:
    first = remote(ros_node, OPEN)
    second = remote(ros_node, OPEN)
    try:
        first.reset(1)
        steps(first, 3)
        started = time.monotonic()
        first.close()
        second.reset(2)  # refused ("leased to session ...") for 30 s if close released nothing
        took = time.monotonic() - started
        assert took < 3.0, f"the second session opened {took:.1f} s after close"
        steps(second, 3)
        sims[OPEN].wait_for(f"released session {first.session_id:016x} of "
                            f"{first.learner_id}; the envs are not reset", timeout=5)
    finally:
        first.close()
        second.close()


def test_a_foreign_or_forged_release_is_refused(sims, ros_node, key) -> None:
    from espo_ros.protocol import Signer
    from espo_ros.ros.remote_env import SimMismatchError

    signer = Signer.from_key_file(key)
    holder = remote(ros_node, HOSTILE, key)
    try:
        holder.reset(3)
        steps(holder, 2)
        session = holder.session_id
        refusals = {
            # validly signed, but for a session that does not hold the lease
            "another session": (release_request(session ^ 1, signer), "cannot release"),
            # the holder's session in the clear, no key: a random MAC, or none at all
            "random MAC": (release_request(session), "bad MAC"),
            "no MAC": (release_request(session), "bad MAC"),
            # a reset's valid MAC with the release flag set (release is under the MAC)
            "reset MAC": (release_request(session, signer, signed_release=False), "bad MAC"),
        }
        refusals["random MAC"][0].mac = list(secrets.token_bytes(32))
        for what, (request, reason) in refusals.items():
            answer = call(ros_node, HOSTILE, request)
            assert not answer.success, f"{what}: {answer.message}"
            assert reason in answer.message, f"{what}: {answer.message}"
            steps(holder, 2)  # the lease holder goes on stepping
        # ...and still holds the lease: another session is refused
        other = remote(ros_node, HOSTILE, key, step_timeout=1.0)
        try:
            with pytest.raises(SimMismatchError, match="leased to session"):
                other.reset(4)
        finally:
            other.close()
        steps(holder, 2)
    finally:
        holder.close()


def test_a_released_session_never_steps_or_resets_again(sims, ros_node, key) -> None:
    from espo_msgs.msg import CommandBatch

    from espo_ros.protocol import Signer
    from espo_ros.ros.convert import command_msg
    from espo_ros.ros.qos import STEP_QOS

    signer = Signer.from_key_file(key)
    gone = remote(ros_node, ENDED, key)
    gone.reset(5)
    steps(gone, 4)
    session, next_step = gone.session_id, gone.links[0].next_step
    gone.close()
    # Its own validly signed messages, sent again: a reset and a release are refused...
    for request in (release_request(session, signer, seed=5, release=False),
                    release_request(session, signer)):
        answer = call(ros_node, ENDED, request)
        assert not answer.success and "ended" in answer.message, answer.message
    # ...and a command for exactly the sim's next step does not step it.
    pub = ros_node.create_publisher(CommandBatch, f"{ENDED}/learner/command", STEP_QOS)
    try:
        deadline = time.monotonic() + 5
        while pub.get_subscription_count() == 0:
            assert time.monotonic() < deadline, "the sim never subscribed to its commands"
            time.sleep(0.01)
        # (nor does one of session 0, which the unleased sim's session equals)
        for sender in (session, NO_SESSION):
            command = command_msg(np.zeros((2, gone.act_dim)), next_step,
                                  ros_node.get_clock().now().nanoseconds, sender, signer)
            for _ in range(3):
                pub.publish(command)
                time.sleep(0.1)
            sims[ENDED].wait_for(f"rejected command for step {next_step}: session "
                                 f"{sender:016x} is not open", timeout=5)
    finally:
        ros_node.destroy_publisher(pub)
    after = remote(ros_node, ENDED, key)
    try:
        after.reset(6)  # a new session opens at once: the released one left no lease
        assert after.links[0].next_step == next_step  # the old session's command stepped nothing
        steps(after, 1)
    finally:
        after.close()


def test_a_lost_reset_answer_is_asked_for_again_and_the_run_goes_on(sims, ros_node) -> None:
    """A service answer that the sim sent before it matched the learner's reply reader never
    arrives (seen on a loaded CI machine). The learner asks again after 1 s; the sim resets
    the same seed to the same state. The loss is made here by dropping the first answer on
    arrival, the one part of this test that is not the real thing: DDS cannot lose one on
    demand."""
    env = remote(ros_node, OPEN)
    real = env.links[0].reset_client

    class FirstAnswerLost:
        calls = 0

        def call_async(self, request):
            FirstAnswerLost.calls += 1
            future = real.call_async(request)
            if FirstAnswerLost.calls == 1:
                real.remove_pending_request(future)  # the sim answers; the answer is dropped
            return future

        def __getattr__(self, name):
            return getattr(real, name)

    try:
        env.links[0].reset_client = FirstAnswerLost()
        obs = env.reset(7)
        assert (FirstAnswerLost.calls, env.resent_resets) == (2, 1)
        env.links[0].reset_client = real
        assert np.array_equal(env.reset(7), obs)  # the repeated reset: the same state
        assert env.resent_resets == 1
        steps(env, 3)
    finally:
        env.links[0].reset_client = real
        env.close()


def test_a_resumed_learner_releases_the_session_of_a_killed_one(procs, ros_node, key):
    """release_predecessor: the lease of a learner that never closed (killed) ends at once,
    so the next learner's reset is not refused for the lease's 30 s."""
    ns = "/lease_killed"
    procs([node_executable("sim_node"), "--ros-args", "-r", f"__ns:={ns}", "-p", "num_envs:=2",
           "-p", f"lease_timeout:={LEASE:g}", "-p", "publish_clock:=false",
           "-p", f"key_file:={key}"]).wait_for("ready", timeout=60)
    killed = remote(ros_node, ns, key)
    killed.reset(0)
    steps(killed, 2)  # then nothing more: it holds the lease as a killed learner would
    killed.taker.close()
    after = remote(ros_node, ns, key)
    try:
        assert after.release_predecessor(killed.session_id) == 1
        started = time.monotonic()
        after.reset(0)  # leased at once: refused until the lease lapsed, without the release
        assert time.monotonic() - started < 3.0
        steps(after, 2)
    finally:
        after.close()


def test_a_resume_refused_by_a_leased_sim_says_so_not_that_the_checkpoint_is_wrong(
        procs, ros_node, tmp_path):
    ns = "/lease_resume"
    procs([node_executable("sim_node"), "--ros-args", "-r", f"__ns:={ns}", "-p", "num_envs:=2",
           "-p", f"lease_timeout:={LEASE:g}", "-p", "publish_clock:=false"]
          ).wait_for("ready", timeout=60)
    run = tmp_path / "run"
    args = [node_executable("learner_node"), "--ros-args", "-r", f"__ns:={ns}",
            "-p", f"run_dir:={run}", "-p", "num_envs:=2", "-p", "steps_per_epoch:=200",
            "-p", "critic_iters:=1", "-p", "step_timeout:=2.0"]
    first = procs([*args, "-p", "epochs:=1"])
    assert first.wait(timeout=180) == 0, first.output  # closed: its lease is released
    holder = remote(ros_node, ns)
    try:
        holder.reset(0)  # another learner's live session, for the lease's 30 s
        resumed = procs([*args, "-p", "epochs:=2", "-p", f"resume:={run}"])
        assert resumed.wait(timeout=180) == 2, resumed.output
    finally:
        holder.close()
    assert f"sim {ns} refused reset: leased to session {holder.session_id:016x}" in \
        resumed.output, resumed.output
    assert "does not fit this run's trainer" not in resumed.output
    assert "Traceback" not in resumed.output
