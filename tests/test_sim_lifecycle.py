"""sim_node as a managed lifecycle node (autostart:=false): a real process over real DDS,
driven through its lifecycle services (`<ns>/sim_node/change_state`, `get_state`) as
`ros2 lifecycle set` or a launch file's lifecycle events would.

Every sim runs with lease_timeout 30 s, so nothing here can pass by a lease timing out.
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
from conftest import call_service, node_executable

from espo_ros.protocol import write_key_file

pytestmark = pytest.mark.ros

UNCONFIGURED, INACTIVE, ACTIVE, FINALIZED = 1, 2, 3, 4


def sim_cmd(ns: str, *params: str) -> list[str]:
    cmd = [node_executable("sim_node"), "--ros-args", "-r", f"__ns:={ns}", "-p",
           "autostart:=false", "-p", "num_envs:=2", "-p", "publish_clock:=false",
           "-p", "lease_timeout:=30"]
    for p in params:
        cmd += ["-p", p]
    return cmd


def wait_until(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"not within {timeout} s: {what}"
        time.sleep(0.05)


class Managed:
    """The test's side of one sim node: its lifecycle services, its reset service, what it
    publishes on sim/spec and /diagnostics."""

    def __init__(self, node, ns: str):
        from diagnostic_msgs.msg import DiagnosticArray
        from espo_msgs.msg import EnvSpec
        from espo_msgs.srv import Reset
        from lifecycle_msgs.srv import ChangeState, GetState

        from espo_ros.ros.qos import LATCHED_QOS

        self.node, self.ns = node, ns
        self.change = node.create_client(ChangeState, f"{ns}/sim_node/change_state")
        self.get = node.create_client(GetState, f"{ns}/sim_node/get_state")
        self.reset_client = node.create_client(Reset, f"{ns}/sim/reset")
        self.specs: list = []
        self.diags: list = []
        node.create_subscription(EnvSpec, f"{ns}/sim/spec", self.specs.append, LATCHED_QOS)
        node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: self.diags.extend(
            s for s in m.status if s.name.startswith(f"{ns}/sim_node")), 100)

    def transition(self, transition_id: int) -> bool:
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        return call_service(self.change, ChangeState.Request(
            transition=Transition(id=transition_id))).success

    def state(self) -> int:
        from lifecycle_msgs.srv import GetState

        return call_service(self.get, GetState.Request()).current_state.id

    def reset(self, seed: int = 0):
        from espo_msgs.srv import Reset

        return call_service(self.reset_client, Reset.Request(seed=seed, session_id=12345,
                                                     learner_id="/probe"),
                            resend_after=1.0)

    def count(self, kind: str, topic: str) -> int:
        counter = (self.node.count_publishers if kind == "pub"
                   else self.node.count_subscribers)
        return counter(f"{self.ns}/{topic}")

    def has_reset_service(self) -> bool:
        return self.node.count_services(f"{self.ns}/sim/reset") > 0

    def wait_diag(self, text: str, timeout: float = 10.0):
        wait_until(lambda: any(text in s.message for s in list(self.diags)), timeout,
                   f"a diagnostic {text!r}: {[s.message for s in self.diags][-3:]}")


def test_each_state_of_a_managed_sim(procs, ros_node) -> None:
    from lifecycle_msgs.msg import Transition

    from espo_ros.ros.remote_env import RemoteVectorEnv, SimMismatchError

    ns = "/t_simlc"
    sim = procs(sim_cmd(ns))
    m = Managed(ros_node, ns)
    # Unconfigured: lifecycle services only; no envs, no reset service, no EnvSpec.
    assert m.state() == UNCONFIGURED
    assert not m.has_reset_service() and m.count("sub", "learner/command") == 0
    assert m.count("pub", "sim/spec") == 0 and not m.specs
    assert "ready" not in sim.output

    # Inactive: envs built; resets refused with the reason, still no EnvSpec.
    assert m.transition(Transition.TRANSITION_CONFIGURE) and m.state() == INACTIVE
    sim.wait_for("configured: SafetyHopperVelocity-v1 x2 built and seeded", 10)
    refused = m.reset()
    assert not refused.success
    assert refused.message == (f"{ns}/sim_node is inactive: resets are refused until it is "
                               f"activated (ros2 lifecycle set {ns}/sim_node activate)")
    assert m.count("pub", "sim/spec") == 0 and not m.specs

    # Active: the EnvSpec, resets and commands served.
    assert m.transition(Transition.TRANSITION_ACTIVATE) and m.state() == ACTIVE
    wait_until(lambda: m.specs, 20, "the EnvSpec after activate")
    assert m.specs[-1].num_envs == 2 and m.specs[-1].sim_id == f"{ns}/sim_node"
    env = RemoteVectorEnv(ros_node, [ns], step_timeout=30.0, connect_timeout=20.0)
    try:
        assert env.reset(3).shape == (2, env.obs_dim)
        for _ in range(2):
            env.step(np.zeros((2, env.act_dim)))

        # Deactivated: no EnvSpec publisher, resets refused, commands dropped with a
        # diagnostic; the session and step index stay, so the learner goes on after activate.
        assert m.transition(Transition.TRANSITION_DEACTIVATE) and m.state() == INACTIVE
        wait_until(lambda: m.count("pub", "sim/spec") == 0, 10, "no EnvSpec publisher")
        assert "resets are refused" in m.reset().message
        stepped: list = []
        learner = threading.Thread(target=lambda: stepped.append(
            env.step(np.zeros((2, env.act_dim)))), daemon=True)
        learner.start()
        m.wait_diag(f"{ns}/sim_node is inactive: commands are dropped until it is activated")
        assert learner.is_alive() and not stepped  # the step waits, re-sending its command
        assert m.transition(Transition.TRANSITION_ACTIVATE) and m.state() == ACTIVE
        learner.join(timeout=30)
        assert len(stepped) == 1 and stepped[0].observations.shape == (2, env.obs_dim)
        env.step(np.zeros((2, env.act_dim)))  # step 3: lockstep goes on

        # Cleanup: envs closed, topics and service gone, the lease ended for good.
        assert m.transition(Transition.TRANSITION_DEACTIVATE)
        assert m.transition(Transition.TRANSITION_CLEANUP) and m.state() == UNCONFIGURED
        sim.wait_for("cleaned up: envs closed, lease ended", 10)
        wait_until(lambda: m.count("sub", "learner/command") == 0
                   and not m.has_reset_service(), 10, "command reader and reset service gone")
        # Configured and activated again: new envs, the step index goes on (never rewinds),
        # and the old session, whose envs are gone, never comes back.
        assert m.transition(Transition.TRANSITION_CONFIGURE)
        assert m.transition(Transition.TRANSITION_ACTIVATE) and m.state() == ACTIVE
        again = m.reset(7)
        assert again.success and again.next_step_index == 4, again.message
        with pytest.raises(SimMismatchError, match="has ended"):
            env.reset(3)
    finally:
        env.close()

    # Shutdown from active: the process ends by itself, with status 0.
    assert m.transition(Transition.TRANSITION_ACTIVE_SHUTDOWN)
    assert sim.wait(timeout=20) == 0, sim.output
    assert "Traceback" not in sim.output


def test_a_bad_parameter_fails_configure_with_the_reason(procs, ros_node, tmp_path) -> None:
    from lifecycle_msgs.msg import Transition

    key = tmp_path / "run.key"
    bad_task = procs(sim_cmd("/t_simlc_task", "task:=NoSuchTask-v0"))
    no_key = procs(sim_cmd("/t_simlc_key", f"key_file:={key}"))
    task, keyed = Managed(ros_node, "/t_simlc_task"), Managed(ros_node, "/t_simlc_key")
    # Managed, the node stays up: configure answers failure, the reason logged and on
    # /diagnostics (the ChangeState answer has no text), and the node stays unconfigured.
    for _ in range(2):  # read-only parameters: every configure fails alike
        assert not task.transition(Transition.TRANSITION_CONFIGURE)
        assert task.state() == UNCONFIGURED
    bad_task.wait_for("configure failed: ", 10)
    failed = [ln for ln in bad_task.lines if "configure failed: " in ln]
    assert "'NoSuchTask-v0'" in failed[0] and "SafetyHopperVelocity-v1" in failed[0], failed
    task.wait_diag(failed[0].split("]: ", 1)[1])  # the same reason on /diagnostics
    assert not task.has_reset_service() and task.count("pub", "sim/spec") == 0
    # The key file is read at each configure: once it is there, configure succeeds.
    assert not keyed.transition(Transition.TRANSITION_CONFIGURE)
    no_key.wait_for(f"configure failed: cannot read the key file {key}", 10)
    write_key_file(key)
    assert os.stat(key).st_mode & 0o777 == 0o600
    assert keyed.transition(Transition.TRANSITION_CONFIGURE) and keyed.state() == INACTIVE
    # From unconfigured, shutdown ends the process with status 0 too.
    assert task.transition(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
    assert bad_task.wait(timeout=20) == 0, bad_task.output
    no_key.stop()  # Ctrl-C while inactive: status 0
    assert no_key.popen.returncode == 0, no_key.output
    for proc in (bad_task, no_key):
        assert "Traceback" not in proc.output


def test_shutdown_ends_the_process_under_sim_time(procs, ros_node) -> None:
    """With use_sim_time the node's ROS clock is /clock, which stands still once the sim
    stops stepping: the exit after shutdown must not wait on it."""
    from lifecycle_msgs.msg import Transition

    sim = procs(sim_cmd("/t_simlc_simtime", "use_sim_time:=true"))
    m = Managed(ros_node, "/t_simlc_simtime")
    assert m.transition(Transition.TRANSITION_CONFIGURE) and m.state() == INACTIVE
    assert m.transition(Transition.TRANSITION_INACTIVE_SHUTDOWN)
    assert sim.wait(timeout=20) == 0, sim.output
