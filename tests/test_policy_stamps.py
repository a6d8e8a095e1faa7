"""policy_node's watchdog judges a joint state's header stamp, not only its arrival.

A driver's stale buffer, a replayed bag or clocks that disagree deliver an observation at
once that was measured long ago (or stamped ahead): it gets the hold command, never the
policy's answer; a zero stamp is no stamp.
"""

from __future__ import annotations

import time

import pytest
from test_policy_node import TASK, policy_cmd

from espo_ros.deploy.joints import sim_joints, sim_layout
from espo_ros.deploy.safety import stamp_problem


def test_a_stamp_too_old_or_too_far_ahead_is_a_problem_and_no_stamp_is_none() -> None:
    assert stamp_problem(0.3, 1.0) is None and stamp_problem(None, 1.0) is None
    assert "stamped 3600.000 s ago (stamp_timeout 1 s)" in stamp_problem(3600.0, 1.0)
    assert "5.000 s ahead of this node's clock" in stamp_problem(-5.0, 1.0)
    assert stamp_problem(3600.0, 0.0) is None  # 0: never judged


@pytest.mark.ros
def test_a_joint_state_stamped_an_hour_ago_gets_the_hold_command_not_the_policy(
        procs, ros_node, record) -> None:
    """policy_node acted on a JointState stamped an hour ago: it arrived at once, so the
    arrival-time watchdog passed it."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    names, excluded = sim_joints(TASK)
    ns = "/t_stamp"
    node = procs(policy_cmd(ns, f"policy_file:={record}", "autostart:=true",
                            "input_type:=joint_state", "observation_timeout:=0.0",
                            "joint_layout:=[" + ",".join(sim_layout(names, excluded)) + "]"))
    from diagnostic_msgs.msg import DiagnosticArray

    pub = ros_node.create_publisher(JointState, f"{ns}/observation", 10)
    actions: list = []
    said: list[str] = []
    ros_node.create_subscription(Float64MultiArray, f"{ns}/action",
                                 lambda m: actions.append(list(m.data)), 10)
    ros_node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: said.extend(
        s.message for s in m.status if s.name.startswith(ns)), 100)

    def send(age_s: float, position: float = 0.1) -> list[float]:
        stamp = ros_node.get_clock().now().nanoseconds - int(age_s * 1e9)
        msg = JointState(name=names, position=[position] * len(names),
                         velocity=[0.0] * len(names))
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
        actions.clear()
        deadline = time.monotonic() + 30
        while not actions:  # the node may not have matched this publisher yet
            assert time.monotonic() < deadline, node.output
            pub.publish(msg)
            time.sleep(0.1)
        return actions[0]

    fresh = send(0.0)
    assert send(0.0, position=0.5) != fresh  # another observation: another answer ...
    last = actions[0]
    assert send(3600.0, position=0.1) == last  # ... but an old one gets the hold command
    deadline = time.monotonic() + 10
    while not any("stale stamp: the observation was stamped 36" in s for s in said):
        assert time.monotonic() < deadline, said
        time.sleep(0.05)
    node.stop()
    assert "Traceback" not in node.output
