"""The paper's and the rebuttal's figures that the campaign report sets its own beside."""

from __future__ import annotations

from typing import Any

# The paper's figures (shared/docs/espo-algorithm.md, "What the paper reports").
PAPER = {
    "SafetyReacher-v4": {"espo_samples": 5.7e6, "baseline_samples": 8.0e6, "saving_pct": 28.75},
    "SafetyHopperVelocity-v1": {"espo_samples": 7.3e6, "baseline_samples": 10.0e6,
                                "saving_pct": 27.0},
}
# The rebuttal's Table 1: samples to reach an EpRet
# target with EpCost within the limit 15. None = not reached within the rebuttal's budget
# (given as "over 4M").
PAPER_TARGETS = {
    "SafetyPointGoal1-v0": {"target": 3.7, "samples": {"espo": 0.7e6, "cup": 1.1e6,
                                                       "pcpo": 1.7e6, "ppo_lag": None}},
    "SafetyCarGoal1-v0": {"target": 6.6, "samples": {"espo": 1.9e6, "cup": None,
                                                     "pcpo": 2.3e6, "ppo_lag": 2.4e6}},
}
PAPER_TARGETS_BEYOND = "over 4M"
# Baselines built on a trust-region (natural-gradient) step like ESPO's own, whose wall time
# the paper compares with ESPO's.
TRUST_REGION = ("pcrpo", "crpo", "trpo_lag", "pcpo")
PAPER_TIME = "training time 21-38% less than the baselines (HumanoidStandup 76.5% of CRPO's " \
             "and 74% of PCRPO's; Walker2d 58 min vs CRPO 71 min)"
PAPER_MIX = "HumanoidStandup: ESPO 298 reward / 199 both (soft) / 3 cost updates; " \
            "CRPO 178 reward / 0 / 322 cost"

def paper_samples(samples: float | None) -> str:
    return PAPER_TARGETS_BEYOND if samples is None else f"{samples / 1e6:.1f}M"


def paper_cell(task: str, paper: dict[str, Any]) -> str:
    """The paper's samples figure for the headline: totals, or samples to the rebuttal's
    target."""
    if paper:
        return (f"{paper['espo_samples'] / 1e6:.1f}M vs {paper['baseline_samples'] / 1e6:.0f}M "
                f"(-{paper['saving_pct']:g}%)")
    rebuttal = PAPER_TARGETS.get(task)
    if rebuttal:
        return (f"to EpRet {rebuttal['target']:g}: " + ", ".join(
            f"{a} {paper_samples(n)}" for a, n in rebuttal["samples"].items()))
    return "n/a"


