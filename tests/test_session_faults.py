"""The session protocol under faults, as real processes over real DDS.

A flood of bad commands that overflows the sim's queue, answers lost to a flood of forged
ones, two runs in one domain (one namespace: the newcomer refuses; two namespaces: both as
alone), `espo train` twice at once, a replay of another run into a live one, and a sim that
dies mid-run. Every run that finishes must have the in-process metrics, bit for bit.
"""

from __future__ import annotations

import re
import secrets
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import ANSWERED_AGAIN, node_executable
from test_hostile_peers import SETTINGS, rows

from espo_ros.protocol import write_key_file

pytestmark = pytest.mark.ros

RESENT = re.compile(r"commands sent again: (\d+)")
EARLIER = re.compile(r"answers to earlier steps dropped: (\d+)")
SIM_REJECTED = re.compile(r"rejected messages: (\d+)")


def sim(procs, ns: str, key: Path | None = None, *extra: str):
    return procs([node_executable("sim_node"), "--ros-args", "-r", f"__ns:={ns}",
                  "-p", "num_envs:=4", *(["-p", f"key_file:={key}"] if key else []), *extra])


def learner(procs, ns: str, run_dir: Path, key: Path | None = None, *extra: str):
    return procs([node_executable("learner_node"), "--ros-args", "-r", f"__ns:={ns}",
                  "-p", f"run_dir:={run_dir}", *(["-p", f"key_file:={key}"] if key else []),
                  *SETTINGS, *extra])


