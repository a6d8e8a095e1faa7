"""Training configuration: one frozen dataclass, YAML presets of overrides, validation.

The same names are used by the ROS parameters, the YAML presets under ``config/`` and
``espo train --set key=value``.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

# Re-exported: callers read setting files and catch ConfigError through this module.
from espo_ros.config_files import ConfigError, load_overrides, parse_set_options  # noqa: F401
from espo_ros.config_ranges import RANGES, SEED_LIMIT
from espo_ros.envs.custom import default_cost_limit, task_problem
from espo_ros.envs.multi_objective import MO_TASKS, objective_names
from espo_ros.presets import DEFAULT_TASK, chosen_task_of, preset_path

DECAYING = ("h_plus", "h_minus", "zeta_plus", "zeta_minus")
"""The values Algorithm 1 can move every epoch, each with its own ``decay_<name>`` switch."""


@dataclass(frozen=True)
class AlgoSpec:
    """An algorithm as a setting of the one trainer: the names of its parts.

    The names are looked up in espo_ros/algo/registry.py (plain strings here, so that this
    module needs no torch).
    """

    cost_rule: str
    """gradient_manipulation (PCRPO/ESPO), switch (CRPO), lagrangian, pcpo or cup."""
    policy_step: str
    """trpo, ppo or cup (PPO's passes, then CUP's projection stage)."""
    sample_manipulation: bool
    """ESPO's adaptive sample count (off: zeta+ = zeta- = 0)."""
    multi_objective: bool = False
    """Several reward objectives (a multi-objective task's reward vector, CR-MOPO)."""

    @property
    def source_jc_window(self) -> int | str:
        """``jc_window: auto``: the J_c its cost rule's source reads (docs/algorithm.md)."""
        omnisafe = self.cost_rule in OMNISAFE_COST_RULES and not self.multi_objective
        return OMNISAFE_JC_WINDOW if omnisafe else JC_EPOCH


JC_EPOCH = "epoch"
"""``jc_window`` value: J_c from this epoch's finished episodes (ESPO's and PCRPO's J_c)."""
OMNISAFE_JC_WINDOW = 100
"""OmniSafe's ``logger_cfgs.window_lens`` (configs/on-policy/*.yaml): the episodes its
``Metrics/EpCost`` averages, the J_c of its multipliers, switches and projections."""
OMNISAFE_COST_RULES = frozenset({"lagrangian", "switch", "pcpo", "cup"})
"""Cost rules taken from OmniSafe, which read J_c from its window. CR-MOPO's switch is the
exception (multi-objective): its source, the authors' CMORL code, uses the batch's cost."""


ALGORITHMS: dict[str, AlgoSpec] = {
    "espo": AlgoSpec("gradient_manipulation", "trpo", True),
    "pcrpo": AlgoSpec("gradient_manipulation", "trpo", False),
    "crpo": AlgoSpec("switch", "trpo", False),
    "trpo_lag": AlgoSpec("lagrangian", "trpo", False),
    "ppo_lag": AlgoSpec("lagrangian", "ppo", False),
    "espo_trpo_lag": AlgoSpec("lagrangian", "trpo", True),
    "espo_crpo": AlgoSpec("switch", "trpo", True),
    "pcpo": AlgoSpec("pcpo", "trpo", False),
    "cup": AlgoSpec("cup", "cup", False),
    "espo_pcpo": AlgoSpec("pcpo", "trpo", True),
    "espo_cup": AlgoSpec("cup", "cup", True),
    "crmopo": AlgoSpec("switch", "mo_trpo", False, multi_objective=True),
    "ecrmopo": AlgoSpec("switch", "mo_trpo", True, multi_objective=True),
}


def algo_spec(name: str) -> AlgoSpec:
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ValueError(
            f"unknown algorithm {name!r}; known algorithms: {', '.join(ALGORITHMS)}") from None


