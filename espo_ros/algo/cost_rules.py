"""Cost rules: how the constraint J_c <= b enters an update's mode and its policy step.

Symbols (b, J_c, h+, h-, g_r, g_c, x_r, x_c) as defined in espo_ros/algo/manipulation.py.
"""

from __future__ import annotations

from typing import ClassVar

import torch

from espo_ros.algo.buffer import Batch
from espo_ros.algo.manipulation import (
    COST,
    LAGRANGIAN,
    REWARD,
    SampleManipulation,
    combine_directions,
    crpo_mode,
)
from espo_ros.algo.metrics import Metrics
from espo_ros.algo.policy_steps import Directions, PolicyStep
from espo_ros.algo.projection import fisher_combine, scale_to_kl
from espo_ros.config import TrainConfig


class CostRule:
    """Base of the cost rules: the mode of an update, its policy step, its metrics."""

    needs_directions: ClassVar[bool] = True
    """Whether the rule steps along g_r, g_c or their combination (PolicyStep.follow)."""

    def __init__(self, cfg: TrainConfig, sampler: SampleManipulation):
        self.cfg = cfg
        self.sampler = sampler
        self._mode = REWARD

    def mode(self, j_c: float, epoch: int) -> str:
        """The mode of update ``epoch`` given the episode-cost estimate J_c."""
        raise NotImplementedError

    def update(self, step: PolicyStep, batch: Batch, mode: str, dirs: Directions,
               j_c: float) -> None:
        """The policy step of the update in ``mode`` (and the rule's own state before it)."""
        raise NotImplementedError

    def skip(self, step: PolicyStep, mode: str) -> None:
        """An update skipped for non-finite data: its mode is reported, nothing moves."""
        self._mode = mode
        step.skip()

    @property
    def multiplier(self) -> float:
        """The Lagrange multiplier; rules without one report the unused initial value.

        Kept so that every algorithm's rows have the same columns. The float32 rounding is
        the one the Lagrangian rule's tensor gives it.
        """
        return float(torch.tensor(float(self.cfg.lagrange_init)))

    def metrics(self) -> Metrics:
        """The last update's mode, the multiplier and the combination weights."""
        return {"ESPO/Mode": self._mode, "Metrics/LagrangeMultiplier": self.multiplier,
                "ESPO/x_r": self.cfg.x_r, "ESPO/x_c": self.cfg.x_c}

    def stateful(self) -> dict[str, object]:
        """What a checkpoint must hold of this part, by name."""
        return {}


class GradientManipulation(CostRule):
    """PCRPO/ESPO: reward step below b + h-, cost step above b + h+, both in between."""

    def mode(self, j_c: float, epoch: int) -> str:
        return self.sampler.region_mode(j_c, epoch)

    def update(self, step: PolicyStep, batch: Batch, mode: str, dirs: Directions,
               j_c: float) -> None:
        self._mode = mode
        if mode == REWARD:
            step.follow(batch, dirs.g_r, {"reward": dirs.reward})
        elif mode == COST:
            step.follow(batch, dirs.g_c, {"cost": dirs.cost})
        else:  # soft region: both objectives, PCRPO's combination of the directions
            step.follow(batch, self.combined(dirs), {"reward": dirs.reward, "cost": dirs.cost})

    def combined(self, dirs: Directions) -> torch.Tensor:
        """The soft region's step: the paper's (euclidean) or the F-metric (fisher)
        combination, optionally scaled to the KL bound (espo_ros/algo/projection.py)."""
        cfg = self.cfg
        if cfg.projection == "fisher":
            direction = fisher_combine(dirs.g_r, dirs.g_c, dirs.reward.gradient, dirs.fvp,
                                       cfg.x_r, cfg.x_c)
        else:
            direction = combine_directions(dirs.g_r, dirs.g_c, cfg.x_r, cfg.x_c)
        return scale_to_kl(direction, dirs.fvp, cfg.target_kl) if cfg.rescale_to_kl else direction


class Switch(GradientManipulation):
    """CRPO: reward step while J_c <= b + crpo_distance, else cost step (no soft region)."""

    def mode(self, j_c: float, epoch: int) -> str:
        if epoch < self.cfg.safety_start_epoch:
            return REWARD
        return crpo_mode(j_c, self.cfg.cost_limit, self.cfg.crpo_distance)


class Lagrangian(CostRule):
    """The policy step on (A_r - lam A_c) / (1 + lam); lam >= 0 learnt by Adam."""

    needs_directions: ClassVar[bool] = False

    def __init__(self, cfg: TrainConfig, sampler: SampleManipulation):
        super().__init__(cfg, sampler)
        self.lagrange = torch.nn.Parameter(torch.tensor(float(cfg.lagrange_init)))
        self.opt = torch.optim.Adam([self.lagrange], lr=cfg.lagrange_lr)

    def mode(self, j_c: float, epoch: int) -> str:
        # The same warm-up as every algorithm: reward steps before safety_start_epoch.
        return REWARD if epoch < self.cfg.safety_start_epoch else LAGRANGIAN

    def update(self, step: PolicyStep, batch: Batch, mode: str, dirs: Directions,
               j_c: float) -> None:
        self._mode = mode
        if mode == REWARD:  # warm-up: the reward alone, lam kept at its initial value
            step.ascend(batch, batch.adv_r, dirs)
            return
        self.step_multiplier(j_c)
        step.ascend(batch, self.advantage(batch), dirs)

    def step_multiplier(self, j_c: float, upper: float | None = None) -> None:
        """Adam on -lam (J_c - b), then lam in [0, upper], before each policy step."""
        self.opt.zero_grad()
        (-self.lagrange * (j_c - self.cfg.cost_limit)).backward()
        self.opt.step()
        with torch.no_grad():
            self.lagrange.clamp_(min=0.0, max=upper)

    def advantage(self, batch: Batch) -> torch.Tensor:
        """(A_r - lam A_c) / (1 + lam) with A_r standardised and A_c only centred, as
        OmniSafe's buffer gives them to its Lagrangian algorithms (standardized_cost_adv
        subtracts the mean only); its lambda lr 0.035 is tuned on that scale."""
        lam = float(self.lagrange.detach().clamp(min=0.0))
        adv_c = batch.adv_c if batch.adv_c_centred is None else batch.adv_c_centred
        return (batch.adv_r - lam * adv_c) / (1.0 + lam)

    @property
    def multiplier(self) -> float:
        return float(self.lagrange.detach())

    def stateful(self) -> dict[str, object]:
        return {"lagrange": self.lagrange, "opt.lagrange": self.opt}
