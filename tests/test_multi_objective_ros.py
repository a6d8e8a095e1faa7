"""Multi-objective training over ROS: the reward vector travels in StepBatch.reward_vectors
(num_envs*K, named by EnvSpec.objective_names), so crmopo/ecrmopo over sim nodes train
exactly as in-process (real sim_node and learner_node processes over DDS)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import first_of_each_step, node_executable
from test_ros_nodes import call_reset, read_progress, run_side_by_side

pytestmark = pytest.mark.ros  # every test starts nodes or talks over DDS

MO_TASK = "SafetyHopperVelocityMO-v1"


def espo_train_cmd(out: Path, *extra: str, record: bool = False) -> list[str]:
    # h+- infinite: every update in the soft region, so the conflict of the K objectives'
    # and the cost's steps alone sets the next sample count (ESPO's manipulation is used).
    return [sys.executable, "-m", "espo_ros.cli", "train", *([] if record else ["--no-record"]),
            "--task", MO_TASK,
            "--algo", "ecrmopo", "--epochs", "2", "--steps-per-epoch", "400",
            "--num-envs", "4", "--set", "critic_iters=1", "--set", "cg_iters=5",
            "--set", "hidden_sizes=[16]", "--set", "h_plus=.inf", "--set", "h_minus=-.inf",
            "--set", "zeta_plus=0.5", "--out", str(out), *extra]


# G = 1 here; G = 2 and 4 over one and two sims: tests/test_ros_nodes.py (the same path
# carries the reward vectors: groups.merge_steps joins them, tests/test_multi_objective.py).
@pytest.mark.parametrize("groups", [1])
def test_ecrmopo_over_ros_equals_inprocess_with_one_and_two_sims(tmp_path: Path,
                                                                  groups: int) -> None:
    # The three runs at once (each ROS run in a free domain of its own): the metrics
    # cannot depend on timing, and the test waits for one run, not three.
    # With G = 1 the one-sim run and the in-process one are recorded too.
    outputs = run_side_by_side({
        name: espo_train_cmd(tmp_path / name, "--groups", str(groups), *extra,
                             record=groups == 1 and name != "ros2")
        for name, extra in (("ros1", ("--sim-nodes", "1")), ("ros2", ("--sim-nodes", "2")),
                            ("local", ("--inprocess",)))})
    local = read_progress(tmp_path / "local" / "progress.csv")
    assert len(local) == 2 and "Metrics/EpRet/1" in local[0]
    assert float(local[0]["Metrics/EpRet/1"]) < 0  # energy: the vector's own second entry
    for name in ("ros1", "ros2"):
        assert "over ROS 2" in outputs[name][0], outputs[name][0]
        # Lockstep and seeded envs make the transport exact: identical metrics, bit for bit
        # (each objective's return and critic loss, the CAGrad weights, the conflict).
        assert read_progress(tmp_path / name / "progress.csv") == local, name
    if groups == 1:  # the records hold the same reward vectors (the recorder's, the trainer's)
        vectors = {name: [list(m.reward_vectors) for m in decoded_steps(tmp_path / name)]
                   for name in ("ros1", "local")}
        assert vectors["ros1"] == vectors["local"] and vectors["local"]
        assert all(len(v) == 4 * 2 for v in vectors["local"])


def decoded_steps(run: Path) -> list:
    """The StepBatches of a run folder's record, decoded with the file's own schema."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(run / f"{run.name}_0.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return first_of_each_step(  # a step sent again over ROS is recorded twice
            [m for *_, m in reader.iter_decoded_messages(topics=["/espo/sim/transitions"])])


def step_batches(ros_node, ns: str, task: str, procs, count: int = 3):
    """The first ``count`` StepBatch answers of a sim of ``task`` stepped with zero actions,
    and its EnvSpec."""
    import numpy as np
    from espo_msgs.msg import CommandBatch, EnvSpec, StepBatch

    from espo_ros.protocol import new_session_id
    from espo_ros.ros.convert import command_msg
    from espo_ros.ros.qos import LATCHED_QOS, STEP_QOS

    specs: list[EnvSpec] = []
    steps: list[StepBatch] = []
    ros_node.create_subscription(EnvSpec, f"{ns}/sim/spec", specs.append, LATCHED_QOS)
    ros_node.create_subscription(StepBatch, f"{ns}/sim/transitions", steps.append, STEP_QOS)
    pub = ros_node.create_publisher(CommandBatch, f"{ns}/learner/command", STEP_QOS)
    procs([node_executable("sim_node"), "--ros-args", "-r", f"__ns:={ns}",
           "-p", f"task:={task}", "-p", "num_envs:=3"])
    deadline = time.monotonic() + 60
    while not specs or pub.get_subscription_count() == 0:
        assert time.monotonic() < deadline, "no EnvSpec / command subscription from sim_node"
        time.sleep(0.05)
    session = new_session_id()
    reply = call_reset(ros_node, ns, 1, session)
    assert reply.success, reply.message
    for index in range(count):
        pub.publish(command_msg(np.zeros((3, specs[0].act_dim)), reply.next_step_index + index,
                                None, session))
        while len(steps) <= index:
            assert time.monotonic() < deadline, f"no answer to step {index}"
            time.sleep(0.01)
    return specs[0], steps


