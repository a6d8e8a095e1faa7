"""A stranger on the domain cannot decide what a run's record says or what gets deployed.

Real DDS, real nodes: sim, learner and two recorders (one with the run key, one without) in
their own namespace, and a rogue in this test process that copies the run's session id from
its signed commands and publishes learner outputs of its own: PolicyCheckpoints of epoch 999
carrying a real policy, and UpdateStats of epoch 4e9, with the run's session and a made-up
MAC, and with another session (what `espo replay` of an older record sends).
"""

from __future__ import annotations

import secrets
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import Stranger, decoded, node_executable

from espo_ros.contract import POLICY_CHECKPOINT_TYPE, foreign_topic
from espo_ros.protocol import POLICY_SIGNED, Signer, read_key_file, write_key_file
from espo_ros.record.loss_report import parse_report_line
from espo_ros.record.policies import run_policies
from espo_ros.record.reader import inspect
from espo_ros.record.report_data import load_run

pytestmark = pytest.mark.ros

NS = "/t_forged"
FORGED_EPOCH = 999
FORGED_STATS_EPOCH = 4_000_000_000
OTHER_SESSION = 0x0DDBA11


class Rogue(Stranger):
    """Waits for the run's session (its signed commands) and its first policy, then publishes
    forged policies and stats until stopped."""

    def __init__(self, node, key: bytes):
        from espo_msgs.msg import PolicyCheckpoint, UpdateStats

        from espo_ros.ros.qos import LATCHED_QOS, STATS_QOS

        super().__init__(node, NS)
        self.signer = Signer(key)
        self.genuine: list = []  # the learner's policies, as the test saw them (MAC checked)
        node.create_subscription(PolicyCheckpoint, f"{NS}/learner/policy", self._on_policy,
                                 LATCHED_QOS)
        self.policy_pub = node.create_publisher(PolicyCheckpoint, f"{NS}/learner/policy",
                                                LATCHED_QOS)
        self.stats_pub = node.create_publisher(UpdateStats, f"{NS}/learner/stats", STATS_QOS)

    def _on_policy(self, msg) -> None:
        if self.signer.verify(POLICY_CHECKPOINT_TYPE, msg, POLICY_SIGNED):
            self.genuine.append(msg)

    def flood(self) -> None:
        from espo_msgs.msg import PolicyCheckpoint, UpdateStats

        while not (self.session and self.genuine) and not self.stop.is_set():
            time.sleep(0.01)
        weights = bytes(self.genuine[0].data) if self.genuine else b""  # a real policy
        while not self.stop.is_set():
            for session, mac in ((self.session, list(secrets.token_bytes(32))),
                                 (OTHER_SESSION, [])):
                self.policy_pub.publish(PolicyCheckpoint(
                    session_id=session, epoch=FORGED_EPOCH, format="espo-safetensors-v1",
                    data=weights, mac=mac))
                self.stats_pub.publish(UpdateStats(
                    session_id=session, epoch=FORGED_STATS_EPOCH, mode="reward",
                    ep_ret=1e6, ep_cost=0.0, keys=["Metrics/EpRet"], values=[1e6], mac=mac))
                self.sent += 2
            time.sleep(0.05)


