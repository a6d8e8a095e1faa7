"""wait_for_recorder waits for a recorder: one node subscribed to every run topic.

Real DDS, real nodes: a sim and a learner with wait_for_recorder, and two nodes in this test
process that between them read every run topic, as a policy_node (the policy and the stats)
and a `ros2 topic echo` of the steps would. Neither is a recorder, so the learner must not
start stepping; counting subscribers per topic would have let it.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import node_executable

from espo_ros.contract import EXIT_NO_RECORDER

pytestmark = pytest.mark.ros

NS = "/t_waitrec"


def test_readers_of_some_run_topics_each_are_no_recorder(procs, ros_node, tmp_path: Path):
    import rclpy
    from espo_msgs.msg import CommandBatch, PolicyCheckpoint, StepBatch, UpdateStats

    from espo_ros.ros.qos import LATCHED_QOS, STATS_QOS, STEP_QOS

    ignore = lambda msg: None  # noqa: E731 - these readers only have to be seen
    ros_node.create_subscription(PolicyCheckpoint, f"{NS}/learner/policy", ignore,
                                 LATCHED_QOS)
    ros_node.create_subscription(UpdateStats, f"{NS}/learner/stats", ignore, STATS_QOS)
    echo = rclpy.create_node("step_echo", context=ros_node.context)
    try:
        echo.create_subscription(CommandBatch, f"{NS}/learner/command", ignore, STEP_QOS)
        echo.create_subscription(StepBatch, f"{NS}/sim/transitions", ignore, STEP_QOS)
        procs([node_executable("sim_node"), "--ros-args", "-r", f"__ns:={NS}",
               "-p", "num_envs:=2"]).wait_for("ready", timeout=60)
        learner = procs([node_executable("learner_node"), "--ros-args", "-r", f"__ns:={NS}",
                         "-p", "num_envs:=2", "-p", "epochs:=1", "-p", "steps_per_epoch:=200",
                         "-p", "critic_iters:=1", "-p", f"run_dir:={tmp_path / 'run'}",
                         "-p", "wait_for_recorder:=true", "-p", "connect_timeout:=15.0"])
        assert learner.wait(timeout=120) == EXIT_NO_RECORDER, learner.output
        assert "no recorder subscribed to every run topic within 15 s" in learner.output
        assert not (tmp_path / "run" / "progress.csv").exists()
    finally:
        echo.destroy_node()
