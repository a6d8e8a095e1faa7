"""Gymnasium over ROS (espo_ros/ros/gym_env.py) against real sim_node processes over DDS:
the same transitions and costs as the in-process env, gymnasium's and SB3's env checkers,
and Stable-Baselines3's PPO training on a sim node."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor

import gymnasium
import numpy as np
import pytest
from conftest import Proc, node_executable

pytestmark = pytest.mark.ros  # every test talks to sim nodes over DDS

TASK = "SafetyHopperVelocity-v1"  # random actions: costs and episode ends within 150 steps
VEC, ONE = "/gym_vec", "/gym_one"


@pytest.fixture(scope="module")
def sims():
    """Two sims for the whole module, started at once: 4 envs and 1 env. The default 10 s
    lease: each env's close() releases it, so the next test's session opens at once."""
    started = [Proc([node_executable("sim_node"), "--ros-args", "-r", f"__ns:={ns}",
                     "-p", f"task:={TASK}", "-p", f"num_envs:={n}",
                     "-p", "publish_clock:=false"])
               for ns, n in ((VEC, 4), (ONE, 1))]
    try:
        for proc in started:
            proc.wait_for("ready", timeout=60)
        yield started
    finally:
        for proc in started:
            proc.stop()


@pytest.fixture(scope="module", autouse=True)
def registered():
    from espo_ros.ros.gym_env import register_envs

    register_envs()
    register_envs()  # idempotent


def test_transitions_and_costs_equal_the_inprocess_env(sims, ros_node) -> None:
    from espo_ros.envs.vector_env import SafeVectorEnv

    # On a node of the caller's, spun by the caller (the other tests: the env's own context).
    envs = gymnasium.make_vec("espo_ros/RosSim-v0", num_envs=4, sim=VEC, node=ros_node)
    local = SafeVectorEnv(TASK, 4)
    try:
        assert envs.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
        assert envs.single_observation_space.shape == (local.obs_dim,)
        assert np.array_equal(envs.single_action_space.low, local.action_low)
        assert np.array_equal(envs.single_action_space.high, local.action_high)
        obs, _ = envs.reset(seed=11)
        assert np.array_equal(obs, local.reset(11))  # env i seeded with 11 + i on both
        rng = np.random.default_rng(0)
        costs = ends = 0
        for _ in range(150):
            actions = rng.uniform(-1.2, 1.2, (4, local.act_dim))  # some clipped by both
            obs, rew, term, trunc, info = envs.step(actions)
            ref = local.step(actions)
            assert np.array_equal(obs, ref.observations)
            assert np.array_equal(rew, ref.rewards)
            assert np.array_equal(info["cost"], ref.costs) and info["_cost"].all()
            assert np.array_equal(term, ref.terminated)
            assert np.array_equal(trunc, ref.truncated)
            done = term | trunc
            assert np.array_equal(info.get("_final_obs", np.zeros(4, bool)), done)
            for i in np.flatnonzero(done):
                assert np.array_equal(info["final_obs"][i], ref.final_observations[i])
                assert info["final_info"]["cost"][i] == ref.costs[i]
            costs += int(np.count_nonzero(ref.costs))
            ends += int(done.sum())
        assert costs > 0 and ends > 0, (costs, ends)  # the comparison covered both
    finally:
        envs.close()
        local.close()


def test_single_env_passes_the_env_checkers(sims) -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    from espo_ros.envs.vector_env import SafeVectorEnv

    env = gymnasium.make("espo_ros/RosSim-v0", sim=ONE)
    local = SafeVectorEnv(TASK, 1)
    try:
        # Its close check would connect a second env (a second or two); closed twice below.
        check_env(env.unwrapped, skip_close_check=True)
        sb3_check_env(env.unwrapped, warn=False)
        # An episode's end: its last observation, then reset() gives the sim's reset one.
        obs, info = env.reset(seed=5)
        assert info == {} and np.array_equal(obs, local.reset(5)[0])
        rng = np.random.default_rng(1)
        for _ in range(1000):
            action = rng.uniform(-1, 1, local.act_dim)
            obs, rew, term, trunc, info = env.step(action)
            ref = local.step(action[None])
            assert info == {"cost": ref.costs[0]} and rew == ref.rewards[0]
            if term or trunc:
                assert np.array_equal(obs, ref.final_observations[0])
                assert np.array_equal(env.reset()[0], ref.observations[0])
                break
            assert np.array_equal(obs, ref.observations[0])
        else:
            pytest.fail("no episode ended in 1000 random steps")
        with pytest.raises(ValueError, match=r"actions of shape \(2,\): expected \(3,\)"):
            env.step(np.zeros(2))
        with pytest.raises(ValueError, match="1 non-finite action value"):
            env.step(np.array([0.0, np.nan, 0.0]))
        with pytest.raises(ValueError, match="reset options"):
            env.reset(options={"x": 1})
    finally:
        env.close()
        local.close()
    env.close()  # twice is fine


def test_sb3_ppo_trains_on_a_sim_node(sims) -> None:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import VecMonitor

    class Costs(BaseCallback):
        def __init__(self):
            super().__init__()
            self.steps = 0
            self.costs = 0.0

        def _on_step(self) -> bool:
            self.steps += 1
            self.costs += sum(i["cost"] for i in self.locals["infos"])
            return True

    from espo_ros.ros.sb3 import ros_sim_vec_env

    vec = VecMonitor(ros_sim_vec_env(sim=VEC, num_envs=4))
    try:
        model = PPO("MlpPolicy", vec, n_steps=256, batch_size=256, n_epochs=1, seed=3,
                    policy_kwargs={"net_arch": [32, 32]}, device="cpu", verbose=0)
        # Its own logger, writing nowhere: SB3's default makes a folder /tmp/SB3-<time>.
        model.set_logger(Logger(folder=None, output_formats=[]))
        before = [p.detach().clone() for p in model.policy.parameters()]
        costs = Costs()
        model.learn(total_timesteps=2048, callback=costs)
        assert model.num_timesteps == 2048 and costs.steps == 512
        assert costs.costs > 0  # info["cost"] reached the learner's callbacks
        assert len(model.ep_info_buffer) > 0  # episodes ended and were counted
        assert model.logger.name_to_value["train/n_updates"] == 2
        assert any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters()))
    finally:
        vec.close()


def test_no_sim_is_one_line_within_the_timeout() -> None:
    from espo_ros.ros.gym_env import SimTimeoutError

    threads = threading.active_count()
    start = time.monotonic()
    with pytest.raises(SimTimeoutError) as err:
        gymnasium.make("espo_ros/RosSim-v0", sim="/gym_nobody", connect_timeout=1)
    assert time.monotonic() - start < 10
    assert str(err.value) == (
        "no EnvSpec from sim node(s) (waited 1 s): /gym_nobody (is sim_node running in that "
        "namespace, in this ROS_DOMAIN_ID?)")
    assert threading.active_count() == threads  # its executor thread ended
    with pytest.raises(ValueError, match="sim='espo' is invalid: expected a namespace"):
        gymnasium.make("espo_ros/RosSim-v0", sim="espo")
    with pytest.raises(ValueError, match="connect_timeout=0 is invalid"):
        gymnasium.make_vec("espo_ros/RosSim-v0", sim="/x", connect_timeout=0)


def test_wrong_sizes_say_what_the_sims_run_and_close_leaves_the_graph(sims, ros_node) -> None:
    # Both at once (each env has its own rclpy context): a connect takes a second or two.
    with ThreadPoolExecutor(2) as pool:
        vec = pool.submit(gymnasium.make_vec, "espo_ros/RosSim-v0", num_envs=2, sim=VEC)
        one = pool.submit(gymnasium.make, "espo_ros/RosSim-v0", sim=VEC)
    with pytest.raises(ValueError, match="num_envs=2 but the sims at /gym_vec run 4 envs: "
                                         "pass num_envs=4"):
        vec.result()
    with pytest.raises(ValueError, match="run 4 envs: gymnasium.make needs one"):
        one.result()
    envs = gymnasium.make_vec("espo_ros/RosSim-v0", num_envs=4, sim=VEC)
    name = envs.unwrapped.client.node.get_name()
    envs.reset(seed=1)
    with pytest.raises(ValueError, match=r"seed=\[1, 3, 4, 5\] is invalid"):
        envs.reset(seed=[1, 3, 4, 5])
    same = envs.reset(seed=[1, 2, 3, 4])[0]
    assert np.array_equal(same, envs.reset(seed=1)[0])
    envs.close()
    deadline = time.monotonic() + 10
    while name in ros_node.get_node_names():
        assert time.monotonic() < deadline, f"{name} still on the graph after close()"
        time.sleep(0.1)