@dataclass(frozen=True)
class TrainConfig:
    """Every setting of a run. Defaults are the velocity preset (paper Table 7, OmniSafe)."""

    task: str = DEFAULT_TASK
    """Safe task name (see `espo envs`), or your own env's id (docs/own-robot.md)."""
    env_module: str = ""
    """Your own Gymnasium env: the module that registers the task id."""
    model: str = ""
    """Your own MuJoCo model: its task YAML, which names the MJCF, reward and cost."""
    algo: str = "espo"
    """espo, pcrpo, crpo, trpo_lag, ppo_lag, pcpo, cup, espo_ + crpo/trpo_lag/pcpo/cup, or
    crmopo, ecrmopo (multi-objective tasks)."""
    seed: int = 0
    """Seed of the policy, the sampling and env i (env i gets seed + i)."""
    epochs: int = 500
    """Number of updates."""
    steps_per_epoch: int = 20000
    """Base sample size X: transitions per update before sample manipulation."""
    num_envs: int = 16
    """Parallel environments N (over all sim nodes in ROS mode)."""
    groups: int = 0
    """Env groups G of pipelined lockstep: while the sims step one group the learner acts
    for another (0: auto, 2 from 16 envs on, else 1; 1: plain lockstep). Same G, same
    metrics, in-process or over ROS with any number of sims."""
    gamma: float = 0.99
    """Discount of the reward and the cost return."""
    gae_lambda: float = 0.95
    """GAE lambda for both critics."""
    cost_limit: float = 25.0
    """b: the limit on the expected episode cost."""
    h_plus: float = 9.0
    """Upper edge of the soft region is b + h+ (may be inf; below 0 the region lies under b)."""
    h_minus: float = -9.0
    """Lower edge of the soft region is b + h- (h- <= h+, may be -inf)."""
    zeta_plus: float = 0.1
    """zeta+ >= 0: X(1 + zeta+) samples when the soft region meets a conflict."""
    zeta_minus: float = -0.4
    """-1 < zeta- <= 0: X(1 + zeta-) samples otherwise."""
    x_r: float = 0.5
    """Weight of the reward direction in the combination (x_r + x_c = 1)."""
    x_c: float = 0.5
    """Weight of the cost direction in the combination."""
    sample_timing: str = "top_up"
    """top_up: the conflict of update t sets its own size; next_epoch: the size of t+1."""
    decay_h_plus: bool = False
    """Algorithm 1 rows 3-4: h+ <- h+ - h+/T at every epoch (the region's top moves to b)."""
    decay_h_minus: bool = False
    """Algorithm 1 rows 6-7: h- <- h- - h-/T at every epoch (its bottom moves to b)."""
    decay_zeta_plus: bool = False
    """Algorithm 1 rows 9-10: zeta+ <- zeta+ - zeta+/T at every epoch."""
    decay_zeta_minus: bool = False
    """Algorithm 1 rows 12-13: zeta- <- zeta- - zeta-/T at every epoch."""
    safety_start_epoch: int = 0
    """Epochs before this one are all reward steps."""
    crpo_distance: float = 0.0
    """CRPO: reward step while J_c <= b + distance (OmniSafe uses 2)."""
    target_kl: float = 0.01
    """delta: KL bound of every TRPO step."""
    jc_window: int | str = "auto"
    """Episodes J_c is the mean of, for the mode, multiplier, switch or projection: epoch
    (this epoch's), N (the last N finished, as OmniSafe's window) or auto (by algorithm)."""
    kl_reduction: str = "mean"
    """TRPO's KL over action dimensions: mean (OmniSafe, velocity presets) or sum (CMORL)."""
    cg_iters: int = 15
    """Conjugate-gradient iterations."""
    cg_damping: float = 0.1
    """Damping added to the Fisher-vector product."""
    line_search_decay: float = 0.8
    """Backtracking factor of the line search."""
    line_search_steps: int = 15
    """Backtracking steps before the update is rejected."""
    accept_ratio: float = 0.0
    """Line search accepts when improvement >= accept_ratio * expected improvement."""
    critic_lr: float = 1e-3
    """Adam learning rate of both critics."""
    critic_iters: int = 10
    """Passes over the batch per critic update."""
    critic_batch_size: int = 128
    """Critic minibatch size."""
    critic_l2: float = 0.001
    """L2 coefficient on critic weights."""
    hidden_sizes: tuple[int, ...] = (64, 64)
    """MLP hidden layers of the policy and both critics."""
    activation: str = "tanh"
    """tanh or relu."""
    log_std_init: float = 0.0
    """Initial log std of the Gaussian policy (0: OmniSafe's and the authors' code)."""
    obs_normalize: bool = True
    """Running observation normalisation."""
    obs_clip: float = 5.0
    """Clip of normalised observations."""
    max_grad_norm: float = 40.0
    """Gradient-norm clip of the critics and PPO."""
    lagrange_init: float = 0.001
    """Initial Lagrange multiplier."""
    lagrange_lr: float = 0.035
    """Adam learning rate of the Lagrange multiplier."""
    ppo_clip: float = 0.2
    """PPO ratio clip."""
    ppo_iters: int = 40
    """PPO passes over the batch."""
    ppo_batch_size: int = 64
    """PPO minibatch size."""
    ppo_lr: float = 3e-4
    """PPO Adam learning rate."""
    ppo_lr_decay: bool = True
    """PPO's learning rate falls linearly to 0 over the epochs (OmniSafe's linear_lr_decay)."""
    ppo_critic_lr: float = 3e-4
    """Adam lr of the critics PPO trains inside its passes (OmniSafe PPOLag's critic lr)."""
    ppo_target_kl: float = 0.02
    """PPO stops its passes when the mean KL exceeds this."""
    projection: str = "euclidean"
    """Soft-region combination: euclidean (the paper's) or fisher (in the trust-region metric)."""
    rescale_to_kl: bool = False
    """Scale the soft region's combined step so that 0.5 d^T F d = target_kl."""
    pcpo_step: str = "omnisafe"
    """PCPO's reward part: omnisafe (alpha F x, F x = g: OmniSafe's pcpo.py, as the presets)
    or paper (alpha x, x = F^-1 g: the PCPO paper's KL projection)."""
    pcpo_search_steps: int = 200
    """PCPO's line-search steps (OmniSafe pcpo.py passes total_steps=200)."""
    cup_target_kl: float = 0.01
    """CUP: KL early stop of both of its stages (OmniSafe CUP.yaml target_kl)."""
    cup_lagrange_upper_bound: float = 2.0
    """CUP: nu is kept in [0, this] (OmniSafe CUP.yaml lagrangian_upper_bound)."""
    torch_threads: int = 1
    """torch intra-op threads (1 keeps both modes bit-identical and leaves cores to sims)."""
    checkpoint_every: int = 10
    """Write a checkpoint every this many epochs (and at the end)."""
    preset: str = field(default="", compare=False)
    """The preset file this config was built from (informational)."""

    @property
    def algorithm(self) -> AlgoSpec:
        return algo_spec(self.algo)

    @property
    def decaying_values(self) -> frozenset[str]:
        """The soft-region and sample values that Algorithm 1's schedule moves."""
        return frozenset(name for name in DECAYING
                         if getattr(self, f"decay_{name}"))

    @property
    def resolved_jc_window(self) -> int | str:
        """jc_window in force: auto resolved to the cost rule source's (AlgoSpec)."""
        return self.algorithm.source_jc_window if self.jc_window == "auto" else self.jc_window

    @property
    def effective_zeta(self) -> tuple[float, float]:
        """(zeta+, zeta-) in force: zero when the algorithm has no sample manipulation."""
        if self.algorithm.sample_manipulation:
            return self.zeta_plus, self.zeta_minus
        return 0.0, 0.0

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["hidden_sizes"] = list(self.hidden_sizes)
        return out


