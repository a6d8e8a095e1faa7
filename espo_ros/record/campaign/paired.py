"""Paired views: ESPO's value minus each other group's at the same seed.

The seeds pair up: a seed fixes the initial weights and the envs' seeds (every baseline's
first update is the same rollout), and on Hopper the seeds spread more than the algorithms
do, so the difference at one seed is the sharper test.
"""

from __future__ import annotations

import math
from typing import Any

PAIRED_KEYS = ("final_ep_ret", "final_ep_cost", "total_env_steps", "wall_time_s")
REFERENCE = "espo"


def paired_differences(A: dict[str, Any], other: str, key: str,
                       reference: str = REFERENCE) -> dict[str, list]:
    """``reference``'s ``key`` minus ``other``'s at each seed both ran (finite values only),
    in the reference's seed order; ``A``: group -> {"seeds": [...], key: [...]}."""
    for group in (reference, other):
        if len(set(A[group]["seeds"])) != len(A[group]["seeds"]):
            raise ValueError(f"{group} has a seed twice: {A[group]['seeds']}")
    ref = dict(zip(A[reference]["seeds"], A[reference][key]))
    base = dict(zip(A[other]["seeds"], A[other][key]))
    seeds = [s for s in ref if s in base and ref[s] is not None and base[s] is not None
             and math.isfinite(ref[s]) and math.isfinite(base[s])]
    return {"seeds": seeds, "differences": [ref[s] - base[s] for s in seeds]}


def paired_views(A: dict[str, Any], reference: str = REFERENCE) -> dict[str, Any]:
    """Every other group (baselines and variants) against the reference, seed by seed, for
    each of :data:`PAIRED_KEYS`; empty without the reference."""
    if reference not in A:
        return {}
    return {other: {key: paired_differences(A, other, key, reference) for key in PAIRED_KEYS}
            for other in A if other != reference}
