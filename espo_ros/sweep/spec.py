"""A sweep's grid: tasks x algorithms x seeds x variants, from a sweep file and flags.

The sweep file (``bench/campaigns/*.yaml``, docs/sweeps.md) and the resolved copy every sweep
writes to ``OUT/sweep.yaml`` share one format; the copy adds ``trials:``, the list that
``espo report OUT`` and ``espo sweep --status OUT`` read. Every trial is validated with the
same ``build_config`` as ``espo train`` before anything starts, so a bad setting fails at
once, with the trial's name, and no Ray cluster is contacted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from espo_ros.config import ALGORITHMS, build_config
from espo_ros.config_files import ConfigError, load_overrides, parse_set_options
from espo_ros.envs.tasks import TASKS
from espo_ros.record.campaign.grid import DEFAULT_NUM_ENVS, run_name
from espo_ros.record.campaign.grid import Trial as ReportedTrial

TRANSPORTS = ("inprocess", "ros")
SPEC_KEYS = ("tasks", "algos", "seeds", "epochs", "steps_per_epoch", "num_envs", "transport",
             "settings", "task_settings", "variants", "out")
# Every trial checkpoints after each update, so a retried trial repeats at most one update.
TRIAL_SETTINGS = ("checkpoint_every=1",)


@dataclass(frozen=True, kw_only=True)
class Trial(ReportedTrial):
    """One run of the grid: one ``espo train`` into OUT/runs/NAME. The report's trial (what
    sweep.yaml lists) with the budget and transport it is trained with."""

    epochs: int
    steps_per_epoch: int
    transport: str

    def train_args(self, run_dir: Path, resume: bool) -> list[str]:
        """``espo train``'s arguments (after the program): a new run into ``run_dir``, or
        its continuation from the checkpoint there (the run's stored config, unchanged)."""
        mode = ["--inprocess"] if self.transport == "inprocess" else []
        if resume:
            return ["train", *mode, "--resume", str(run_dir)]
        sets = [arg for item in self.settings for arg in ("--set", item)]
        return ["train", *mode, "--task", self.task, "--algo", self.algo,
                "--seed", str(self.seed), "--epochs", str(self.epochs),
                "--steps-per-epoch", str(self.steps_per_epoch),
                "--num-envs", str(self.num_envs), *sets, "--out", str(run_dir)]

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "task": self.task, "algo": self.algo, "seed": self.seed,
                "num_envs": self.num_envs, "variant": self.variant,
                "settings": list(self.settings)}


@dataclass
class SweepSpec:
    tasks: list[str]
    algos: list[str]
    seeds: list[int]
    epochs: int
    steps_per_epoch: int
    num_envs: dict[str, int] = field(default_factory=dict)
    transport: str = "inprocess"
    settings: list[str] = field(default_factory=list)
    task_settings: dict[str, list[str]] = field(default_factory=dict)
    variants: dict[str, dict[str, list[str]]] = field(default_factory=dict)
    out: str | None = None

    def envs_of(self, task: str) -> int:
        return self.num_envs.get(task, DEFAULT_NUM_ENVS)

    def trials(self) -> list[Trial]:
        """The grid in a fixed order (task, algorithm, variant, seed); a variant limited to
        some algorithms adds trials for those only."""
        found = []
        for task in self.tasks:
            for algo in self.algos:
                for variant, items in self._variants_of(algo):
                    for seed in self.seeds:
                        found.append(Trial(
                            run_name(task, algo, seed, self.envs_of(task), variant), task,
                            algo, seed, self.envs_of(task), variant,
                            # An item given twice (the campaigns' own
                            # checkpoint_every=1) is passed once.
                            tuple(dict.fromkeys((*TRIAL_SETTINGS, *self.settings,
                                                 *self.task_settings.get(task, []), *items))),
                            epochs=self.epochs, steps_per_epoch=self.steps_per_epoch,
                            transport=self.transport))
        return found

    def _variants_of(self, algo: str) -> list[tuple[str, list[str]]]:
        if not self.variants:
            return [("", [])]
        return [(label, list(v.get("settings", []))) for label, v in self.variants.items()
                if not v.get("algos") or algo in v["algos"]]

    def resolved(self) -> dict[str, Any]:
        """The spec as ``OUT/sweep.yaml`` holds it: the file's keys and every trial."""
        return {"tasks": self.tasks, "algos": self.algos, "seeds": self.seeds,
                "epochs": self.epochs, "steps_per_epoch": self.steps_per_epoch,
                "num_envs": {t: self.envs_of(t) for t in self.tasks},
                "transport": self.transport, "settings": self.settings,
                "task_settings": self.task_settings, "variants": self.variants,
                "out": self.out, "trials": [t.as_dict() for t in self.trials()]}


def _items(value: Any, where: str) -> list[str]:
    """A list of KEY=VALUE strings, checked for form (build_config checks key and value)."""
    if value is None:
        return []
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{where} must be a list of KEY=VALUE strings, got {value!r}")
    parse_set_options(value)
    return list(value)


def _names(value: Any, where: str, known: Any) -> list[str]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{where} must be a non-empty list of names, got {value!r}")
    unknown = [v for v in value if v not in known]
    if unknown:
        raise ConfigError(f"{where}: unknown {', '.join(unknown)}; known: "
                          f"{', '.join(known)}")
    return list(dict.fromkeys(value))