def wait_for_publisher(node, topic: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not node.get_publishers_info_by_topic(topic):
        assert time.monotonic() < deadline, f"no publisher of {topic} in {timeout:g} s"
        time.sleep(0.1)


def report_counts(path: Path) -> dict[str, dict[str, int]]:
    report = inspect(path).metadata["espo_recording"]
    return {topic: parse_report_line(line) for topic, line in report.items()}


def test_forged_policies_and_stats_leave_the_record_and_espo_eval_as_the_runs(
        procs, ros_node, tmp_path: Path) -> None:
    key_file = write_key_file(tmp_path / "run.key")
    keyed, plain = tmp_path / "keyed.mcap", tmp_path / "plain.mcap"
    recorders = [procs([node_executable("recorder_node"), "--ros-args", "-r", f"__ns:={NS}",
                        "-p", f"output:={out}", "-p", "flush_period:=0.2", *extra])
                 for out, extra in ((keyed, ["-p", f"key_file:={key_file}"]), (plain, []))]
    for rec in recorders:
        rec.wait_for("recording", timeout=60)
    with Rogue(ros_node, read_key_file(key_file)) as rogue:
        learner = procs([node_executable("learner_node"), "--ros-args", "-r", f"__ns:={NS}",
                         "-p", f"run_dir:={tmp_path / 'run'}", "-p", f"key_file:={key_file}",
                         "-p", "steps_per_epoch:=800", "-p", "critic_iters:=1",
                         "-p", "epochs:=3", "-p", "wait_for_recorder:=true"])
        # The sim only once the learner is on the graph: wait_for_recorder holds the run for
        # one recorder, and the learner has then long seen the other one too (CI once lost
        # the keyed record's first stats to the plain recorder matching first).
        wait_for_publisher(ros_node, f"{NS}/learner/stats", timeout=60)
        procs([node_executable("sim_node"), "--ros-args", "-r", f"__ns:={NS}",
               "-p", "num_envs:=4", "-p", f"key_file:={key_file}"])
        assert learner.wait(timeout=300) == 0, learner.output
        time.sleep(0.5)  # forged messages after the run's last ones, too
        for rec in recorders:
            rec.stop()
            assert rec.popen.returncode == 0, rec.output
    assert rogue.sent >= 8 and len(rogue.genuine) >= 1, (rogue.sent, len(rogue.genuine))

    # With the run key: every forged output is on its foreign topic, counted as foreign,
    # and nothing of the run is lost or missing.
    topics = decoded(keyed)
    assert [s.epoch for s in topics[f"{NS}/learner/stats"]] == [0, 1, 2]
    # Every update's policy, and nothing else, on the run's topic (the rogue may miss the
    # last one: the learner exits right after publishing it, before a loaded test process
    # has taken it).
    own_policies = topics[f"{NS}/learner/policy"]
    assert {p.epoch for p in own_policies} == {1, 2, 3}
    assert {m.epoch for m in rogue.genuine} <= {1, 2, 3}
    last = max(own_policies, key=lambda p: p.epoch)
    assert {s.epoch for s in topics[foreign_topic(f"{NS}/learner/stats")]} == {
        FORGED_STATS_EPOCH}
    assert {p.epoch for p in topics[foreign_topic(f"{NS}/learner/policy")]} == {FORGED_EPOCH}
    counts = report_counts(keyed)
    assert foreign_topic(f"{NS}/learner/stats") not in counts  # counted where it arrived
    for topic in ("learner/stats", "learner/policy"):
        c = counts[f"{NS}/{topic}"]
        assert c["written"] == c["received"] and c["missing_in_sequence"] == 0, c
        assert c["foreign"] >= 4, c
    # What a reader of the record takes: the run's last policy and its three updates.
    chosen = run_policies(keyed).chosen
    assert chosen is not None and chosen[2] == last.epoch and chosen[0] == bytes(last.data)
    rows = load_run(keyed).rows
    assert len(rows) == 3 and all(r["Metrics/EpRet"] != 1e6 for r in rows)
    info = subprocess.run([sys.executable, "-m", "espo_ros.cli", "info", str(keyed)],
                          capture_output=True, text=True, timeout=120)
    assert info.returncode == 0 and "Updates:           3 of 3" in info.stdout, info.stdout
    evaluated = subprocess.run([sys.executable, "-m", "espo_ros.cli", "eval", str(keyed),
                                "--episodes", "1"], capture_output=True, text=True,
                               timeout=300)
    assert evaluated.returncode == 0, evaluated.stderr
    assert f"epoch {FORGED_EPOCH}" not in evaluated.stdout + evaluated.stderr

    # Without the key the session still tells a replayed record's outputs from the run's.
    plain_topics = decoded(plain)
    assert {s.session_id for s in plain_topics[foreign_topic(f"{NS}/learner/stats")]} >= {
        OTHER_SESSION}
    assert OTHER_SESSION not in {p.session_id for p in plain_topics[f"{NS}/learner/policy"]}