def test_a_step_batch_carries_the_reward_vector_or_none(ros_node, procs) -> None:
    spec, steps = step_batches(ros_node, "/t_mo_vec", MO_TASK, procs)
    assert list(spec.objective_names) == ["forward", "energy"]
    for msg in steps:
        vectors = list(msg.reward_vectors)
        assert len(vectors) == 3 * 2  # num_envs*K, row-major
        for i in range(3):  # the scalar reward is the sum of the env's row
            assert vectors[2 * i] + vectors[2 * i + 1] == msg.rewards[i]
            assert vectors[2 * i + 1] == 0.0  # energy of a zero action
    spec, steps = step_batches(ros_node, "/t_one_vec", "SafetyHopperVelocity-v1", procs)
    assert list(spec.objective_names) == []
    assert all(len(msg.reward_vectors) == 0 and len(msg.rewards) == 3 for msg in steps)


def an_answer(k: int, n: int = 3):
    """A valid unsigned StepBatch of n envs (a k-objective task's reward vectors) and the
    spec of its sim, as the learner holds it."""
    import numpy as np

    from espo_ros.envs.vector_env import VectorStep
    from espo_ros.ros.convert import step_to_msg

    rng = np.random.default_rng(k)
    step = VectorStep(rng.normal(size=(n, 11)), rng.normal(size=n), rng.random(n),
                      np.zeros(n, bool), np.zeros(n, bool), {}, 0,
                      rng.normal(size=(n, k)) if k else None)
    spec = {"sim_id": "/s/sim_node", "num_envs": n, "obs_dim": 11,
            "objectives": ("forward", "energy")[:k]}
    return step_to_msg(step, 5, "/s/sim_node", 1, session_id=9), spec, step


def test_a_malformed_reward_vector_is_refused_like_any_malformed_answer() -> None:
    import math

    import numpy as np

    from espo_ros.protocol import Signer
    from espo_ros.ros.convert import check_answer, msg_to_step

    def problem(msg, spec):
        return check_answer(msg, spec, 9, 5, Signer(None))

    msg, spec, step = an_answer(2)
    assert problem(msg, spec) is None
    assert np.array_equal(msg_to_step(msg).reward_vectors, step.reward_vectors)  # (N, K)
    for values, want in ((list(msg.reward_vectors)[:-1], ("length", 5)), ([], ("length", 0)),
                         (list(msg.reward_vectors) * 2, ("length", 12))):
        msg.reward_vectors = values
        assert problem(msg, spec) == (want[0], f"wrong length {want[1]} of reward_vectors: "
                                               "expected 6")
    msg.reward_vectors = [1.0] * 5 + [math.nan]
    assert problem(msg, spec) == ("non-finite", "non-finite reward_vectors (NaN or inf): "
                                                "expected finite numbers")
    msg, spec, _ = an_answer(0)  # one reward: no vector, and none accepted
    assert problem(msg, spec) is None and msg_to_step(msg).reward_vectors is None
    msg.reward_vectors = [0.0] * 3
    assert problem(msg, spec) == ("length", "wrong length 3 of reward_vectors: expected 0")


def test_a_sim_naming_other_objectives_is_refused_in_one_line(ros_node, procs) -> None:
    """A sim of another espo_ros version (here: one that names no objectives for the
    multi-objective task) and this learner would train on different rewards."""
    from espo_msgs.msg import EnvSpec

    from espo_ros.ros.qos import LATCHED_QOS

    pub = ros_node.create_publisher(EnvSpec, "/t_mo_old/sim/spec", LATCHED_QOS)
    pub.publish(EnvSpec(task=MO_TASK, sim_id="/t_mo_old/sim_node", num_envs=2, obs_dim=11,
                        act_dim=3, action_low=[-1.0] * 3, action_high=[1.0] * 3,
                        max_episode_steps=1000, dt=0.008))
    learner = procs([node_executable("learner_node"), "--ros-args", "-r", "__ns:=/t_mo_old",
                     "-p", f"task:={MO_TASK}", "-p", "algo:=ecrmopo",
                     "-p", "connect_timeout:=30.0"])
    assert learner.wait(timeout=60) == 2, learner.output
    assert ("learner_node: error: sim /t_mo_old names the rewards of SafetyHopperVelocityMO-v1 "
            "[] but this learner's SafetyHopperVelocityMO-v1 has ['forward', 'energy']: "
            "expected sims and learner of one espo_ros version") in learner.output
    assert "Traceback" not in learner.output


