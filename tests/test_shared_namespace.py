"""Runs that share a ROS domain: in one namespace, and in two.

Real DDS, real nodes. Two sims in one namespace share its command topic and reset service.
Without a run key nothing tells them apart, so a learner that sees two refuses (or trains
on the one free sim that took its session); with a key each run's EnvSpec, resets and
answers carry its MAC, so each learner takes its own sim and trains as if alone.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest
from conftest import node_executable
from test_hostile_peers import rows
from test_session_faults import inprocess_reference, learner, sim

from espo_ros.contract import ENV_SPEC_TYPE, foreign_topic
from espo_ros.protocol import SPEC_SIGNED, Signer, read_key_file, write_key_file

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> list[dict[str, str]]:
    """The in-process metrics of the learners' settings, seed 0."""
    return inprocess_reference(tmp_path_factory.mktemp("reference"))


def test_second_run_in_the_same_namespace_never_disturbs_the_first(
        procs, ros_node, reference, tmp_path) -> None:
    """One namespace, two runs: both sims answer every reset and hear every command. The
    first run's lease keeps its sim; the newcomer either refuses (it saw two sims publish
    sim/spec, or two sims answered its session differently) or, if only the free sim took
    its session, trains correctly on that one. Which of the two depends on discovery timing;
    neither ever trains on the other run's sim, and the first run is undisturbed."""
    ns = "/t_samens"
    sim(procs, ns, None, "-p", "lease_timeout:=300.0")  # not lapsed while stopped below
    first = learner(procs, ns, tmp_path / "first")
    # After its first update, not at "training": only its first reset leases the sim, and
    # a newcomer that came before it could lease that sim (both share its reset service).
    first.wait_for("epoch    1/", timeout=120)
    first.popen.send_signal(signal.SIGSTOP)  # mid-run, however fast this machine is
    try:
        second_sim = sim(procs, ns, None, "-p", "seed:=1")
        second_sim.wait_for("ready", timeout=60)
        deadline = time.monotonic() + 30  # both sims on the graph, as a user would see them
        while ros_node.count_publishers(f"{ns}/sim/spec") < 2:
            assert time.monotonic() < deadline, "the second sim was never discovered"
            time.sleep(0.1)
        second = learner(procs, ns, tmp_path / "second", None, "-p", "seed:=1")
        code = second.wait(timeout=180)
    finally:
        first.popen.send_signal(signal.SIGCONT)
    assert "Traceback" not in second.output
    if code == 0:
        assert rows(tmp_path / "second" / "progress.csv") == \
            inprocess_reference(tmp_path / "ref1", "--seed", "1")
    else:
        assert code == 2, second.output
        assert (f"2 sim nodes in {ns} (" in second.output
                or f"two sims in {ns} answered step" in second.output), second.output
        assert "another run shares this ROS domain and namespace" in second.output
    assert first.wait(timeout=300) == 0, first.output
    assert rows(tmp_path / "first" / "progress.csv") == reference
    second_sim.stop()
    # Whether the first run's commands reach the second sim at all (to be refused) depends
    # on the stopped learner matching the new sim's reader after SIGCONT, before its run
    # ends: a race, so not asserted.
    assert "Traceback" not in second_sim.output, second_sim.output


@pytest.mark.slow
def test_two_runs_in_one_domain_in_two_namespaces_are_as_alone(procs, reference,
                                                               tmp_path) -> None:
    seed1 = inprocess_reference(tmp_path / "reference1", "--seed", "1")
    keys = [write_key_file(tmp_path / f"run{k}.key") for k in (0, 1)]
    runs = []
    for k in (0, 1):  # /clock and /diagnostics are shared; the sims publish both
        sim(procs, f"/t_two{k}", keys[k], "-p", f"seed:={k}")
        runs.append(learner(procs, f"/t_two{k}", tmp_path / f"run{k}", keys[k],
                            "-p", f"seed:={k}"))
    for run in runs:
        assert run.wait(timeout=300) == 0, run.output
    assert rows(tmp_path / "run0" / "progress.csv") == reference
    assert rows(tmp_path / "run1" / "progress.csv") == seed1


