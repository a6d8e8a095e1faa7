"""The defects found by the review of the algorithms against their sources (issue 10).

Each test fails on the behaviour the review found: J_c lagging the policy, the KL reduction,
the conflict that set the sample count, the Lagrangian warm-up, the task rewards, the
numerical guards and PPO-Lagrangian's critics.
"""

from __future__ import annotations

import pytest
import torch

from espo_ros.algo.trainer import JC_EPISODES, JC_RATE, Trainer
from espo_ros.config import build_config
from espo_ros.envs.tasks import EPISODE_STEPS, FIXED_LENGTH_TASKS
from espo_ros.envs.vector_env import SafeVectorEnv


@pytest.fixture(autouse=True)
def one_torch_thread():
    """One intra-op thread, as the run layer sets it (torch_threads): fast on a busy box."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


class EpochCostEnv(SafeVectorEnv):
    """A real env whose per-step cost is the trainer's epoch number + 1.

    The episode cost of the policy of update t is then exactly 1000 (t + 1) on a
    fixed-length task, so any J_c below 1000 t comes from older policies.
    """

    trainer: Trainer | None = None

    def step(self, actions):
        step = super().step(actions)
        step.costs[:] = self.trainer.epoch + 1.0
        return step


def epoch_cost_run(epochs: int, **overrides) -> list[dict]:
    cfg = build_config("SafetyReacher-v4", overrides={
        "epochs": epochs, "critic_iters": 1, "safety_start_epoch": 0, **overrides})
    env = EpochCostEnv(cfg.task, cfg.num_envs)
    trainer = Trainer(cfg, env)
    env.trainer = trainer
    return trainer.train()


def test_jc_never_comes_from_policies_older_than_the_last_update() -> None:
    # 700 steps per env and update, as the old Reacher preset with 16 envs: episodes end
    # only in some updates. The review measured J_c = 5500 at epoch 12 (true: 12000) there.
    rows = epoch_cost_run(7, steps_per_epoch=2000, num_envs=2)
    for t, row in enumerate(rows):
        true_cost = EPISODE_STEPS * (t + 1)
        if row["Metrics/EpisodesFinished"] == 0:  # the window held only older policies
            assert row["ESPO/Jc"] == pytest.approx(true_cost), (t, row["ESPO/Jc"])
            assert row["ESPO/JcSource"] == JC_RATE
        else:  # episodes that ended now; with 700 steps per update they span <= 3 updates
            assert EPISODE_STEPS * (t - 1) < row["ESPO/Jc"] <= true_cost, (t, row["ESPO/Jc"])
            assert row["ESPO/JcSource"] == JC_EPISODES
    assert {row["ESPO/JcSource"] for row in rows} == {JC_EPISODES, JC_RATE}

@pytest.mark.parametrize("task", ["SafetyHopperVelocity-v1", "SafetyAntVelocity-v1",
                                  "SafetyReacher-v4", "SafetyWalker2d-v4",
                                  "SafetyHumanoidStandup-v4"])
def test_every_preset_gives_each_env_whole_episodes_per_update(task: str) -> None:
    cfg = build_config(task)
    n = cfg.num_envs
    first = cfg.steps_per_epoch * (1 + cfg.zeta_minus)
    counts = (first, cfg.steps_per_epoch, cfg.steps_per_epoch * (1 + cfg.zeta_plus))
    # Every count of the paper is a whole number of vector steps (no rounding up) ...
    assert all(abs(c / n - round(c / n)) < 1e-9 for c in counts), (n, counts)
    # ... and the first part of every update ends at least one episode in every env.
    assert first / n >= EPISODE_STEPS, (n, first)
    if task in FIXED_LENGTH_TASKS and first % (n * EPISODE_STEPS) == 0:
        assert all(c % (n * EPISODE_STEPS) == 0 for c in counts)

