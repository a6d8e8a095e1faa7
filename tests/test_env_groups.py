"""Pipelined lockstep (env groups): the layout, the schedule, determinism and resume
in-process. Over ROS with one and two sim nodes: tests/test_ros_nodes.py
(test_ros_mode_equals_inprocess_with_one_and_two_sims, G = 1, 2, 4)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from espo_ros.algo.state import resume_trainer, save_trainer
from espo_ros.algo.trainer import Trainer
from espo_ros.config import ConfigError, build_config, validate
from espo_ros.envs.groups import (
    auto_groups,
    group_slices,
    local_groups,
    merge_steps,
    resolve_groups,
)
from espo_ros.envs.vector_env import SafeVectorEnv

SMALL = {"steps_per_epoch": 800, "num_envs": 4, "epochs": 2, "critic_iters": 2}


def deterministic(rows):
    return [{k: v for k, v in row.items() if not k.startswith("Time/")} for row in rows]


@pytest.mark.parametrize(("n", "g"), [(1, 1), (4, 2), (7, 3), (16, 4), (5, 5)])
def test_groups_tile_the_envs_as_numpy_array_split(n: int, g: int) -> None:
    slices = group_slices(n, g)
    assert [list(range(n))[sl] for sl in slices] == [
        list(part) for part in np.array_split(np.arange(n), g)]


def test_each_sim_serves_the_parts_of_the_groups_on_its_envs() -> None:
    slices = group_slices(16, 3)  # 0-5, 6-10, 11-15
    assert local_groups(slices, 0, 8) == [(0, 0, 6), (1, 6, 2)]
    assert local_groups(slices, 8, 8) == [(1, 0, 3), (2, 3, 5)]
    # Every env of every sim is in exactly one local group.
    for sims in ([16], [8, 8], [5, 6, 5], [1] * 16):
        offset, seen = 0, []
        for n in sims:
            for part in local_groups(slices, offset, n):
                seen += [offset + part.first + i for i in range(part.count)]
                sl, start = slices[part.group], offset + part.first
                assert sl.start <= start < start + part.count <= sl.stop
            offset += n
        assert seen == list(range(16))


def test_auto_and_invalid_groups() -> None:
    assert resolve_groups(0, 4) == auto_groups(4) == 1
    assert resolve_groups(0, 8) == auto_groups(8) == 1
    assert resolve_groups(0, 16) == auto_groups(16) == 2
    with pytest.raises(ValueError, match="more than num_envs"):
        resolve_groups(5, 4)
    with pytest.raises(ConfigError, match="groups=5 is invalid"):
        validate(build_config(overrides={**SMALL, "groups": 5}))
    with pytest.raises(ConfigError, match="groups=-1 is invalid"):
        validate(build_config(overrides={**SMALL, "groups": -1}))


class Spy:
    """A SafeVectorEnv that logs the order of the trainer's sends and receives."""

    def __init__(self, env: SafeVectorEnv):
        self.env, self.log, self.steps = env, [], {}
        for name in ("num_envs", "obs_dim", "act_dim", "action_low", "action_high",
                     "max_episode_steps"):
            setattr(self, name, getattr(env, name))

    def set_groups(self, slices):
        self.slices = slices

    def reset(self, seed):
        return self.env.reset(seed)

    def send(self, g, actions):
        self.log.append(("send", g))
        sl = self.slices[g]
        self.steps[g] = self.env.step_range(sl.start, sl.stop - sl.start, actions)

    def receive(self, g):
        self.log.append(("receive", g))
        return self.steps.pop(g)


def test_a_group_is_sent_its_next_step_before_the_next_group_is_received() -> None:
    cfg = build_config(overrides={**SMALL, "groups": 2})
    spy = Spy(SafeVectorEnv(cfg.task, 4))
    trainer = Trainer(cfg, spy)
    trainer.collect(3)
    # Group 1's step is in flight while group 0's answer is handled and its next step sent.
    assert spy.log == [("send", 0), ("send", 1),
                       ("receive", 0), ("send", 0), ("receive", 1), ("send", 1),
                       ("receive", 0), ("send", 0), ("receive", 1), ("send", 1),
                       ("receive", 0), ("receive", 1)]  # nothing left in flight
    # And it trains exactly as the in-process env does with the same groups.
    plain = Trainer(cfg, SafeVectorEnv(cfg.task, 4))
    plain.collect(3)
    assert all(np.array_equal(a, b) for a, b in zip(plain.buffer.obs, trainer.buffer.obs))
    assert all(np.array_equal(a, b) for a, b in zip(plain.buffer.act, trainer.buffer.act))


def test_one_group_draws_exactly_what_plain_lockstep_draws() -> None:
    """G = 1 is the loop as it was: one policy call over all envs per step, the sample
    generator's stream unchanged, written out here as the reference."""
    import torch

    cfg = build_config(overrides={**SMALL, "groups": 1})
    trainer = Trainer(cfg, SafeVectorEnv(cfg.task, 4))
    trainer.collect(20)
    ref = Trainer(cfg, SafeVectorEnv(cfg.task, 4))
    ref.reset_envs()
    for t in range(20):
        obs = ref._obs_norm
        with torch.no_grad():
            act, _ = ref.policy.sample(torch.as_tensor(obs, dtype=torch.float32),
                                       ref.sample_gen)
        step = ref.env.step(act.numpy().astype(np.float64))
        ref.normalizer.update(step.observations)
        ref._obs_norm = ref.normalizer.normalize(step.observations)
        assert np.array_equal(trainer.buffer.act[t], act.numpy()), t
        assert np.array_equal(trainer.buffer.obs[t], obs), t