def test_gymnasium_over_an_mo_sim_gives_the_reward_vectors_in_info(procs, ros_node) -> None:
    import gymnasium
    import numpy as np

    from espo_ros.envs.vector_env import SafeVectorEnv
    from espo_ros.ros.gym_env import register_envs

    register_envs()
    procs([node_executable("sim_node"), "--ros-args", "-r", "__ns:=/t_mo_gym",
           "-p", f"task:={MO_TASK}", "-p", "num_envs:=2", "-p", "publish_clock:=false"])
    envs = gymnasium.make_vec("espo_ros/RosSim-v0", num_envs=2, sim="/t_mo_gym",
                              node=ros_node, connect_timeout=60.0)
    local = SafeVectorEnv(MO_TASK, 2)
    try:
        assert np.array_equal(envs.reset(seed=3)[0], local.reset(3))
        rng = np.random.default_rng(0)
        for _ in range(30):
            actions = rng.uniform(-1, 1, (2, local.act_dim))
            _, rew, *_, info = envs.step(actions)
            ref = local.step(actions)
            assert np.array_equal(rew, ref.rewards)
            assert np.array_equal(info["rewards"], ref.reward_vectors) and info["_rewards"].all()
    finally:
        envs.close()
        local.close()


@pytest.mark.slow  # one run over ROS and its in-process reference, ~45 s
def test_answers_with_a_wrong_length_reward_vector_change_nothing(procs, ros_node,
                                                                  tmp_path: Path) -> None:
    """A peer racing the sim with answers that are right in all but the reward vector's
    length (unsigned run: no MAC to stop them first) is refused by length, never trained on."""
    import threading

    from espo_msgs.msg import CommandBatch, StepBatch

    from espo_ros.ros.qos import STEP_QOS

    done = subprocess.run(espo_train_cmd(tmp_path / "reference", "--inprocess"),
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    ns, seen = "/t_mo_rogue", {"session": 0, "step": -1, "sim_id": ""}

    def on_command(msg) -> None:
        seen["session"], seen["step"] = msg.session_id, max(seen["step"], msg.step_index)

    def on_step(msg) -> None:
        if len(msg.reward_vectors) == 8:  # the sim's own answers
            seen["sim_id"] = msg.sim_id

    ros_node.create_subscription(CommandBatch, f"{ns}/learner/command", on_command, STEP_QOS)
    ros_node.create_subscription(StepBatch, f"{ns}/sim/transitions", on_step, STEP_QOS)
    pub = ros_node.create_publisher(StepBatch, f"{ns}/sim/transitions", STEP_QOS)
    stop, sent = threading.Event(), [0]

    def flood() -> None:
        while not stop.is_set():
            if seen["sim_id"]:
                for k in (0, 1, 2):  # the step in flight and the next ones
                    pub.publish(StepBatch(
                        session_id=seen["session"], sim_id=seen["sim_id"],
                        step_index=seen["step"] + k, num_envs=4, obs_dim=11,
                        observations=[0.0] * 44, rewards=[1000.0] * 4, costs=[0.0] * 4,
                        terminated=[False] * 4, truncated=[False] * 4,
                        reward_vectors=[500.0] * 7))
                    sent[0] += 1
            time.sleep(0.002)

    rogue = threading.Thread(target=flood, daemon=True)
    rogue.start()
    try:
        procs([node_executable("sim_node"), "--ros-args", "-r", f"__ns:={ns}",
               "-p", f"task:={MO_TASK}", "-p", "num_envs:=4"])
        learner = procs([node_executable("learner_node"), "--ros-args", "-r", f"__ns:={ns}",
                         "-p", f"task:={MO_TASK}", "-p", "algo:=ecrmopo", "-p", "epochs:=2",
                         "-p", "steps_per_epoch:=400", "-p", "num_envs:=4",
                         "-p", "critic_iters:=1", "-p", "cg_iters:=5",
                         "-p", "hidden_sizes:=[16]", "-p", "h_plus:=.inf",
                         "-p", "h_minus:=-.inf", "-p", "zeta_plus:=0.5",
                         "-p", f"run_dir:={tmp_path / 'run'}"])
        assert learner.wait(timeout=300) == 0, learner.output
    finally:
        stop.set()
        rogue.join(timeout=5)
    assert sent[0] > 100, sent[0]
    assert "length:" in learner.output, learner.output[-2000:]  # refused by their length
    assert (read_progress(tmp_path / "run" / "progress.csv")
            == read_progress(tmp_path / "reference" / "progress.csv"))
