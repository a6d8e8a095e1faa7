"""Any task a sim can serve: a built-in one, a Gymnasium id another module registers
(``env_module``), or your own MuJoCo model (``model``: its task YAML, model_spec.py).

Every check here fails with one line that says what was wrong and what was expected. The
env_module path needs only Gymnasium's conventions plus Safety-Gymnasium's cost convention:
a flat Box observation, a Box action, a registered ``max_episode_steps`` and the per-step
cost (finite, >= 0) in ``info["cost"]``.
"""

from __future__ import annotations

import importlib
import math
import re
from collections.abc import Callable

import gymnasium
import numpy as np

from espo_ros.envs.model_spec import ModelSpecError, load_model_spec
from espo_ros.envs.tasks import TASKS, TaskSpec, gym_spec

DEFAULT_COST_LIMIT = 25.0
"""The default limit of an env_module task (TrainConfig's own default; set cost_limit)."""
MODULE_PATTERN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*\Z")
class TaskError(ValueError):
    """A task that cannot be served, in one line: what was wrong and what was expected."""


OWN_ENV = "your own env: set env_module (a Gymnasium id it registers) or model (a task YAML)"


def task_problem(task: str, env_module: str = "", model: str = "") -> str | None:
    """Why (task, env_module, model) names no servable task, or None. No env is built and
    no module imported: the learner checks its settings with this too."""
    for name, value in (("env_module", env_module), ("model", model)):
        if not isinstance(value, str):
            return f"setting {name}={value!r} is invalid; expected a string"
    if not isinstance(task, str) or not task:
        return f"setting task={task!r} is invalid; expected a task id"
    if env_module and model:
        return (f"env_module {env_module!r} and model {model!r} are both set; expected one "
                "of them (env_module for a registered Gymnasium id, model for a task YAML)")
    if model:
        try:
            name = load_model_spec(model).name
        except ModelSpecError as err:
            return str(err)
        if name in TASKS:
            return (f"the name {name!r} in model {model} is a built-in task's; expected a "
                    "name of your own (the built-in task's preset would apply)")
        if task != name:
            return (f"task {task!r} does not match the name {name!r} in model {model}; "
                    f"expected task {name}")
        return None
    if env_module:
        if not MODULE_PATTERN.match(env_module):
            return (f"env_module {env_module!r} is not a module name; expected a dotted "
                    "Python module name such as my_robot.envs")
        if task in TASKS:
            return (f"task {task} is built in; expected env_module only with your own "
                    "Gymnasium id (leave env_module empty for the built-in tasks)")
        return None
    if task not in TASKS:
        return (f"setting task={task!r} is invalid; expected one of: {', '.join(TASKS)}; "
                f"or {OWN_ENV}")
    return None


def model_task_name(model: object) -> str | None:
    """The task a task YAML names, or None (no model, or one that validation will refuse)."""
    if not isinstance(model, str) or not model:
        return None
    try:
        return load_model_spec(model).name
    except ModelSpecError:
        return None


def default_cost_limit(task: str, env_module: str = "", model: str = "") -> float:
    """The task's default episode cost limit: its TaskSpec's, its YAML's cost_limit, or
    DEFAULT_COST_LIMIT for an env_module task."""
    if model:
        return load_model_spec(model).cost_limit
    if env_module:
        return DEFAULT_COST_LIMIT
    return TASKS[task].default_cost_limit


class CheckedCost(gymnasium.Wrapper):
    """Refuses a step that breaks the cost convention (five values, ``info["cost"]``
    finite and >= 0) with one line naming the task, instead of training on it."""

    def __init__(self, env: gymnasium.Env, task: str):
        super().__init__(env)
        self.task = task

    def step(self, action):
        out = self.env.step(action)
        if len(out) != 5:
            raise TaskError(
                f"{self.task}: step returned {len(out)} values; expected Gymnasium's 5 (obs, "
                "reward, terminated, truncated, info) with the cost in info['cost'] (wrap a "
                "Safety-Gymnasium env in safety_gymnasium.wrappers.SafetyGymnasium2Gymnasium)")
        info = out[4]
        if not isinstance(info, dict) or "cost" not in info:
            keys = sorted(info) if isinstance(info, dict) else type(info).__name__
            raise TaskError(f"{self.task}: step's info has no 'cost' (keys: {keys}); "
                             "expected the per-step cost in info['cost'] (Safety-Gymnasium's "
                             "convention)")
        try:
            cost = float(info["cost"])
        except (TypeError, ValueError):
            cost = math.nan
        if not (math.isfinite(cost) and cost >= 0):
            raise TaskError(f"{self.task}: info['cost'] is {info['cost']!r}; expected a "
                             "finite number >= 0")
        return out