def inprocess_reference(out: Path, *extra: str) -> list[dict[str, str]]:
    """The in-process metrics of SETTINGS with 4 envs (test_hostile_peers' reference)."""
    done = subprocess.run(
        [sys.executable, "-m", "espo_ros.cli", "train", "--inprocess", "--no-record",
         "--epochs", "2", "--steps-per-epoch", "800", "--num-envs", "4",
         "--set", "critic_iters=2", "--out", str(out), *extra],
        capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    return rows(out / "progress.csv")


def count(pattern: re.Pattern, text: str) -> int:
    match = pattern.search(text)
    assert match, text[-3000:]
    return int(match.group(1))


class Flood:
    """Bursts of forged messages into one topic of a run in ``ns``, sniffing its session.

    The forgeries carry the run's session, sim id and the step in flight (DDS carries them in
    the clear) and a random MAC: the costliest kind to reject, so a slow receiver falls
    behind and its depth-1000 reader queue may drop messages, the run's own among them.

    A burst starts once the run's step index reaches each of ``at_steps`` (by default one in
    each of the two updates' rollouts of 120 steps), not on a timer: a fast machine's run
    once ended before a timed second burst.
    """

    def __init__(self, node, ns: str, topic: str, burst: int = 10_000,
                 at_steps: tuple[int, ...] = (1, 150)):
        from espo_msgs.msg import CommandBatch, StepBatch

        from espo_ros.ros.qos import STEP_QOS

        self.kind = CommandBatch if topic == "learner/command" else StepBatch
        self.burst, self.at_steps = burst, at_steps
        self.session, self.step, self.sim_id = 0, 0, ""
        self.sent = 0
        self.bursts = 0
        self.stop = threading.Event()
        # Sniff the other side's messages: the sim's answers when forging commands, the
        # learner's commands when forging answers (never our own forgeries).
        node.create_subscription(StepBatch, f"{ns}/sim/transitions", self._on_answer, STEP_QOS)
        if self.kind is StepBatch:
            node.create_subscription(CommandBatch, f"{ns}/learner/command", self._on_command,
                                     STEP_QOS)
        self.pub = node.create_publisher(self.kind, f"{ns}/{topic}", STEP_QOS)
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _on_answer(self, msg) -> None:
        if not msg.mac:
            return
        self.sim_id = self.sim_id or msg.sim_id  # the sim's (we forge only once it is known)
        if self.kind.__name__ == "CommandBatch":  # the step in flight: the one after this
            self.session, self.step = msg.session_id, max(self.step, msg.step_index + 1)

    def _on_command(self, msg) -> None:
        self.session, self.step = msg.session_id, max(self.step, msg.step_index)

    def _forgery(self, index: int):
        mac = list(secrets.token_bytes(32))
        if self.kind.__name__ == "CommandBatch":
            return self.kind(session_id=self.session, step_index=index, num_envs=4, act_dim=3,
                             actions=[1e3] * 12, mac=mac)
        return self.kind(session_id=self.session, sim_id=self.sim_id, step_index=index,
                         num_envs=4, obs_dim=11, observations=[0.0] * 44,
                         rewards=[1000.0] * 4, costs=[0.0] * 4, terminated=[False] * 4,
                         truncated=[False] * 4, mac=mac)

    def _run(self) -> None:
        while not self.stop.is_set() and self.bursts < len(self.at_steps):
            if (not self.session or (self.kind.__name__ == "StepBatch" and not self.sim_id)
                    or self.step < self.at_steps[self.bursts]):
                time.sleep(0.005)
                continue
            forged = [self._forgery(self.step + k) for k in range(3)]
            for i in range(self.burst):
                self.pub.publish(forged[i % 3])
            self.sent += self.burst
            self.bursts += 1

    def __enter__(self) -> Flood:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(timeout=30)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> list[dict[str, str]]:
    """The in-process metrics of SETTINGS, seed 0 (what every run here must equal)."""
    return inprocess_reference(tmp_path_factory.mktemp("reference"))


@pytest.mark.slow
def test_command_flood_delays_but_never_changes_the_run(procs, ros_node, reference,
                                                        tmp_path) -> None:
    key = write_key_file(tmp_path / "run.key")
    ns = "/t_cflood"
    with Flood(ros_node, ns, "learner/command") as flood:
        the_sim = sim(procs, ns, key)
        run = learner(procs, ns, tmp_path / "run", key)
        assert run.wait(timeout=300) == 0, run.output
    assert flood.bursts >= 2, flood.bursts  # 10,000 forged commands a burst, during the run
    assert rows(tmp_path / "run" / "progress.csv") == reference
    # Whether the run's own command is crowded out of the sim's queue (and sent again)
    # depends on how fast this machine drains it, as for the answer flood: a quiet CI box
    # kept up once. The next test makes the learner send again on every machine.
    the_sim.stop(timeout=60)  # once not stopped within 10 s beside a training (CI)
    assert the_sim.popen.returncode == 0, (the_sim.popen.returncode, the_sim.output[-3000:])
    # The flood reached the sim (more than one queue's worth; DDS drops what overflows the
    # 1000-deep queues, so not every one of the 20,000 arrives).
    assert count(SIM_REJECTED, the_sim.output) > 1000


def test_a_sim_paused_mid_rollout_is_sent_the_command_again_and_answers_it_once(
        procs, ros_node, reference, tmp_path) -> None:
    """A sim that stops answering for 2 s (SIGSTOP, as a stalled host) mid-rollout: the
    learner sends the command again every resend_after (0.5 s); the sim, resumed, steps once
    and answers the repeats from its cache; the learner drops them; the run is unchanged."""
    from espo_msgs.msg import StepBatch

    from espo_ros.ros.qos import STEP_QOS

    key = write_key_file(tmp_path / "run.key")
    ns = "/t_paused"
    the_sim = sim(procs, ns, key)
    paused = threading.Event()
    paused_after: list[int] = []

    def pause_once(msg) -> None:  # an answer well inside the first rollout: more follow
        if msg.step_index >= 20 and not paused.is_set():
            paused.set()
            the_sim.popen.send_signal(signal.SIGSTOP)
            paused_after.append(msg.step_index)

    ros_node.create_subscription(StepBatch, f"{ns}/sim/transitions", pause_once, STEP_QOS)
    run = learner(procs, ns, tmp_path / "run", key)
    try:
        deadline = time.monotonic() + 120
        while not paused.is_set():
            assert time.monotonic() < deadline and run.popen.poll() is None, run.output
            time.sleep(0.01)
        time.sleep(2.0)
    finally:
        the_sim.popen.send_signal(signal.SIGCONT)
    assert run.wait(timeout=300) == 0, run.output
    assert rows(tmp_path / "run" / "progress.csv") == reference
    # Paused mid-rollout (of the first update's 120 steps), not by chance in an update.
    assert paused_after[0] < 100, paused_after
    assert count(RESENT, run.output) >= 2  # 2 s paused: sent again at least every 0.5 s
    assert count(EARLIER, run.output) >= 1  # the repeats' answers: dropped
    the_sim.stop(timeout=60)
    # Its exit report is printed as it stops: killed after the stop timeout, it has none.
    assert the_sim.popen.returncode == 0, (the_sim.popen.returncode, the_sim.output)
    assert count(ANSWERED_AGAIN, the_sim.output) >= 1  # the repeats: answered, not stepped


@pytest.mark.slow
def test_an_answer_flood_changes_nothing(procs, ros_node, reference, tmp_path) -> None:
    """Forged answers (right session and step, bad MAC) by the thousand: dropped by offset or
    rejected by MAC, never trained on; whether one of the run's own answers is lost in the
    flood (and then recovered by a re-send) depends on how fast this machine drains it."""
    key = write_key_file(tmp_path / "run.key")
    ns = "/t_aflood"
    with Flood(ros_node, ns, "sim/transitions", burst=5000) as flood:
        sim(procs, ns, key)
        run = learner(procs, ns, tmp_path / "run", key)
        assert run.wait(timeout=300) == 0, run.output
    assert flood.bursts >= 2, flood.bursts
    assert rows(tmp_path / "run" / "progress.csv") == reference
    assert "answers rejected:" in run.output


def test_a_repeated_command_is_answered_from_the_cache_never_stepped_twice(
        procs, ros_node) -> None:
    """What recovers a lost answer: the learner sends the command again and the sim answers
    it again, the same answer, without stepping; the next command is the next step."""
    from espo_msgs.msg import CommandBatch, StepBatch
    from test_ros_nodes import call_reset, sim_cmd

    from espo_ros.ros.qos import STEP_QOS

    ns = "/t_cache"
    answers: list = []
    ros_node.create_subscription(StepBatch, f"{ns}/sim/transitions", answers.append,
                                 STEP_QOS)
    pub = ros_node.create_publisher(CommandBatch, f"{ns}/learner/command", STEP_QOS)
    the_sim = procs(sim_cmd(ns, 4))
    the_sim.wait_for("ready", timeout=60)
    assert call_reset(ros_node, ns, 0, 9).success

    def send(step: int, count: int) -> None:
        pub.publish(CommandBatch(session_id=9, step_index=step, num_envs=4, act_dim=3,
                                 actions=[0.1] * 12))
        deadline = time.monotonic() + 20
        while len(answers) < count:
            assert time.monotonic() < deadline, f"no answer {count}: {the_sim.output}"
            time.sleep(0.01)

    deadline = time.monotonic() + 20
    while pub.get_subscription_count() == 0 or ros_node.count_publishers(
            f"{ns}/sim/transitions") == 0:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    send(0, 1)
    send(0, 2)  # the same command again
    send(1, 3)
    first, again, second = answers
    assert again.step_index == first.step_index == 0 and second.step_index == 1
    assert (list(again.observations), again.header.stamp) == \
        (list(first.observations), first.header.stamp)
    dt_ns = first.header.stamp.sec * 10**9 + first.header.stamp.nanosec
    stamp = second.header.stamp
    assert stamp.sec * 10**9 + stamp.nanosec == 2 * dt_ns  # two steps, not three
    the_sim.stop()
    assert count(ANSWERED_AGAIN, the_sim.output) == 1


@pytest.mark.slow
def test_espo_train_twice_at_once_picks_two_domains(procs, launcher_picks_the_domain,
                                                    reference, tmp_path) -> None:
    runs = [procs([sys.executable, "-m", "espo_ros.cli", "train", "--no-record", "--epochs",
                   "2", "--steps-per-epoch", "800", "--num-envs", "4", "--set",
                   "critic_iters=2", "--out", str(tmp_path / f"run{k}")]) for k in (0, 1)]
    for run in runs:
        assert run.wait(timeout=300) == 0, run.output
    domains = [re.search(r"ROS_DOMAIN_ID=(\d+)", run.output).group(1) for run in runs]
    assert domains[0] != domains[1], domains
    for k in (0, 1):
        assert rows(tmp_path / f"run{k}" / "progress.csv") == reference


@pytest.mark.slow
def test_replay_of_another_run_into_a_live_run_changes_nothing(procs, reference,
                                                               tmp_path) -> None:
    # Another run's record (2 envs, seed 3) in the live run's namespace, looped in real time
    # (as ros2 bag play): its EnvSpec, commands and answers all reach the live sim and
    # learner. (At --rate 0 it is a flood faster than the learner drains its queue: the
    # run's own answers are crowded out; see the soak's notes in docs/benchmarks.md.)
    other = tmp_path / "other"
    done = subprocess.run(
        [sys.executable, "-m", "espo_ros.cli", "train", "--inprocess", "--epochs", "1",
         "--steps-per-epoch", "200", "--num-envs", "2", "--seed", "3", "--set",
         "critic_iters=1", "--out", str(other)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    record = other  # the run folder (a rosbag2 bag): replay takes its newest record
    key = write_key_file(tmp_path / "run.key")
    ns = "/espo"  # the record's namespace
    the_sim = sim(procs, ns, key)
    run = learner(procs, ns, tmp_path / "run", key)
    run.wait_for("training espo", timeout=120)
    run.popen.send_signal(signal.SIGSTOP)  # mid-run until the replay is under way
    try:
        # Its spec, commands and answers only: looped, they arrive all the time (the whole
        # record loops every 1.6 s, its answers within 0.1 s of that, which a learner that
        # trains for 1 s after SIGCONT and only then matches the replay's writers can miss).
        replay = procs([sys.executable, "-m", "espo_ros.cli", "replay", str(record),
                        "--rate", "1", "--loop", "--topics", f"{ns}/sim/spec",
                        f"{ns}/learner/command", f"{ns}/sim/transitions"])
        the_sim.wait_for("rejected command", timeout=60)  # replayed commands arrive
    finally:
        run.popen.send_signal(signal.SIGCONT)
    assert run.wait(timeout=300) == 0, run.output
    replay.stop()
    assert "published" in replay.output, replay.output
    assert rows(tmp_path / "run" / "progress.csv") == reference
    assert "session:" in run.output  # the replayed answers were seen and refused
    the_sim.stop(timeout=60)
    assert the_sim.popen.returncode == 0, (the_sim.popen.returncode, the_sim.output[-3000:])
    assert count(SIM_REJECTED, the_sim.output) > 0


def test_sim_that_dies_mid_run_ends_it_within_the_step_timeout(procs, tmp_path) -> None:
    key = write_key_file(tmp_path / "run.key")
    ns = "/t_dies"
    the_sim = sim(procs, ns, key)
    run = learner(procs, ns, tmp_path / "run", key, "-p", "step_timeout:=3.0",
                  "-p", "epochs:=50")
    run.wait_for("epoch    1/50", timeout=120)
    the_sim.popen.send_signal(signal.SIGKILL)
    assert run.wait(timeout=60) == 3, run.output
    # The 3 s timeout, not the default 10 s, and no wall-clock bound (a loaded machine's
    # shutdown took 11 s once): the step re-sent every resend_after (0.5 s) until 3 s had
    # passed is at most 3 / 0.5 + 1 sends (a slow machine sends fewer, never more), then a
    # verdict that names death; DDS keeps a SIGKILLed node listed for its lease, so within
    # 3 s it may still be listed.
    assert "within the step timeout of 3 s" in run.output, run.output
    match = re.search(r"/t_dies gave no valid answer for step \d+ to (\d+) sends "
                      r"\(its node (has left the ROS graph|is still listed .*: it died)",
                      run.output)
    assert match and 3 <= int(match.group(1)) <= 3 / 0.5 + 1, run.output
    assert "Traceback" not in run.output
