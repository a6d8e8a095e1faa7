"""The task YAML of your own MuJoCo model: which sensors make the reward and the cost.

Read and checked here with no MuJoCo (the learner's settings need only its name and cost
limit); espo_ros/envs/model_env.py compiles the model and checks the names against it.
Schema (docs/own-robot.md, "The task YAML")::

    name: TwoLinkArmReach-v0   # required: the task id the run and sim/spec carry
    model: two_link_arm.xml    # required: the MJCF file, relative to this YAML
    episode_steps: 200         # steps before truncation (1000)
    frame_skip: 2              # MuJoCo steps per env step (1)
    cost_limit: 10             # default limit on the episode cost (25)
    reset_noise: 0.1           # uniform +-noise on qpos and qvel at reset (0.1)
    observation: [s1, qvel]    # sensor names or qpos/qvel/ctrl (every sensor)
    reward:                    # required: terms, summed
      - {sensor: tip_to_target, reduce: norm, weight: -1}
    cost:                      # required: terms, summed; >= 0 by construction
      - {sensor: [shoulder_speed, elbow_speed], reduce: max_abs, above: 1.5}

A term reads a sensor (a name or a list, values concatenated) or a quantity (qpos, qvel,
ctrl), reduces it to one number (value: a 1-value source as it is; norm; max_abs;
sum_squares), and with ``above`` becomes 1 where that number exceeds the threshold, else 0;
times ``weight`` (1).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from espo_ros.strict_yaml import safe_load_unique

QUANTITIES = ("qpos", "qvel", "ctrl")
REDUCTIONS = ("value", "norm", "max_abs", "sum_squares")
NON_NEGATIVE = ("norm", "max_abs", "sum_squares")
TOP_KEYS = ("name", "model", "episode_steps", "frame_skip", "cost_limit", "reset_noise",
            "observation", "reward", "cost")
TERM_KEYS = ("sensor", "quantity", "reduce", "weight", "above")
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.:-]*\Z")
DEFAULTS = {"episode_steps": 1000, "frame_skip": 1, "cost_limit": 25.0, "reset_noise": 0.1}


class ModelSpecError(ValueError):
    """The task YAML (or its model) is not usable: one line saying what and what is expected."""


@dataclass(frozen=True)
class Term:
    """One reward or cost term: a source reduced to a number, maybe thresholded, weighted."""

    sources: tuple[str, ...]  # sensor names, or one quantity
    is_quantity: bool
    reduce: str
    weight: float
    above: float | None

    def describe(self) -> str:
        what = "+".join(self.sources)
        number = what if self.reduce == "value" else f"{self.reduce}({what})"
        if self.above is not None:
            number = f"[{number} > {self.above:g}]"
        return number if self.weight == 1 else f"{self.weight:g} * {number}"


@dataclass(frozen=True)
class ModelSpec:
    """A checked task YAML; ``model`` is the MJCF path resolved against the YAML's folder."""

    path: Path
    name: str
    model: Path
    episode_steps: int
    frame_skip: int
    cost_limit: float
    reset_noise: float
    observation: tuple[str, ...] | None  # None: every sensor, in the model's order
    reward: tuple[Term, ...]
    cost: tuple[Term, ...]

    def cost_description(self) -> str:
        return " + ".join(t.describe() for t in self.cost)

    def reward_description(self) -> str:
        return " + ".join(t.describe() for t in self.reward)


def _number(where: str, value: Any, integer: bool = False) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if ok and isinstance(value, float):
        ok = math.isfinite(value) and (value.is_integer() or not integer)
    elif ok and abs(value) > 2**53 and not integer:  # float() of a 400-digit int overflows
        ok = False
    if not ok:
        kind = "an integer" if integer else "a finite number"
        raise ModelSpecError(f"{where} is {_shown(value)}; expected {kind}")
    return value


def _shown(value: Any) -> str:
    """A value as an error names it: a 400-digit number by its first digits and length."""
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:20]}... ({len(text)} characters)"


def _unknown(where: str, data: dict, known: tuple[str, ...]) -> None:
    extra = [k for k in data if k not in known]
    if extra:
        raise ModelSpecError(f"{where}: unknown key {extra[0]!r}; expected keys: "
                             f"{', '.join(known)}")


def _names(where: str, value: Any) -> tuple[str, ...]:
    names = [value] if isinstance(value, str) else value
    if not isinstance(names, list) or not names or not all(
            isinstance(n, str) and n for n in names):
        raise ModelSpecError(f"{where} is {value!r}; expected a name or a non-empty list of "
                             "names")
    return tuple(names)