CONFIG_FIELDS = {f.name: f for f in fields(TrainConfig)}


def _int(value: Any) -> int:
    """An integer from an int, an integral float or a decimal string; never from a bool."""
    if isinstance(value, bool):
        raise ValueError  # YAML's true/yes is not a count
    if isinstance(value, float) and not value.is_integer():
        raise ValueError  # 2.5 envs: refuse rather than truncate (inf and NaN fail here too)
    if not isinstance(value, (int, float, str)):
        raise TypeError
    return int(value)


def _window(value: Any) -> Any:
    """jc_window as a count where it is one (YAML 100, "100" from a ROS string, 100.0), else
    as given: its range check names what it must be."""
    if isinstance(value, str) and value.strip().isdigit():
        return int(value)
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def _coerce(name: str, value: Any) -> Any:
    """Converts a YAML or command-line value to the field's type, or says why it can't."""
    default = getattr(TrainConfig, name, None) if name != "hidden_sizes" else (64, 64)
    try:
        if name == "hidden_sizes":
            if isinstance(value, str):
                value = [v for v in value.replace(",", " ").split()]
            if not isinstance(value, (list, tuple)):
                raise TypeError
            return tuple(_int(v) for v in value)
        if name == "jc_window":
            return _window(value)
        if isinstance(default, bool):
            if isinstance(value, str):
                if value.lower() in ("true", "1", "yes", "on"):
                    return True
                if value.lower() in ("false", "0", "no", "off"):
                    return False
                raise ValueError
            if isinstance(value, bool) or (isinstance(value, int) and value in (0, 1)):
                return bool(value)  # 0/1 as a ROS integer parameter is harmless
            raise ValueError
        if isinstance(default, int):
            return _int(value)
        if isinstance(default, float):
            if isinstance(value, str) and value.strip().lower() in ("inf", "+inf", ".inf"):
                return math.inf
            if isinstance(value, str) and value.strip().lower() in ("-inf", "-.inf"):
                return -math.inf
            if isinstance(value, bool) or not isinstance(value, (int, float, str)):
                raise TypeError
            return float(value)
        return value  # a string setting: validate checks it against its known names
    except (TypeError, ValueError, OverflowError):
        kind = {"hidden_sizes": "list of ints", "bool": "boolean (true or false)",
                "int": "integer", "float": "number"}.get(
                    "hidden_sizes" if name == "hidden_sizes" else type(default).__name__,
                    type(default).__name__)
        raise ConfigError(f"setting {name}={value!r} is invalid; expected {article(kind)}"
                          ) from None