@pytest.mark.slow
def test_keyed_runs_in_one_namespace_each_train_on_their_own_sim(procs, reference,
                                                                  tmp_path) -> None:
    """Each learner starts while the other run's sim is already there (still finding its
    sims when the stranger appears, the case that stopped a run before): it takes the sim
    whose EnvSpec carries its key's MAC, asks again when the other sim answers its reset
    first, and trains exactly as the in-process run of its seed."""
    ns = "/t_keyedns"
    seed1 = inprocess_reference(tmp_path / "reference1", "--seed", "1")
    keys = [write_key_file(tmp_path / f"run{k}.key") for k in (0, 1)]
    out = tmp_path / "run0.mcap"  # run 0's recorder, with its key
    recorder = procs([node_executable("recorder_node"), "--ros-args", "-r", f"__ns:={ns}",
                      "-p", f"output:={out}", "-p", f"key_file:={keys[0]}"])
    recorder.wait_for("recording", timeout=60)
    for k in (0, 1):
        sim(procs, ns, keys[k], "-p", f"seed:={k}").wait_for("ready", timeout=60)
    runs = [learner(procs, ns, tmp_path / f"run{k}", keys[k], "-p", f"seed:={k}")
            for k in (0, 1)]
    for run in runs:
        assert run.wait(timeout=300) == 0, run.output
        assert "Traceback" not in run.output
    assert rows(tmp_path / "run0" / "progress.csv") == reference
    assert rows(tmp_path / "run1" / "progress.csv") == seed1
    recorder.stop()
    assert recorder.popen.returncode == 0, recorder.output
    # The record keeps run 0's sim's EnvSpecs as the run's (signed with its key, its seed),
    # and run 1's apart on the foreign topic.
    specs = raw_specs(out)
    own, other = Signer(read_key_file(keys[0])), Signer(read_key_file(keys[1]))
    for topic, signer, seed in ((f"{ns}/sim/spec", own, 0),
                                (foreign_topic(f"{ns}/sim/spec"), other, 1)):
        assert specs[topic], topic
        assert all(signer.verify(ENV_SPEC_TYPE, m, SPEC_SIGNED) for m in specs[topic]), topic
        assert {m.seed for m in specs[topic]} == {seed}, topic


def raw_specs(path: Path) -> dict[str, list]:
    """A record's EnvSpecs per topic, as rclpy deserialises their bytes."""
    from espo_msgs.msg import EnvSpec
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message

    per_topic: dict[str, list] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if channel.topic.endswith("/sim/spec"):
                per_topic.setdefault(channel.topic, []).append(
                    deserialize_message(message.data, EnvSpec))
    return per_topic

def test_two_sims_of_one_key_in_one_namespace_are_refused_or_agree(
        procs, ros_node, reference, tmp_path) -> None:
    """The key tells another run's sim, not two of this run's: both EnvSpecs carry its MAC.
    A learner that sees both publish sim/spec refuses, saying why; one whose graph shows the
    second only after its settle second leases both, and they answer its seeded resets
    alike, so it trains as the in-process run does. Which depends on discovery timing."""
    ns = "/t_onekey"
    key = write_key_file(tmp_path / "run.key")
    for k in (0, 1):
        sim(procs, ns, key, "-p", f"seed:={k}").wait_for("ready", timeout=60)
    deadline = time.monotonic() + 30  # both sims on the graph, as a user would see them
    while ros_node.count_publishers(f"{ns}/sim/spec") < 2:
        assert time.monotonic() < deadline, "the second sim was never discovered"
        time.sleep(0.1)
    run = learner(procs, ns, tmp_path / "run", key)
    code = run.wait(timeout=120)
    assert "Traceback" not in run.output
    if code == 0:
        assert rows(tmp_path / "run" / "progress.csv") == reference
    else:
        assert code == 2, run.output
        assert f"2 sim nodes in {ns} (" in run.output
        assert "the run key tells another run's sim by an EnvSpec without its MAC" in run.output