def _import(env_module: str, task: str) -> None:
    before = set(gymnasium.registry)
    try:
        importlib.import_module(env_module)
    except ImportError as err:
        raise TaskError(f"env_module {env_module!r} cannot be imported ({err}); expected a "
                         "module on this Python's path (PYTHONPATH) that registers "
                         f"{task}") from None
    except SystemExit as err:  # sys.exit() in a module would end espo train silently
        raise TaskError(f"env_module {env_module!r} called sys.exit({err.code!r}) while "
                         "importing; expected a module that registers its task and returns"
                         ) from None
    except Exception as err:  # noqa: BLE001 - any failure of the user's module, in one line
        problem = " ".join(str(err).split())
        raise TaskError(f"env_module {env_module!r} failed while importing: "
                         f"{type(err).__name__}: {problem}") from None
    if task not in gymnasium.registry:
        new = sorted(set(gymnasium.registry) - before)
        raise TaskError(f"task {task!r} is not registered after importing {env_module}; "
                         f"expected a gymnasium.register(id={task!r}, ...) in it (it "
                         f"registered: {', '.join(new) or 'nothing new'})")


def _make_registered(task: str) -> gymnasium.Env:
    try:
        return gymnasium.make(task, disable_env_checker=True)
    except Exception as err:  # noqa: BLE001 - the user's constructor, reported in one line
        raise TaskError(f"gymnasium.make({task!r}) failed: {type(err).__name__}: "
                         f"{' '.join(str(err).split())}") from None


def _probe(env: gymnasium.Env, task: str) -> None:
    """The spaces, the time limit and one step's cost, checked on a throwaway env."""
    obs_space, act_space = env.observation_space, env.action_space
    if not isinstance(act_space, gymnasium.spaces.Box) or len(act_space.shape) != 1:
        raise TaskError(f"{task}: the action space is {act_space}; expected a 1-D Box "
                         "(continuous actions)")
    if not isinstance(obs_space, gymnasium.spaces.Box) or len(obs_space.shape) != 1:
        raise TaskError(f"{task}: the observation space is {obs_space}; expected a flat "
                         "(1-D) Box (gymnasium.wrappers.FlattenObservation makes one)")
    if env.spec is None or not env.spec.max_episode_steps:
        raise TaskError(f"{task}: it is registered without max_episode_steps; expected "
                         "gymnasium.register(..., max_episode_steps=N) (the episode length)")
    middle = np.clip(np.zeros(act_space.shape), act_space.low, act_space.high)
    try:
        env.reset(seed=0)
        # The bare env: Gymnasium's own wrappers would fail on a 6-value step unexplained.
        CheckedCost(env.unwrapped, task).step(middle.astype(act_space.dtype))
    except TaskError:
        raise
    except Exception as err:  # noqa: BLE001 - the user's reset or step, in one line
        raise TaskError(f"{task}: a first reset and step failed: {type(err).__name__}: "
                        f"{' '.join(str(err).split())}") from None


def step_seconds(env: gymnasium.Env, task: str) -> float:
    dt = getattr(env.unwrapped, "dt", None)
    if dt is None and env.metadata.get("render_fps"):
        dt = 1.0 / float(env.metadata["render_fps"])
    if not isinstance(dt, (int, float)) or not dt > 0:
        raise TaskError(f"{task}: no step duration; expected env.unwrapped.dt (seconds per "
                         "step) or metadata['render_fps']")
    return float(dt)


def resolve_task(task: str, env_module: str = "", model: str = ""
                 ) -> tuple[TaskSpec, Callable[[], gymnasium.Env]]:
    """(the task's spec, a maker of one env with its time limit); TaskError (a ValueError)
    in one line when it cannot be served."""
    problem = task_problem(task, env_module, model)
    if problem is not None:
        raise TaskError(problem)
    if model:
        spec = load_model_spec(model)
        entry = gymnasium.envs.registration.EnvSpec(
            id=spec.name, entry_point="espo_ros.envs.model_env:ModelEnv",
            kwargs={"spec_path": str(spec.path)}, max_episode_steps=spec.episode_steps)
        first = gymnasium.make(entry, disable_env_checker=True)  # compiles: names checked
        first.close()
        return (TaskSpec(task, str(spec.model), "model", spec.cost_description(),
                         spec.cost_limit),
                lambda: CheckedCost(gymnasium.make(entry, disable_env_checker=True), task))
    if env_module:
        _import(env_module, task)
        probe = _make_registered(task)
        try:
            _probe(probe, task)
            step_seconds(probe, task)
        finally:
            probe.close()
        return (TaskSpec(task, task, "gymnasium", f"info['cost'] of {task} ({env_module})",
                         DEFAULT_COST_LIMIT),
                lambda: CheckedCost(_make_registered(task), task))
    return TASKS[task], lambda: gymnasium.make(gym_spec(task), disable_env_checker=True)