@pytest.mark.parametrize("groups", [2, 4])
def test_groups_change_the_draws_but_same_groups_same_metrics(groups: int) -> None:
    cfg = build_config(overrides={**SMALL, "groups": groups})
    first = deterministic(Trainer(cfg, SafeVectorEnv(cfg.task, 4)).train())
    again = deterministic(Trainer(cfg, SafeVectorEnv(cfg.task, 4)).train())
    one = deterministic(Trainer(build_config(overrides={**SMALL, "groups": 1}),
                                SafeVectorEnv(cfg.task, 4)).train())
    assert first == again
    assert first != one  # its own streams and normaliser order: another run, as documented


def test_resume_with_groups_continues_exactly(tmp_path: Path) -> None:
    cfg = build_config(overrides={**SMALL, "groups": 2})
    trainer = Trainer(cfg, SafeVectorEnv(cfg.task, 4))
    trainer.train(epochs=1)
    path = save_trainer(trainer, tmp_path / "ck.safetensors")
    fresh = Trainer(cfg, SafeVectorEnv(cfg.task, 4))
    resume_trainer(fresh, path)
    trainer.train(epochs=1)
    fresh.train(epochs=1)
    assert deterministic(fresh.history) == deterministic(trainer.history[-1:])
    other = Trainer(build_config(overrides={**SMALL, "groups": 1}), SafeVectorEnv(cfg.task, 4))
    with pytest.raises(ConfigError, match="groups 2 in the checkpoint, 1 now"):
        resume_trainer(other, path)


def test_an_env_overriding_step_alone_refuses_groups_instead_of_being_skipped() -> None:
    class Doubled(SafeVectorEnv):
        def step(self, actions):
            step = super().step(actions)
            step.costs[:] *= 2
            return step

    cfg = build_config(overrides={**SMALL, "groups": 2})
    with pytest.raises(ValueError, match="overrides step but not step_range"):
        Trainer(cfg, Doubled(cfg.task, 4))
    Trainer(build_config(overrides={**SMALL, "groups": 1}), Doubled(cfg.task, 4))  # fine

    class DoubledRange(Doubled):
        def step_range(self, first, count, actions):
            return super().step_range(first, count, actions)

    Trainer(cfg, DoubledRange(cfg.task, 4))  # step_range redefined below step: it is used


def test_each_group_draws_from_its_own_documented_stream() -> None:
    """Group 0 from the sample generator, group g > 0 from seed + g * 1000003 (docs/ros.md):
    the first actions of each group are exactly those draws."""
    import torch

    cfg = build_config(overrides={**SMALL, "groups": 2})
    trainer = Trainer(cfg, SafeVectorEnv(cfg.task, 4))
    trainer.collect(1)
    ref = Trainer(cfg, SafeVectorEnv(cfg.task, 4))
    ref.reset_envs()
    for g, sl in enumerate(group_slices(4, 2)):
        gen = ref.sample_gen if g == 0 else torch.Generator().manual_seed(cfg.seed + 1_000_003 * g)
        with torch.no_grad():
            act, _ = ref.policy.sample(torch.as_tensor(ref._obs_norm[sl], dtype=torch.float32),
                                       gen)
        assert np.array_equal(trainer.buffer.act[0][sl], act.numpy()), g


def test_steps_of_parts_join_to_the_whole_vector_step_reward_vectors_included() -> None:
    """What a learner over two sims gets (each sim one part) equals one sim's whole step:
    rewards, costs, the multi-objective reward vectors and the final observations' indices."""
    whole, left, right = (SafeVectorEnv("SafetyHopperVelocityMO-v1", n, env_index_offset=o)
                          for n, o in ((4, 0), (1, 0), (3, 1)))
    for env in (whole, left, right):
        env.reset(7)
    actions = np.random.default_rng(0).uniform(-1, 1, (60, 4, whole.act_dim))
    finals = 0
    for a in actions:
        want = whole.step(a)
        got = merge_steps([left.step(a[:1]), right.step(a[1:])], [0, 1])
        for field in ("observations", "rewards", "costs", "terminated", "truncated",
                      "reward_vectors"):
            np.testing.assert_array_equal(getattr(got, field), getattr(want, field), field)
        assert got.final_observations.keys() == want.final_observations.keys()
        finals += len(want.final_observations)
    assert finals > 0  # the hopper falls within 60 steps of random actions
    plain = SafeVectorEnv("SafetyHopperVelocity-v1", 1)
    plain.reset(7)
    with pytest.raises(ValueError, match="some parts of the vector step have reward vectors"):
        merge_steps([left.step(actions[0, :1]), plain.step(actions[0, :1])], [0, 1])