def _count(value: Any, where: str, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(f"{where} must be an integer >= {low}, got {value!r}")
    return value


def spec_from_mapping(data: dict[str, Any], source: str) -> SweepSpec:
    """A sweep spec from a sweep file's mapping (or flags in the same shape), validated."""
    unknown = sorted(set(data) - set(SPEC_KEYS) - {"trials"})
    if unknown:
        raise ConfigError(f"{source}: unknown sweep key(s) {', '.join(unknown)}; valid keys: "
                          f"{', '.join(SPEC_KEYS)}")
    missing = [k for k in ("tasks", "algos", "epochs", "steps_per_epoch") if k not in data]
    if missing:
        raise ConfigError(f"{source}: the sweep needs {', '.join(missing)}")
    seeds = data.get("seeds", [0])
    seeds = [seeds] if isinstance(seeds, int) else seeds
    if not isinstance(seeds, list) or not seeds or not all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
        raise ConfigError(f"{source}: seeds must be a list of integers >= 0, got {seeds!r}")
    tasks = _names(data["tasks"], f"{source}: tasks", TASKS)
    num_envs = data.get("num_envs") or {}
    if isinstance(num_envs, int):
        num_envs = {t: num_envs for t in tasks}
    if not isinstance(num_envs, dict):
        raise ConfigError(f"{source}: num_envs must be N or a mapping TASK: N")
    num_envs = {t: _count(n, f"{source}: num_envs of {t}") for t, n in num_envs.items()}
    transport = data.get("transport", "inprocess")
    if transport not in TRANSPORTS:
        raise ConfigError(f"{source}: transport must be one of {', '.join(TRANSPORTS)}, "
                          f"got {transport!r}")
    task_settings = data.get("task_settings") or {}
    variants = data.get("variants") or {}
    if not isinstance(task_settings, dict) or not isinstance(variants, dict):
        raise ConfigError(f"{source}: task_settings and variants must be mappings")
    algos = _names(data["algos"], f"{source}: algos", ALGORITHMS)
    spec = SweepSpec(
        tasks=tasks, algos=algos, seeds=list(dict.fromkeys(seeds)),
        epochs=_count(data["epochs"], f"{source}: epochs"),
        steps_per_epoch=_count(data["steps_per_epoch"], f"{source}: steps_per_epoch"),
        num_envs=num_envs, transport=transport,
        settings=_items(data.get("settings"), f"{source}: settings"),
        task_settings={t: _items(v, f"{source}: task_settings of {t}")
                       for t, v in task_settings.items()},
        variants={str(label): _variant(v, f"{source}: variant {label}", algos)
                  for label, v in variants.items()},
        out=data.get("out"))
    check_trials(spec)
    return spec


def _variant(value: Any, where: str, algos: list[str]) -> dict[str, list[str]]:
    if not isinstance(value, dict) or set(value) - {"settings", "algos"}:
        raise ConfigError(f"{where} must be a mapping with settings: [KEY=VALUE...] and "
                          f"optionally algos: [...], got {value!r}")
    found = {"settings": _items(value.get("settings"), f"{where} settings")}
    if value.get("algos"):
        found["algos"] = _names(value["algos"], f"{where} algos", algos)
    return found


def check_trials(spec: SweepSpec) -> None:
    """Every trial's settings as ``espo train`` would build them: a bad one fails here."""
    trials = spec.trials()
    if not trials:
        raise ConfigError("the sweep has no trial (no variant applies to its algorithms)")
    names = [t.name for t in trials]
    if len(set(names)) != len(names):
        raise ConfigError("two trials share a run folder name; give each variant its own label")
    for trial in trials:
        overrides = parse_set_options(list(trial.settings))
        overrides.update(algo=trial.algo, seed=trial.seed, epochs=trial.epochs,
                         steps_per_epoch=trial.steps_per_epoch, num_envs=trial.num_envs)
        try:
            build_config(trial.task, None, overrides)
        except ConfigError as err:
            raise ConfigError(f"trial {trial.name}: {err}") from None


def load_sweep_file(path: str | Path) -> dict[str, Any]:
    """A sweep file's mapping (its problems as one-line ConfigErrors)."""
    return load_overrides(path)


def read_resolved(out: Path) -> dict[str, Any]:
    """``OUT/sweep.yaml``, the spec a sweep wrote when it started."""
    path = out / "sweep.yaml"
    if not path.is_file():
        raise ConfigError(f"{out} is not a sweep folder: it has no sweep.yaml (expected the "
                          "--out of an `espo sweep`)")
    return load_overrides(path)


def write_resolved(spec: SweepSpec, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    text = yaml.safe_dump(spec.resolved(), sort_keys=False, default_flow_style=None,
                          width=100)
    (out / "sweep.yaml").write_text("# written by espo sweep: the sweep as it ran\n" + text)


def default_jobs(cpus: int, cpus_per_trial: float) -> int:
    """Trials at once on this machine: its cores over each trial's, at least one."""
    return max(1, math.floor(cpus / cpus_per_trial))
