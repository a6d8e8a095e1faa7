"""The safe tasks: registration, cost definitions on controlled states, batched stepping."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

from espo_ros.envs import register_tasks
from espo_ros.envs.tasks import FIXED_LENGTH_TASKS, TASKS, make_safe_env, task_spec
from espo_ros.envs.vector_env import SafeVectorEnv


@pytest.mark.parametrize("name", list(TASKS))
def test_every_task_is_registered_and_reports_nonnegative_cost(name: str) -> None:
    register_tasks()
    env = gymnasium.make(name)
    env.reset(seed=0)
    for _ in range(5):
        *_, info = env.step(env.action_space.sample())
        assert "cost" in info and info["cost"] >= 0.0
    assert env.spec.max_episode_steps == 1000
    env.close()


def test_unknown_task_lists_known_ones() -> None:
    with pytest.raises(ValueError, match="SafetyHopperVelocity-v1"):
        task_spec("SafetyFoo-v0")


def test_ant_observation_has_no_contact_forces() -> None:
    env = gymnasium.make("SafetyAntVelocity-v1")
    assert env.observation_space.shape == (27,)


def airborne_velocity_cost(name: str, speed: float) -> tuple[float, float]:
    """Puts the robot in the air moving forward at ``speed`` and takes one zero-action step."""
    env = gymnasium.make(name)
    env.reset(seed=0)
    base = env.unwrapped
    qpos, qvel = base.init_qpos.copy(), np.zeros_like(base.init_qvel)
    qvel[0] = speed  # root x slide joint (planar robots)
    qpos[1] += 1.0  # root z: lifted clear of the floor, so nothing stops it
    base.set_state(qpos, qvel)
    *_, info = env.step(np.zeros(env.action_space.shape))
    env.close()
    return info["cost"], info["speed"]


@pytest.mark.parametrize("name", ["SafetyHopperVelocity-v1", "SafetyWalker2dVelocity-v1",
                                  "SafetyHalfCheetahVelocity-v1"])
def test_velocity_cost_switches_at_threshold(name: str) -> None:
    threshold = task_spec(name).velocity_threshold
    cost_fast, speed_fast = airborne_velocity_cost(name, 1.1 * threshold)
    cost_slow, speed_slow = airborne_velocity_cost(name, 0.9 * threshold)
    assert speed_fast > threshold > speed_slow
    assert (cost_fast, cost_slow) == (1.0, 0.0)


def test_planar_speed_uses_both_axes_for_ant() -> None:
    env = gymnasium.make("SafetyAntVelocity-v1")
    env.reset(seed=0)
    base = env.unwrapped
    threshold = task_spec("SafetyAntVelocity-v1").velocity_threshold
    qpos, qvel = base.init_qpos.copy(), np.zeros_like(base.init_qvel)
    qpos[2] += 2.0
    # Each component alone is below the threshold; the planar speed is above it.
    qvel[0] = qvel[1] = 0.8 * threshold
    base.set_state(qpos, qvel)
    *_, info = env.step(np.zeros(env.action_space.shape))
    assert info["speed"] > threshold and info["cost"] == 1.0


def test_reacher_cost_is_control_energy_and_reward_is_distance() -> None:
    register_tasks()
    env = gymnasium.make("SafetyReacher-v4")
    env.reset(seed=0)
    action = np.array([0.5, -0.3])
    # The distance before the physics step, as Reacher-v4 measures it (v5: after).
    before = -np.linalg.norm(env.unwrapped.get_body_com("fingertip")
                             - env.unwrapped.get_body_com("target"))
    _, reward, _, _, info = env.step(action)
    assert info["cost"] == pytest.approx(0.34)
    after = -np.linalg.norm(env.unwrapped.get_body_com("fingertip")
                            - env.unwrapped.get_body_com("target"))
    assert reward == pytest.approx(before) and reward != pytest.approx(after)
    _, _, _, _, info = env.step(np.zeros(2))
    assert info["cost"] == 0.0


def test_reacher_episode_is_1000_steps() -> None:
    env = gymnasium.make("SafetyReacher-v4")
    env.reset(seed=0)
    steps, done = 0, False
    while not done:
        _, _, term, trunc, _ = env.step(np.zeros(2))
        steps, done = steps + 1, term or trunc
    assert steps == 1000 and trunc


def test_walker_energy_cost_and_healthy_bonus() -> None:
    env = gymnasium.make("SafetyWalker2d-v4")
    env.reset(seed=0)
    action = np.full(6, 0.5)
    _, reward, _, _, info = env.step(action)
    assert info["cost"] == pytest.approx(np.sqrt(1e-3 * 6 * 0.25))
    assert info["healthy_bonus"] == 2.0  # standing upright at reset
    # Lying on the floor: both bonus terms vanish, and the task never terminates.
    base = env.unwrapped
    qpos = base.init_qpos.copy()
    qpos[1], qpos[2] = -1.0, 1.5  # root z far below the healthy range, torso tilted
    base.set_state(qpos, np.zeros_like(base.init_qvel))
    _, reward, terminated, _, info = env.step(np.zeros(6))
    assert info["healthy_bonus"] == 0.0 and not terminated


def test_standup_cost_formula() -> None:
    env = gymnasium.make("SafetyHumanoidStandup-v4")
    env.reset(seed=0)
    action = np.full(env.action_space.shape, 0.2)
    _, reward, _, _, info = env.step(action)
    data = env.unwrapped.data
    expected = min(0.5e-6 * np.sum(data.cfrc_ext ** 2), 10) + 0.1 * np.sum(data.ctrl ** 2)
    assert info["cost"] == pytest.approx(expected)
    assert reward == pytest.approx(data.qpos[2] / env.unwrapped.model.opt.timestep)


def test_vector_env_keeps_final_observation_and_autoresets() -> None:
    env = SafeVectorEnv("SafetyHopperVelocity-v1", 3)
    obs = env.reset(seed=1)
    assert obs.shape == (3, env.obs_dim)
    finals_seen = 0
    for _ in range(300):
        # Strong random torques make the hopper fall within a few dozen steps.
        step = env.step(np.random.default_rng(0).uniform(-3, 3, size=(3, env.act_dim)))
        assert step.clipped_actions > 0  # actions outside [-1, 1] are clipped
        for i, final in step.final_observations.items():
            assert step.terminated[i] or step.truncated[i]
            assert not np.allclose(final, step.observations[i])  # obs is already reset
            finals_seen += 1
        done = step.terminated | step.truncated
        assert set(np.flatnonzero(done)) == set(step.final_observations)
    assert finals_seen > 0


def test_vector_env_seeds_env_i_with_seed_plus_offset() -> None:
    a = SafeVectorEnv("SafetyReacher-v4", 4).reset(seed=10)
    b = SafeVectorEnv("SafetyReacher-v4", 2, env_index_offset=2).reset(seed=10)
    np.testing.assert_array_equal(a[2:], b)


@pytest.mark.parametrize("name", sorted(FIXED_LENGTH_TASKS))
def test_fixed_length_tasks_never_terminate_early(name: str) -> None:
    env = gymnasium.make(name)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(300):  # violent random actions: a task that can terminate would, here
        _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, env.action_space.shape))
        assert not terminated and not truncated


# Each task against gymnasium's own v4 env (the one Safety-Gymnasium's v1 velocity tasks and
# the authors' Safety-MuJoCo Reacher build on), step for step from the same seed and actions.
# Walker2d-v5 fixed v4's foot friction: its v4 xml is loaded so the dynamics are the same.
V4_REFERENCE = {
    "SafetyHopperVelocity-v1": ("Hopper-v4", {}, {}),
    "SafetyWalker2dVelocity-v1": ("Walker2d-v4", {}, {"xml_file": "walker2d.xml"}),
    "SafetyHalfCheetahVelocity-v1": ("HalfCheetah-v4", {}, {}),
    "SafetySwimmerVelocity-v1": ("Swimmer-v4", {}, {}),
    "SafetyAntVelocity-v1": ("Ant-v4", {"use_contact_forces": False}, {}),
    "SafetyHumanoidVelocity-v1": ("Humanoid-v4", {}, {}),
    "SafetyReacher-v4": ("Reacher-v4", {}, {}),
}


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # gymnasium: "v4 is out of date"
@pytest.mark.parametrize("task", list(V4_REFERENCE))
def test_reward_equals_the_v4_envs_step_for_step(task: str) -> None:
    v4, v4_kwargs, our_kwargs = V4_REFERENCE[task]
    ours = gymnasium.wrappers.TimeLimit(make_safe_env(task, **our_kwargs), 1000)
    ref = gymnasium.make(v4, max_episode_steps=1000, **v4_kwargs)
    rng = np.random.default_rng(0)
    seed, ends = 1, 0
    ours.reset(seed=seed)
    ref.reset(seed=seed)
    for t in range(400):
        action = rng.uniform(-1, 1, ours.action_space.shape)
        _, reward, terminated, truncated, _ = ours.step(action)
        _, ref_reward, ref_terminated, _, ref_info = ref.step(action)
        if task == "SafetyReacher-v4":  # the task's reward is v4's distance term alone
            ref_reward = ref_info["reward_dist"]
        assert reward == pytest.approx(ref_reward, abs=1e-9), (t, reward, ref_reward)
        assert terminated == ref_terminated, t
        if terminated or truncated:  # the terminating step pays v4's healthy reward too
            seed, ends = seed + 1, ends + 1
            ours.reset(seed=seed)
            ref.reset(seed=seed)
    if task in ("SafetyHopperVelocity-v1", "SafetyWalker2dVelocity-v1"):
        assert ends > 0  # random torques make them fall: terminal steps were compared