def _term(where: str, data: Any, is_cost: bool) -> Term:
    if not isinstance(data, dict):
        raise ModelSpecError(f"{where} is {data!r}; expected a mapping such as "
                             "{sensor: NAME, reduce: norm, weight: -1}")
    _unknown(where, data, TERM_KEYS)
    if ("sensor" in data) == ("quantity" in data):
        raise ModelSpecError(f"{where}: expected exactly one of sensor (a sensor name or a "
                             f"list) and quantity ({', '.join(QUANTITIES)})")
    if "quantity" in data:
        if data["quantity"] not in QUANTITIES:
            raise ModelSpecError(f"{where}: quantity {data['quantity']!r} is unknown; "
                                 f"expected one of: {', '.join(QUANTITIES)}")
        sources = (data["quantity"],)
    else:
        sources = _names(f"{where}: sensor", data["sensor"])
    reduce = data.get("reduce", "value")
    if reduce not in REDUCTIONS:
        raise ModelSpecError(f"{where}: reduce {reduce!r} is unknown; expected one of: "
                             f"{', '.join(REDUCTIONS)}")
    weight = float(_number(f"{where}: weight", data.get("weight", 1.0)))
    above = data.get("above")
    above = None if above is None else float(_number(f"{where}: above", above))
    if is_cost and weight < 0:
        raise ModelSpecError(f"{where}: weight {weight:g} is negative; expected a cost "
                             "weight >= 0 (costs are >= 0)")
    if is_cost and above is None and reduce not in NON_NEGATIVE:
        raise ModelSpecError(f"{where}: reduce {reduce!r} may be negative; expected a cost "
                             f"term with reduce {', '.join(NON_NEGATIVE)} or a threshold "
                             "(above)")
    return Term(sources, "quantity" in data, reduce, weight, above)


def _terms(path: Path, data: dict, key: str) -> tuple[Term, ...]:
    if key not in data:
        raise ModelSpecError(f"{path}: {key} is missing; expected a list of terms such as "
                             "- {sensor: NAME, reduce: norm}")
    items = data[key]
    if not isinstance(items, list) or not items:
        raise ModelSpecError(f"{path}: {key} is {items!r}; expected a non-empty list of terms")
    return tuple(_term(f"{path}: {key}[{i}]", t, key == "cost") for i, t in enumerate(items))


def _read(path: Path) -> dict:
    try:
        data = safe_load_unique(path.read_text())
    except FileNotFoundError:
        raise ModelSpecError(f"model {path} does not exist; expected a task YAML "
                             "(docs/own-robot.md)") from None
    except IsADirectoryError:
        raise ModelSpecError(f"model {path} is a directory; expected a task YAML") from None
    except OSError as err:
        raise ModelSpecError(f"model {path} cannot be read: {err.strerror}") from None
    except UnicodeDecodeError:
        raise ModelSpecError(f"model {path} is not a text file; expected a task YAML "
                             "(the MJCF goes in its model: key)") from None
    except yaml.YAMLError as err:
        raise ModelSpecError(f"model {path} is not valid YAML: {' '.join(str(err).split())}"
                             ) from None
    if not isinstance(data, dict):
        raise ModelSpecError(f"model {path} holds {type(data).__name__}; expected a mapping "
                             "with name, model, reward and cost")
    return data


def load_model_spec(path: str | Path) -> ModelSpec:
    """Reads and checks a task YAML (no MuJoCo); every problem is one ModelSpecError line."""
    path = Path(path)
    data = _read(path)
    _unknown(str(path), data, TOP_KEYS)
    name = data.get("name")
    if not isinstance(name, str) or not NAME_PATTERN.match(name):
        raise ModelSpecError(f"{path}: name is {name!r}; expected a task id of letters, "
                             "digits and -_.: such as MyRobotReach-v0")
    mjcf = data.get("model")
    if not isinstance(mjcf, str) or not mjcf:
        raise ModelSpecError(f"{path}: model is {mjcf!r}; expected the MJCF file's path "
                             "(relative to this YAML)")
    mjcf_path = (path.parent / mjcf).resolve()
    if not mjcf_path.is_file():
        raise ModelSpecError(f"{path}: model {mjcf} is not a file ({mjcf_path}); expected "
                             "the MJCF file, relative to this YAML")
    values = {k: data.get(k, v) for k, v in DEFAULTS.items()}
    for key in ("episode_steps", "frame_skip"):
        n = _number(f"{path}: {key}", values[key], integer=True)
        if not 1 <= n <= 1_000_000:
            raise ModelSpecError(f"{path}: {key} is {_shown(n)}; expected 1 <= {key} <= "
                                 "1000000")
        values[key] = int(n)
    for key in ("cost_limit", "reset_noise"):
        values[key] = float(_number(f"{path}: {key}", values[key]))
        if values[key] < 0:
            raise ModelSpecError(f"{path}: {key} is {values[key]:g}; expected {key} >= 0")
    observation = data.get("observation")
    if observation is not None:
        observation = _names(f"{path}: observation", observation)
    return ModelSpec(path=path.resolve(), name=name, model=mjcf_path,
                     observation=observation, reward=_terms(path, data, "reward"),
                     cost=_terms(path, data, "cost"), **values)
