"""A campaign's grid: its trials, their run names, and the sweep's resolved spec (sweep.yaml).

A trial is one training run of (task, algo, seed, num_envs, variant, settings). A sweep writes
its resolved spec to ``OUT/sweep.yaml``: a mapping with ``epochs``, ``steps_per_epoch`` and
``trials``, each trial a mapping of :data:`TRIAL_KEYS`. A campaign folder without one (the
first campaigns, trained before ``espo sweep``) has the grid its runs carry instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

SWEEP_FILE = "sweep.yaml"
DEFAULT_NUM_ENVS = 8
"""The env count whose run names carry no suffix (the campaigns' historical default)."""
TRIAL_KEYS = ("name", "task", "algo", "seed", "num_envs", "variant", "settings")
ALGO_ORDER = ("espo", "pcrpo", "crpo", "pcpo", "cup", "trpo_lag", "ppo_lag")
"""The order of the report's groups (others after these, as first seen)."""
ALGO_NAMES = {"espo": "ESPO", "pcrpo": "PCRPO", "crpo": "CRPO", "pcpo": "PCPO", "cup": "CUP",
              "trpo_lag": "TRPO-Lagrangian", "ppo_lag": "PPO-Lagrangian"}


def run_name(task: str, algo: str, seed: int, num_envs: int = DEFAULT_NUM_ENVS,
             variant: str = "") -> str:
    """``{task}-{algo}-s{seed}``, then ``-e{num_envs}`` unless 8 envs, then ``-{variant}``:
    a run with another env count or variant never takes an existing run's name."""
    envs = "" if num_envs == DEFAULT_NUM_ENVS else f"-e{num_envs}"
    return f"{task}-{algo}-s{seed}{envs}{f'-{variant}' if variant else ''}"


def group_label(algo: str, variant: str = "") -> str:
    """How the report names the runs of one (algo, variant): ``pcpo`` or ``pcpo (paper)``."""
    return f"{algo} ({variant})" if variant else algo


@dataclass(frozen=True)
class Trial:
    """One run of the grid."""

    name: str
    task: str
    algo: str
    seed: int
    num_envs: int
    variant: str = ""
    settings: tuple[str, ...] = ()

    @property
    def group(self) -> str:
        return group_label(self.algo, self.variant)


@dataclass(frozen=True)
class SweepSpec:
    """The resolved spec of a sweep: the budget and every trial."""

    epochs: int
    steps_per_epoch: int
    trials: tuple[Trial, ...]


def _trial(path: Path, i: int, item: Any) -> Trial:
    where = f"{path}: trials[{i}]"
    if not isinstance(item, dict):
        raise ValueError(f"{where} is {type(item).__name__}; a mapping of "
                         f"{', '.join(TRIAL_KEYS)} was expected")
    missing = [k for k in TRIAL_KEYS if k not in item]
    if missing:
        raise ValueError(f"{where} lacks {', '.join(missing)}; every trial needs "
                         f"{', '.join(TRIAL_KEYS)}")
    settings = item["settings"] or []
    if not isinstance(settings, list) or not all(isinstance(s, str) and "=" in s
                                                 for s in settings):
        raise ValueError(f"{where}: settings is {settings!r}; a list of KEY=VALUE expected")
    try:
        return Trial(str(item["name"]), str(item["task"]), str(item["algo"]),
                     int(item["seed"]), int(item["num_envs"]), str(item["variant"] or ""),
                     tuple(settings))
    except (TypeError, ValueError):
        raise ValueError(f"{where}: seed and num_envs must be integers, got "
                         f"{item['seed']!r} and {item['num_envs']!r}") from None


def read_sweep(path: Path) -> SweepSpec:
    """The spec at ``path`` (OUT/sweep.yaml); ValueError saying what is wrong with it."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise ValueError(f"{path}: not a readable sweep spec ({type(e).__name__}: "
                         f"{str(e).splitlines()[0] if str(e) else ''})") from None
    if not isinstance(data, dict) or not isinstance(data.get("trials"), list):
        raise ValueError(f"{path}: a YAML mapping with a trials: list (the sweep's resolved "
                         "spec) was expected")
    try:
        epochs, steps = int(data["epochs"]), int(data["steps_per_epoch"])
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"{path}: integer epochs and steps_per_epoch were expected, got "
                         f"{data.get('epochs')!r} and {data.get('steps_per_epoch')!r}") from None
    trials = tuple(_trial(path, i, t) for i, t in enumerate(data["trials"]))
    names = [t.name for t in trials]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"{path}: trial names must be unique, {', '.join(twice)} repeats")
    return SweepSpec(epochs, steps, trials)


def variant_settings(trials: tuple[Trial, ...] | list[Trial]) -> dict[tuple[str, str], list[str]]:
    """Per (task, group) of the variants: the settings its trials have beyond those every
    trial of the task has (what the variant changes)."""
    common: dict[str, set[str]] = {}
    for t in trials:
        common[t.task] = common.get(t.task, set(t.settings)) & set(t.settings)
    own: dict[tuple[str, str], list[str]] = {}
    for t in trials:
        if t.variant:
            extra = [s for s in t.settings if s not in common[t.task]]
            own.setdefault((t.task, t.group), [])
            own[(t.task, t.group)] += [s for s in extra if s not in own[(t.task, t.group)]]
    return own