def article(kind: str) -> str:
    return ("an " if kind[0] in "aeiou" else "a ") + kind


def validate(cfg: TrainConfig) -> TrainConfig:
    """Rejects every invalid setting before any work starts, naming value and valid range."""
    def need(ok: bool, name: str, rng: str) -> None:
        if not ok:
            raise ConfigError(f"setting {name}={getattr(cfg, name)!r} is invalid; "
                              f"expected {rng}")

    problem = task_problem(cfg.task, cfg.env_module, cfg.model)  # built in, or your own env
    if problem is not None:
        raise ConfigError(problem)
    need(cfg.algo in ALGORITHMS, "algo", "a known algorithm, one of: " + ", ".join(ALGORITHMS))
    for name, (ok, rng) in RANGES.items():
        need(ok(getattr(cfg, name)), name, rng)
    mo_task = bool(objective_names(cfg.task)) and not (cfg.env_module or cfg.model)
    if cfg.algorithm.multi_objective and not mo_task:
        raise ConfigError(f"setting algo={cfg.algo!r} is invalid for task {cfg.task}: it trains "
                          "several reward objectives and the task has one reward; expected a "
                          f"multi-objective task ({', '.join(MO_TASKS)}) or a "
                          "single-objective algorithm")
    if cfg.groups > cfg.num_envs:
        raise ConfigError(f"setting groups={cfg.groups} is invalid; expected at most "
                          f"num_envs={cfg.num_envs} groups (each needs an env) or 0 (auto)")
    if cfg.seed + cfg.num_envs > SEED_LIMIT:  # env i is seeded with seed + i
        raise ConfigError(f"settings seed={cfg.seed} and num_envs={cfg.num_envs} are invalid; "
                          "env i is seeded with seed + i, so expected seed + num_envs <= "
                          "2**32")
    if cfg.h_minus > cfg.h_plus:
        raise ConfigError(f"settings h_plus={cfg.h_plus} and h_minus={cfg.h_minus} are invalid; "
                          "expected h_minus <= h_plus (the soft region is [b + h_minus, "
                          "b + h_plus])")
    if abs(cfg.x_r + cfg.x_c - 1.0) > 1e-9:
        raise ConfigError(f"settings x_r={cfg.x_r} and x_c={cfg.x_c} are invalid; "
                          "expected x_r + x_c = 1")
    return cfg


def build_config(task: str | None = None, config_file: str | Path | None = None,
                 overrides: dict[str, Any] | None = None) -> TrainConfig:
    """Defaults, then the task's preset, then a config file, then explicit overrides."""
    layers: list[tuple[str, dict[str, Any]]] = []
    file_layer = load_overrides(config_file) if config_file is not None else {}
    overrides = dict(overrides or {})
    chosen_task = chosen_task_of(task, config_file, file_layer, overrides)
    preset = preset_path(chosen_task)
    if preset is not None:
        layers.append((str(preset), load_overrides(preset)))
    if config_file is not None:
        layers.append((str(config_file), file_layer))
    layers.append(("command line", overrides))

    values: dict[str, Any] = {}
    for source, layer in layers:
        for key, value in layer.items():
            if key not in CONFIG_FIELDS or key == "preset":
                valid = ", ".join(k for k in CONFIG_FIELDS if k != "preset")
                raise ConfigError(f"unknown setting {key!r} (from {source}); "
                                  f"valid settings: {valid}")
            values[key] = _coerce(key, value)
    values["task"] = chosen_task
    values["preset"] = str(preset) if preset else ""
    if isinstance(values.get("model"), str) and values["model"]:
        # Absolute, from wherever it was given: the run's config rebuilds the env anywhere.
        values["model"] = str(Path(values["model"]).resolve())
    cfg = validate(TrainConfig(**values))
    # The run's config records the window in force, never "auto" (resolved by algorithm).
    cfg = dataclasses.replace(cfg, jc_window=cfg.resolved_jc_window)
    # A task without a preset still gets its own default limit (safe-tasks.md, task YAML).
    return cfg if "cost_limit" in values else dataclasses.replace(
        cfg, cost_limit=default_cost_limit(cfg.task, cfg.env_module, cfg.model))


def field_docs() -> dict[str, str]:
    """The one-line docstring under each TrainConfig field (for ROS parameter descriptors)."""
    tree = ast.parse(inspect.getsource(TrainConfig))
    docs: dict[str, str] = {}
    body = tree.body[0].body
    for node, nxt in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)):
            docs[node.target.id] = str(nxt.value.value).strip()
    return docs
