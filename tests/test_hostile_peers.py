"""A hostile participant on the run's ROS domain cannot steer training (real DDS, real nodes).

The rogue lives in this test process: it sniffs the run's session id, step indices and sim id
from the traffic (DDS carries them in the clear), then races the learner with forged commands
and the sim with forged answers for the very steps they are about to use.
"""

from __future__ import annotations

import csv
import secrets
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import Stranger, node_executable

from espo_ros.protocol import write_key_file

pytestmark = pytest.mark.ros

SETTINGS = ["-p", "steps_per_epoch:=800", "-p", "critic_iters:=2", "-p", "epochs:=2"]


def rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if not k.startswith("Time/")}
                for row in csv.DictReader(f)]


def inprocess_reference(out: Path) -> list[dict[str, str]]:
    done = subprocess.run(
        [sys.executable, "-m", "espo_ros.cli", "train", "--inprocess", "--no-record",
         "--epochs", "2", "--steps-per-epoch", "800", "--num-envs", "4",
         "--set", "critic_iters=2", "--out", str(out)],
        capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    return rows(out / "progress.csv")


class Rogue(Stranger):
    """Sniffs a run in namespace ``ns`` and floods it with forged messages until stopped."""

    def __init__(self, node, ns: str):
        from espo_msgs.msg import CommandBatch, StepBatch

        from espo_ros.ros.qos import STEP_QOS

        self.node, self.ns = node, ns
        self.step = -1
        self.sim_id = ""
        super().__init__(node, ns)
        node.create_subscription(StepBatch, f"{ns}/sim/transitions", self._on_step, STEP_QOS)
        self.command_pub = node.create_publisher(CommandBatch, f"{ns}/learner/command",
                                                 STEP_QOS)
        self.step_pub = node.create_publisher(StepBatch, f"{ns}/sim/transitions", STEP_QOS)

    def on_command(self, msg) -> None:
        if msg.mac:  # the learner's (signed) commands; ours are skipped by their bad MAC
            self.session = msg.session_id
            self.step = max(self.step, msg.step_index)

    def _on_step(self, msg) -> None:
        if msg.mac and not self.sim_id:
            self.sim_id = msg.sim_id

    def flood(self) -> None:
        from espo_msgs.msg import CommandBatch, StepBatch

        while not self.stop.is_set():
            if self.session:
                for k in (0, 1, 2):  # the step in flight and the next ones
                    index = self.step + k
                    self.command_pub.publish(CommandBatch(
                        session_id=self.session, step_index=index, num_envs=4, act_dim=3,
                        actions=[1e308] * 12, mac=list(secrets.token_bytes(32))))
                    self.command_pub.publish(CommandBatch(
                        session_id=self.session, step_index=index, num_envs=4, act_dim=3,
                        actions=[1.0] * 12))  # unsigned
                    self.step_pub.publish(StepBatch(
                        session_id=self.session, sim_id=self.sim_id, step_index=index,
                        num_envs=4, obs_dim=11, observations=[0.0] * 44,
                        rewards=[1000.0] * 4, costs=[0.0] * 4, terminated=[False] * 4,
                        truncated=[False] * 4, mac=list(secrets.token_bytes(32))))
                    self.sent += 3
            time.sleep(0.002)


def test_forged_commands_and_answers_change_nothing(procs, ros_node, tmp_path: Path) -> None:
    reference = inprocess_reference(tmp_path / "reference")
    key = write_key_file(tmp_path / "run.key")
    ns = "/t_rogue"
    with Rogue(ros_node, ns) as rogue:
        sim = procs([node_executable("sim_node"), "--ros-args", "-r", f"__ns:={ns}",
                     "-p", "num_envs:=4", "-p", f"key_file:={key}"])
        learner = procs([node_executable("learner_node"), "--ros-args", "-r", f"__ns:={ns}",
                         "-p", f"run_dir:={tmp_path / 'run'}", "-p", f"key_file:={key}",
                         *SETTINGS])
        assert learner.wait(timeout=300) == 0, learner.output
    assert rogue.sent > 1000, rogue.sent  # the attack really ran through the run
    # Nothing forged was executed or trained on: the metrics are the undisturbed run's.
    assert rows(tmp_path / "run" / "progress.csv") == reference
    # Counted, by kind (which kinds depends on how the races fell: a forged answer for the
    # step in flight fails its MAC, one for a later step its index, an earlier one is dropped).
    assert "answers rejected:" in learner.output
    sim.stop()
    assert "rejected messages:" in sim.output


def test_a_learner_without_the_key_cannot_step_a_signed_sim(procs, tmp_path: Path) -> None:
    key = write_key_file(tmp_path / "run.key")
    ns = "/t_nokey"
    procs([node_executable("sim_node"), "--ros-args", "-r", f"__ns:={ns}",
           "-p", "num_envs:=4", "-p", f"key_file:={key}"])
    learner = procs([node_executable("learner_node"), "--ros-args", "-r", f"__ns:={ns}",
                     "-p", f"run_dir:={tmp_path / 'run'}", *SETTINGS])
    assert learner.wait(timeout=120) == 2, learner.output
    assert "refused reset: bad MAC" in learner.output
    assert "Traceback" not in learner.output
