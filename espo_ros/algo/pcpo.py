"""PCPO as a cost rule of the one trainer: the TRPO reward step, projected onto the
linearised cost constraint in the KL metric, then OmniSafe's CPO line search.

Source: OmniSafe omnisafe/algorithms/on_policy/second_order/pcpo.py (``PCPO._update_actor``)
and cpo.py (``CPO._cpo_search_step``), defaults from omnisafe/configs/on-policy/PCPO.yaml;
every choice with its line is listed in docs/algorithm.md ("PCPO").
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from espo_ros.algo.buffer import Batch
from espo_ros.algo.cost_rules import CostRule
from espo_ros.algo.manipulation import REWARD
from espo_ros.algo.networks import GaussianPolicy
from espo_ros.algo.policy_steps import Directions, PolicyStep, TRPOStep, surrogate
from espo_ros.algo.projection import pcpo_projection
from espo_ros.algo.trpo import LineSearchResult, flat_grad, flat_params, mean_kl, set_flat_params

PROJECTION = "projection"
"""``ESPO/Mode`` of a PCPO update whose reward step was projected (the constraint was active);
an update whose reward step already satisfied the linearised constraint reports reward."""


def cpo_line_search(policy: GaussianPolicy, direction: torch.Tensor, obs: torch.Tensor,
                    cost: Callable[[], torch.Tensor], allowed_increase: float, delta: float,
                    decay: float, max_steps: int, kl_reduction: str) -> LineSearchResult:
    """OmniSafe's ``_cpo_search_step`` with optim_case 0, as PCPO calls it: the first
    fraction decay^k whose cost surrogate rises by at most ``allowed_increase`` (max(-c, 0))
    and whose KL is <= delta; the reward is not checked (cpo.py lines 153-165). On rejection
    the old parameters stay (the step is zero, cpo.py line 170). Unlike OmniSafe, a step whose
    surrogate or KL is not finite is never accepted."""
    old = flat_params(policy)
    with torch.no_grad():
        dist = policy.distribution(obs)
        old_mean, old_std = dist.loc.clone(), dist.scale.clone()
        base = float(cost())
    fraction = 1.0
    for k in range(max_steps):
        set_flat_params(policy, old + fraction * direction)
        with torch.no_grad():
            kl = float(mean_kl(policy, obs, old_mean, old_std, kl_reduction))
            increase = float(cost()) - base
        if math.isfinite(kl) and math.isfinite(increase) and increase <= allowed_increase \
                and kl <= delta:
            return LineSearchResult(True, fraction, kl, k, {"cost": -increase})
        fraction *= decay
    set_flat_params(policy, old)
    return LineSearchResult(False, 0.0, 0.0, max_steps, {"cost": 0.0})


class PCPO(CostRule):
    """Every update after the warm-up: d = alpha x - max(0, (alpha r + c)/s) p (projection.py),
    then the CPO line search allowing the cost surrogate to rise by max(-c, 0), c = J_c - b.

    The cost surrogate is mean(ratio * A_c) with A_c only centred, as OmniSafe's buffer gives
    it (PCPO.yaml ``standardized_cost_adv: True`` subtracts the mean only), so that c and
    a^T d are in the same units; the reward direction uses the standardised A_r.
    """

    def mode(self, j_c: float, epoch: int) -> str:
        # The same warm-up as every algorithm: reward steps before safety_start_epoch.
        return REWARD if epoch < self.cfg.safety_start_epoch else PROJECTION

    def update(self, step: PolicyStep, batch: Batch, mode: str, dirs: Directions,
               j_c: float) -> None:
        self._mode = mode
        if mode == REWARD:
            step.follow(batch, dirs.g_r, {"reward": dirs.reward})
            return
        if not isinstance(step, TRPOStep) or dirs.fvp is None:
            raise ValueError("the pcpo cost rule needs the trpo policy step (its Fisher product)")
        cfg, policy = self.cfg, step.policy
        adv_c = batch.adv_c if batch.adv_c_centred is None else batch.adv_c_centred
        cost = surrogate(policy, batch, adv_c)  # mean(ratio * A_c): higher is more cost
        violation = j_c - cfg.cost_limit
        proj = pcpo_projection(dirs.reward.gradient, flat_grad(cost(), policy), dirs.fvp,
                               violation, cfg.target_kl, cfg.cg_iters)
        self._mode = PROJECTION if proj.coef > 0 else REWARD
        if not bool(torch.isfinite(proj.step).all()):
            step.skip()
            return
        result = cpo_line_search(policy, proj.step, batch.obs, cost, max(-violation, 0.0),
                                 cfg.target_kl, cfg.line_search_decay, cfg.pcpo_search_steps,
                                 cfg.kl_reduction)
        with torch.no_grad():  # OmniSafe logs loss_reward + loss_cost (pcpo.py line 131)
            loss_pi = -float(dirs.reward.value()) + float(cost())
        step.record(result, loss_pi)
