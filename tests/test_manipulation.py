"""ESPO's gradient and sample manipulation against the paper's formulas."""

from __future__ import annotations

import math

import pytest
import torch

from espo_ros.algo.manipulation import (
    COST,
    REWARD,
    SOFT,
    SampleManipulation,
    combine_directions,
    crpo_mode,
    is_conflict,
    soft_region_mode,
)


def random_pair(conflict: bool, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    while True:
        g_r = torch.randn(50, generator=gen, dtype=torch.float64)
        g_c = torch.randn(50, generator=gen, dtype=torch.float64)
        if (g_r @ g_c < 0) == conflict:
            return g_r, g_c


@pytest.mark.parametrize("seed", range(5))
def test_conflict_combination_is_the_projection_formula(seed: int) -> None:
    g_r, g_c = random_pair(conflict=True, seed=seed)
    x_r, x_c = 0.3, 0.7
    d = combine_directions(g_r, g_c, x_r, x_c)
    proj_r = g_r - (g_r @ g_c) / (g_c @ g_c) * g_c
    proj_c = g_c - (g_c @ g_r) / (g_r @ g_r) * g_r
    torch.testing.assert_close(d, x_r * proj_r + x_c * proj_c)
    # Each projected part is orthogonal to the other direction.
    assert abs(float(proj_r @ g_c)) < 1e-9
    assert abs(float(proj_c @ g_r)) < 1e-9


@pytest.mark.parametrize("seed", range(5))
def test_no_conflict_combination_is_the_weighted_sum(seed: int) -> None:
    g_r, g_c = random_pair(conflict=False, seed=seed)
    assert not is_conflict(g_r, g_c)
    torch.testing.assert_close(combine_directions(g_r, g_c, 0.5, 0.5), 0.5 * g_r + 0.5 * g_c)


def test_hand_computed_projection() -> None:
    g_r = torch.tensor([1.0, 0.0], dtype=torch.float64)
    g_c = torch.tensor([-1.0, 1.0], dtype=torch.float64)
    # proj_r = (1,0) - (-1/2)(-1,1) = (0.5, 0.5); proj_c = (-1,1) - (-1)(1,0) = (0, 1)
    d = combine_directions(g_r, g_c, 0.5, 0.5)
    torch.testing.assert_close(d, torch.tensor([0.25, 0.75], dtype=torch.float64))


def test_mode_at_and_around_region_edges() -> None:
    b, hp, hm = 25.0, 9.0, -9.0
    assert soft_region_mode(34.0, b, hp, hm) == SOFT  # exactly b + h+
    assert soft_region_mode(34.0 + 1e-9, b, hp, hm) == COST
    assert soft_region_mode(16.0, b, hp, hm) == SOFT  # exactly b + h-
    assert soft_region_mode(16.0 - 1e-9, b, hp, hm) == REWARD
    assert soft_region_mode(25.0, b, hp, hm) == SOFT


def test_mode_with_infinite_h() -> None:
    # Walker2d preset: h+ = inf, h- = 0: never a cost step.
    assert soft_region_mode(1e12, 40.0, math.inf, 0.0) == SOFT
    assert soft_region_mode(39.9, 40.0, math.inf, 0.0) == REWARD
    # Reacher preset: h+ = 0, h- = -inf: never a reward step.
    assert soft_region_mode(-1e12, 40.0, 0.0, -math.inf) == SOFT
    assert soft_region_mode(40.1, 40.0, 0.0, -math.inf) == COST


def test_crpo_hard_switch() -> None:
    assert crpo_mode(25.0, 25.0, 0.0) == REWARD
    assert crpo_mode(25.1, 25.0, 0.0) == COST
    assert crpo_mode(26.9, 25.0, 2.0) == REWARD


def manipulation(**kw) -> SampleManipulation:
    args = dict(base_samples=1000, num_envs=16, zeta_plus=0.1, zeta_minus=-0.4, h_plus=9.0,
                h_minus=-9.0, total_epochs=10)
    args.update(kw)
    return SampleManipulation(**args)


def test_sample_count_rule_with_rounding() -> None:
    sm = manipulation()
    # 1000 * 1.1 = 1100 -> 69 vector steps of 16 = 1104; 1000 * 0.6 = 600 -> 38 * 16 = 608.
    assert sm.count(0, SOFT, conflict=True) == 1104
    assert sm.count(0, SOFT, conflict=False) == 608
    assert sm.count(0, REWARD, conflict=True) == 608
    assert sm.count(0, COST, conflict=True) == 608
    assert sm.base_count(0) == 608
    exact = manipulation(base_samples=1600, zeta_plus=0.5, zeta_minus=-0.5)
    assert exact.count(0, SOFT, True) == 2400 and exact.count(0, REWARD, False) == 800


def test_disabled_manipulation_is_fixed_size() -> None:
    sm = manipulation(enabled=False)
    assert sm.count(0, SOFT, True) == sm.count(0, REWARD, False) == 1008  # 63 * 16


def test_decay_shrinks_h_and_zeta_per_epoch() -> None:
    sm = manipulation(decay=True, total_epochs=4)
    f = (1 - 1 / 4) ** 2
    assert sm.zetas(2) == pytest.approx((0.1 * f, -0.4 * f))
    assert sm.soft_region(2) == pytest.approx((9.0 * f, -9.0 * f))
    assert sm.count(2, SOFT, True) == 16 * math.ceil(1000 * (1 + 0.1 * f) / 16)
    assert sm.count(2, REWARD, False) == 16 * math.ceil(1000 * (1 - 0.4 * f) / 16)
    assert manipulation(decay=False).zetas(2) == (0.1, -0.4)
    assert manipulation(decay=True, h_plus=math.inf).soft_region(3)[0] == math.inf
