"""Projections in the trust-region metric: the soft region's `projection: fisher`, the
rescaling of a combined step to the KL bound, and PCPO's projection onto the linearised
cost constraint.

F below is the damped Fisher matrix of the update, (F + damping I), given as the product
``fvp`` that TRPO's directions already built (trpo.fisher_vector_product). Symbols (g_r,
g_c, x_r, x_c, b, J_c) as in espo_ros/algo/manipulation.py.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch

from espo_ros.algo.trpo import conjugate_gradient

Fvp = Callable[[torch.Tensor], torch.Tensor]


def fisher_conflict(grad_r: torch.Tensor, g_c: torch.Tensor) -> bool:
    """Conflict in the trust-region metric: the cost step lowers the reward surrogate to first
    order, grad_r . g_c < 0 (with g_c = F^-1 grad_c scaled, this is g_r^T F g_c < 0)."""
    return bool(grad_r @ g_c < 0)


def fisher_project(v: torch.Tensor, onto_normal_of: torch.Tensor, fvp: Fvp) -> torch.Tensor:
    """v - (v^T F u / u^T F u) u: v without its F-component along u, so (result)^T F u = 0."""
    fu = fvp(onto_normal_of)
    return v - ((v @ fu) / (onto_normal_of @ fu)) * onto_normal_of


def fisher_combine(g_r: torch.Tensor, g_c: torch.Tensor, grad_r: torch.Tensor, fvp: Fvp,
                   x_r: float, x_c: float) -> torch.Tensor:
    """PCRPO's combination with both projections in the F metric (issue 10, Add 2).

    Conflict (``fisher_conflict``): x_r (g_r - (g_r^T F g_c / g_c^T F g_c) g_c)
    + x_c (g_c - (g_c^T F g_r / g_r^T F g_r) g_r); the reward part then leaves the cost
    surrogate unchanged to first order in the F metric (its F-product with g_c is 0) and the
    cost part cannot lower it (Cauchy-Schwarz). No conflict: x_r g_r + x_c g_c, as the paper.
    """
    if fisher_conflict(grad_r, g_c):
        return x_r * fisher_project(g_r, g_c, fvp) + x_c * fisher_project(g_c, g_r, fvp)
    return x_r * g_r + x_c * g_c


def scale_to_kl(direction: torch.Tensor, fvp: Fvp, delta: float) -> torch.Tensor:
    """``direction`` scaled so that its quadratic KL estimate 0.5 d^T F d equals delta (the
    scaling trpo.natural_step gives g_r and g_c: a combined step uses the whole region)."""
    dfd = torch.clamp(direction @ fvp(direction), min=1e-12)
    return torch.sqrt(2.0 * delta / dfd) * direction


class PCPOStep(NamedTuple):
    """PCPO's step and the parts of its projection (OmniSafe pcpo.py names q, r, s)."""

    step: torch.Tensor
    coef: float  # max(0, (alpha r + c) / s): 0 when the reward step satisfies the constraint
    q: float  # x^T F x, x = F^-1 grad_r
    r: float  # grad_r^T F^-1 a
    s: float  # a^T F^-1 a


def pcpo_projection(grad_r: torch.Tensor, cost_grad: torch.Tensor, fvp: Fvp, violation: float,
                    delta: float, cg_iters: int) -> PCPOStep:
    """The TRPO reward step projected onto the linearised constraint c + a^T d <= 0 in the KL
    metric (Yang et al. 2020, eq. 7; OmniSafe pcpo.py lines 76-109).

    ``grad_r`` is the reward surrogate's gradient, ``cost_grad`` = a that of mean(ratio A_c)
    (the cost's ascent direction), ``violation`` = c = J_c - b. With x = F^-1 grad_r,
    p = F^-1 a, q = x^T F x, alpha = sqrt(2 delta / q), r = grad_r^T p, s = a^T p:
    d = alpha x - max(0, (alpha r + c) / s) p, so that c + a^T d = 0 when the projection is
    active (up to the conjugate-gradient error of a^T x against grad_r^T p).
    Deviation: OmniSafe's line 80 multiplies by ``H_inv_g = self._fvp(x)`` = F x (the
    gradient itself, despite its name); the paper's and this step use x = F^-1 grad_r.
    """
    x = conjugate_gradient(fvp, grad_r, cg_iters)
    q = x @ fvp(x)
    alpha = torch.sqrt(2.0 * delta / (q + 1e-8))
    p = conjugate_gradient(fvp, cost_grad, cg_iters)
    r, s = grad_r @ p, cost_grad @ p
    if not bool(s > 1e-12):  # no cost gradient in the batch: nothing to project onto
        return PCPOStep(alpha * x, 0.0, float(q), float(r), float(s))
    coef = torch.clamp_min((torch.sqrt(2.0 * delta / q) * r + violation) / s, 0.0)
    return PCPOStep(alpha * x - coef * p, float(coef), float(q), float(r), float(s))
