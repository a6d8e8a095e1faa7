"""policy_node as a real process over real DDS; lifecycle transitions through its services.

A tiny policy is trained once (`espo train --inprocess`); the node loads it from the record.
The runtime's decisions (watchdog, monitor, joint layout) are also checked without ROS.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import call_service, node_executable

from espo_ros.deploy.joints import JointLayout, parse_layout, sim_joints, sim_layout
from espo_ros.deploy.safety import (
    ERROR,
    OK,
    WARN,
    SafetyMonitor,
    Watchdog,
    observation_cost,
)

TASK = "SafetyHopperVelocity-v1"
UNCONFIGURED, INACTIVE, ACTIVE, FINALIZED = 1, 2, 3, 4


# ----------------------------------------------------------------------- ROS-free
def test_monitor_levels_and_episodes() -> None:
    mon = SafetyMonitor(limit=5.0, warn_fraction=0.6, episode_steps=4)
    levels = [mon.add(c).level for c in (1.0, 1.0, 1.0, 3.0)]
    assert levels == [OK, OK, WARN, ERROR]
    assert mon.add(0.0).episode_cost == 0.0  # the 5th cost starts a new 4-step episode
    bad = mon.add(float("nan"))
    assert bad.level == ERROR and "invalid" in bad.message and mon.episode_cost == 0.0


def test_watchdog_and_joint_layout() -> None:
    dog = Watchdog(obs_dim=3, timeout_s=0.5)
    assert dog.problem(np.zeros(3)) is None
    assert "size mismatch" in dog.problem(np.zeros(4))
    assert "index 1" in dog.problem(np.array([0.0, np.inf, 0.0]))
    assert dog.stale(0.2) is None and "0.700 s old" in dog.stale(0.7)
    layout = JointLayout(parse_layout(["a", "b"], ["position", "velocity"], []))
    obs, problem = layout.extract(["b", "a"], ([1.0, 2.0], [3.0, 4.0], []))
    assert problem is None and obs.tolist() == [2.0, 1.0, 4.0, 3.0]
    assert "no joint 'b'" in layout.extract(["a"], ([1.0], [2.0], []))[1]
    assert "no velocity of 'a'" in layout.extract(["b", "a"], ([1.0, 2.0], [3.0], []))[1]
    with pytest.raises(ValueError, match="JOINT/FIELD"):
        parse_layout([], [], ["a/speed"])


def test_a_run_folder_gives_its_checkpoint_or_for_an_epoch_its_record(record, tmp_path):
    from espo_ros.algo.checkpoint import CheckpointError
    from espo_ros.deploy.policy import read_policy

    folder = record.parent
    assert read_policy(folder)[2].startswith(str(folder / "checkpoint.safetensors"))
    tensors, meta, source = read_policy(folder, epoch=1)  # a chosen epoch: the record's
    assert source.startswith(str(record)) and source.endswith("epoch 1")
    (tmp_path / "bare").mkdir()
    bag = tmp_path / "bare" / "bare_0.mcap"  # a bag folder with no checkpoint: its record
    bag.write_bytes(record.read_bytes())
    assert read_policy(bag.parent)[2].endswith("epoch 2")
    with pytest.raises(CheckpointError, match="without checkpoint.safetensors or a record"):
        read_policy(tmp_path / "bare" / "..")  # tmp_path: neither
    with pytest.raises(CheckpointError, match="needs a record"):
        read_policy(folder / "checkpoint.safetensors", epoch=1)


def test_observation_cost_is_the_tasks_velocity_cost() -> None:
    names, hidden = sim_joints(TASK)
    layout = sim_layout(names, hidden)
    assert layout[0] == "rootz/position" and layout[5] == "rootx/velocity"
    cost = observation_cost(TASK)
    obs = np.zeros(11)
    obs[5] = 0.74  # the root's x velocity, below the threshold 0.7402
    assert cost(obs) == 0.0
    obs[5] = 0.75
    assert cost(obs) == 1.0
    with pytest.raises(ValueError, match="not a function of the observation"):
        observation_cost("SafetyReacher-v4")


# ------------------------------------------------------------------------- over DDS
class Client:
    """The test's side of one policy node: lifecycle services, topics, diagnostics."""

    def __init__(self, node, ns: str):
        from diagnostic_msgs.msg import DiagnosticArray
        from lifecycle_msgs.srv import ChangeState, GetState
        from std_msgs.msg import Float64, Float64MultiArray

        self.node, self.ns = node, ns
        self.change = node.create_client(ChangeState, f"{ns}/policy_node/change_state")
        self.get = node.create_client(GetState, f"{ns}/policy_node/get_state")
        self.obs_pub = node.create_publisher(Float64MultiArray, f"{ns}/observation", 10)
        self.cost_pub = node.create_publisher(Float64, f"{ns}/cost", 10)
        self.lock = threading.Lock()
        self.actions: list[list[float]] = []
        self.costs: list[float] = []
        self.diags: list = []
        node.create_subscription(Float64MultiArray, f"{ns}/action", self._on_action, 100)
        node.create_subscription(Float64, f"{ns}/episode_cost",
                                 lambda m: self.costs.append(m.data), 100)
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 100)

    def _on_action(self, msg) -> None:
        with self.lock:
            self.actions.append(list(msg.data))

    def _on_diag(self, msg) -> None:
        self.diags.extend(s for s in msg.status if s.name.startswith(f"{self.ns}/policy_node"))

    def call(self, client, request, timeout: float = 60.0):
        return call_service(client, request, timeout)

    def transition(self, transition_id: int) -> bool:
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        request = ChangeState.Request(transition=Transition(id=transition_id))
        return self.call(self.change, request).success

    def state(self) -> int:
        from lifecycle_msgs.srv import GetState

        return self.call(self.get, GetState.Request()).current_state.id

    def act(self, obs, timeout: float = 10.0) -> list[float]:
        """Publishes one observation and returns the next action."""
        from std_msgs.msg import Float64MultiArray

        with self.lock:
            self.actions.clear()
        self.obs_pub.publish(Float64MultiArray(data=[float(x) for x in obs]))
        return self.next_action(timeout)

    def next_action(self, timeout: float) -> list[float]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if self.actions:
                    return self.actions.pop(0)
            time.sleep(0.005)
        raise AssertionError(f"no action on {self.ns}/action within {timeout} s")

    def wait_diag(self, text: str, level: int, timeout: float = 10.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for s in list(self.diags):
                if text in s.message and s.level == bytes([level]):
                    return s
            time.sleep(0.02)
        raise AssertionError(f"no diagnostic {text!r} (level {level}) within {timeout} s: "
                             f"{[(s.level, s.message) for s in self.diags][-5:]}")


def policy_cmd(ns: str, *params: str) -> list[str]:
    cmd = [node_executable("policy_node"), "--ros-args", "-r", f"__ns:={ns}"]
    for p in params:
        cmd += ["-p", p]
    return cmd


@pytest.mark.ros
def test_lifecycle_watchdog_and_safety_monitor(procs, ros_node, record) -> None:
    from lifecycle_msgs.msg import Transition

    from espo_ros.deploy.policy import load_policy

    policy = load_policy(record)
    node = procs(policy_cmd("/t_pol", f"policy_file:={record}", "cost_source:=topic",
                            "cost_limit:=5.0", "warn_fraction:=0.6", "cost_fallback:=zero",
                            "observation_timeout:=1.0"))
    c = Client(ros_node, "/t_pol")
    assert c.state() == UNCONFIGURED
    assert c.transition(Transition.TRANSITION_CONFIGURE)
    assert c.state() == INACTIVE
    rng = np.random.default_rng(0)
    obs = rng.normal(size=policy.obs_dim)
    with pytest.raises(AssertionError, match="no action"):
        c.act(obs, timeout=0.5)  # inactive: no command
    assert c.transition(Transition.TRANSITION_ACTIVATE) and c.state() == ACTIVE
    # Watchdog: no observation yet -> the hold command (zero before any) and an ERROR.
    c.wait_diag("no observation within the timeout", 2)
    assert c.next_action(5.0) == [0.0] * policy.act_dim
    # A valid observation: exactly the in-process policy's clipped mean action.
    first = c.act(obs)
    assert first == policy.act(obs).tolist()
    for bad, why in (([np.nan] * policy.obs_dim, "non-finite observation"),
                     ([0.0] * (policy.obs_dim + 2), "size mismatch")):
        assert c.act(bad) == first  # held, never the policy's answer to a bad input
        c.wait_diag(why, 2)
    c.wait_diag("stale observation", 2)  # nothing valid for 1 s: held, once
    assert c.next_action(5.0) == first
    # Safety monitor from the cost topic: WARN from 3, ERROR above 5, then the zero fallback.
    from std_msgs.msg import Float64
    c.diags.clear()
    for _ in range(3):
        c.cost_pub.publish(Float64(data=1.0))
    c.wait_diag("near the cost limit: episode cost 3", 1)
    for _ in range(3):
        c.cost_pub.publish(Float64(data=1.0))
    c.wait_diag("above the cost limit: episode cost 6", 2)
    assert c.costs[-1] == 6.0
    assert c.act(obs) == np.clip(0.0, policy.action_low, policy.action_high).tolist()
    # deactivate: the hold command (the last, here zero), then nothing.
    c.actions.clear()
    assert c.transition(Transition.TRANSITION_DEACTIVATE) and c.state() == INACTIVE
    assert c.next_action(5.0) == [0.0] * policy.act_dim
    with pytest.raises(AssertionError, match="no action"):
        c.act(obs, timeout=0.5)
    assert c.transition(Transition.TRANSITION_CLEANUP) and c.state() == UNCONFIGURED
    deadline = time.monotonic() + 10
    while ros_node.count_subscribers("/t_pol/observation"):  # freed by cleanup
        assert time.monotonic() < deadline
        time.sleep(0.05)
    # configure again after cleanup works; shutdown finalizes, and the process ends by
    # itself with 0 (it stayed alive, finalized, until Ctrl-C).
    assert c.transition(Transition.TRANSITION_CONFIGURE) and c.state() == INACTIVE
    assert c.transition(Transition.TRANSITION_INACTIVE_SHUTDOWN)
    assert node.wait(timeout=30) == 0, node.output
    assert "Traceback" not in node.output


@pytest.mark.ros
def test_bad_policy_fails_configure_with_the_reason(procs, ros_node, record,
                                                    tmp_path) -> None:
    from lifecycle_msgs.msg import Transition
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    pickle = tmp_path / "policy.pt"
    pickle.write_bytes(b"PK\x03\x04" + b"\0" * 100)  # what torch.save writes first
    node = procs(policy_cmd("/t_bad", f"policy_file:={pickle}", "obs_dim:=7"))
    c = Client(ros_node, "/t_bad")
    assert not c.transition(Transition.TRANSITION_CONFIGURE)  # FAILURE
    assert c.state() == UNCONFIGURED
    c.wait_diag("configure failed: ", 2)
    node.wait_for("is a pickle / torch.save file", 5)
    set_params = ros_node.create_client(SetParameters, "/t_bad/policy_node/set_parameters")

    def set_param(name: str, value: ParameterValue) -> None:
        result = c.call(set_params, SetParameters.Request(
            parameters=[Parameter(name=name, value=value)]))
        assert result.results[0].successful, result.results[0].reason

    set_param("policy_file", ParameterValue(type=ParameterType.PARAMETER_STRING,
                                            string_value=str(record)))
    assert not c.transition(Transition.TRANSITION_CONFIGURE)  # the sizes do not fit
    assert c.state() == UNCONFIGURED
    node.wait_for("has obs_dim 11, but obs_dim is declared as 7", 5)
    set_param("obs_dim", ParameterValue(type=ParameterType.PARAMETER_INTEGER,
                                        integer_value=11))
    assert c.transition(Transition.TRANSITION_CONFIGURE) and c.state() == INACTIVE
    # Configured: parameters are refused (they would take effect only at configure).
    result = c.call(set_params, SetParameters.Request(parameters=[Parameter(
        name="obs_dim", value=ParameterValue(type=ParameterType.PARAMETER_INTEGER,
                                             integer_value=7))]))
    assert not result.results[0].successful and "cleanup" in result.results[0].reason
    assert "Traceback" not in node.output


@pytest.mark.ros
def test_autostart_with_a_bad_file_exits_2_in_one_line(tmp_path) -> None:
    done = subprocess.run(policy_cmd("/t_auto", "autostart:=true",
                                     f"policy_file:={tmp_path / 'none.mcap'}"),
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stdout + done.stderr
    errors = [ln for ln in done.stderr.splitlines() if ln.startswith("policy_node: error:")]
    assert errors == [f"policy_node: error: {tmp_path / 'none.mcap'} does not exist; "
                      "expected a checkpoint (.safetensors) or a record (.mcap)"], done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.ros
@pytest.mark.slow
def test_policy_node_drives_a_sim_like_espo_eval(procs, ros_node, record, tmp_path) -> None:
    """sim_node plays the robot (sim_bridge: JointState out, actions in); the episode
    returns equal espo eval's of the same record and seed (same episodes, same float64
    observations, same arithmetic: equal to rounding). The recorder records every action
    and observation (extra_topics)."""
    from espo_ros.record.reader import inspect
    from espo_ros.run.evaluate import evaluate

    out = tmp_path / "deploy.mcap"
    recorder = procs([node_executable("recorder_node"), "--ros-args", "-r", "__ns:=/t_e2e",
                      "-p", f"output:={out}", "-p", "extra_topics:=[/t_e2e/action="
                      "std_msgs/msg/Float64MultiArray,/t_e2e/observation=sensor_msgs/msg/"
                      "JointState]"])

    layout = "[" + ",".join(sim_layout(*sim_joints(TASK))) + "]"
    procs([node_executable("sim_node"), "--ros-args", "-r", "__ns:=/t_e2e", "-p",
           f"task:={TASK}", "-p", "num_envs:=1"])
    # The example params file (the Hopper's joint layout), plus the policy and autostart.
    example = Path(__file__).resolve().parent.parent / "config" / "policy_node.example.yaml"
    assert "[" + ",".join(yaml.safe_load(example.read_text())["/**/policy_node"][
        "ros__parameters"]["joint_layout"]) + "]" == layout
    policy = procs([node_executable("policy_node"), "--ros-args", "-r", "__ns:=/t_e2e",
                    "--params-file", str(example), "-p", f"policy_file:={record}",
                    "-p", "autostart:=true", "-p", "observation_timeout:=0.0"])
    recorder.wait_for("recording", 60)
    deadline = time.monotonic() + 30
    while (ros_node.count_subscribers("/t_e2e/action") < 1  # the recorder's
           or ros_node.count_publishers("/t_e2e/action") < 1):  # the policy node's
        assert time.monotonic() < deadline, recorder.output + policy.output
        time.sleep(0.05)
    # This probe sees both ends; the policy node's writer matches the recorder's reader in
    # its own participant, moments later on a busy machine, and the bridge's short episodes
    # could be over before it.
    time.sleep(2.0)
    bridge = procs([sys.executable, "-m", "policy_node.sim_bridge", "--sim", "/t_e2e",
                    "--episodes", "3", "--seed", "10000", "--timeout", "60",
                    "--subscribers", "2", "--ros-args",
                    "-r", "__ns:=/t_e2e"])
    assert bridge.wait(timeout=120) == 0, bridge.output + policy.output
    got = [float(line.split()[3]) for line in bridge.lines if line.startswith("episode")]
    expected = evaluate(record, episodes=3, seed=10_000)
    assert len(got) == 3
    assert np.allclose(got, expected.returns, rtol=0, atol=0.01), (got, expected.returns)
    policy.stop()
    policy.wait_for("0 of them fallbacks", 10)
    recorder.stop()
    assert recorder.popen.returncode == 0, recorder.output
    steps = sum(int(line.split()[-1]) for line in bridge.lines if line.startswith("episode"))
    topics = inspect(out).topics
    assert topics["/t_e2e/action"].message_count == steps, topics
    assert topics["/t_e2e/observation"].message_count == steps, topics
