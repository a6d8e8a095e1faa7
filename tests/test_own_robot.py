"""Your own robot as a sim: a task YAML over an MJCF model, or a Gymnasium id an env_module
registers; checked values, one-line errors, and training over ROS equal to in-process."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium
import mujoco
import numpy as np
import pytest
from conftest import node_executable

from espo_ros.envs.custom import TaskError
from espo_ros.envs.model_env import ModelEnv
from espo_ros.envs.model_spec import ModelSpecError
from espo_ros.envs.vector_env import SafeVectorEnv

REPO = Path(__file__).resolve().parent.parent
ARM = REPO / "examples" / "two_link_arm"
REACH = ARM / "reach.yaml"
GOOD = REACH.read_text()


def write_spec(tmp_path: Path, text: str, name: str = "task.yaml") -> Path:
    (tmp_path / "two_link_arm.xml").write_text((ARM / "two_link_arm.xml").read_text())
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


# ---------------------------------------------------------------- the task YAML
BAD_SPECS = [
    (GOOD + "colour: red\n", "unknown key 'colour'"),
    (GOOD.replace("episode_steps: 200", "episode_steps: many"), "episode_steps is 'many'"),
    (GOOD.replace("episode_steps: 200", "episode_steps: 2.5"), "expected an integer"),
    (GOOD.replace("episode_steps: 200", "episode_steps: " + "9" * 400),
     "episode_steps is 99999999999999999999... (400 characters); expected 1 <= episode_steps"),
    (GOOD.replace("cost_limit: 10", "cost_limit: " + "9" * 400),
     "cost_limit is 99999999999999999999... (400 characters); expected a finite number"),
    (GOOD.replace("cost_limit: 10", "cost_limit: -1"), "cost_limit >= 0"),
    (GOOD.replace("reduce: norm, weight: -1", "reduce: mean"), "reduce 'mean' is unknown"),
    (GOOD.replace("above: 1.0}", "above: 1.0, limit: 2}"), "unknown key 'limit'"),
    (GOOD.replace("reduce: max_abs, above: 1.0", "reduce: max_abs, weight: -2"),
     "expected a cost weight >= 0"),
    (GOOD.replace("reduce: max_abs, above: 1.0", "reduce: value"), "may be negative"),
    (GOOD.replace("model: two_link_arm.xml", "model: nowhere.xml"), "nowhere.xml is not a file"),
    (GOOD.replace("name: TwoLinkArmReach-v0", "name: SafetyReacher-v4"), "built-in task"),
    (GOOD.replace("name: TwoLinkArmReach-v0", "name: two words"), "expected a task id"),
    ("\n".join(line for line in GOOD.splitlines()
               if not line.startswith(("cost", "  - {sensor: ["))), "cost is missing"),
    ("- just a list\n", "expected a mapping"),
    (GOOD + "reward: [oops\n", "not valid YAML"),
]


@pytest.mark.parametrize(("text", "expected"), BAD_SPECS)
def test_a_bad_task_yaml_is_one_line_naming_it(tmp_path: Path, text: str, expected: str):
    path = write_spec(tmp_path, text)
    with pytest.raises(ValueError) as err:
        SafeVectorEnv("TwoLinkArmReach-v0", 1, model=str(path))
    message = str(err.value)
    assert expected in message and "\n" not in message, message


@pytest.mark.parametrize(("old", "new", "expected"), [
    ("sensor: tip_to_target, reduce: norm", "sensor: tip_to_goal, reduce: norm",
     "no sensor named 'tip_to_goal'"),
    ("[shoulder_speed, elbow_speed]", "[shoulder_speed, knee_speed]",
     "no sensor named 'knee_speed'"),
    ("observation: [shoulder_angle,", "observation: [shoulder_angel,",
     "no sensor named 'shoulder_angel'"),
    ("reduce: norm, weight: -1", "weight: -1", "has 3 values; reduce 'value' needs exactly 1"),
])
def test_names_the_model_lacks_are_refused_naming_its_sensors(tmp_path: Path, old: str,
                                                               new: str, expected: str):
    path = write_spec(tmp_path, GOOD.replace(old, new))
    with pytest.raises(ModelSpecError) as err:
        ModelEnv(str(path))
    assert expected in str(err.value), err.value
    if "no sensor" in expected:
        assert "elbow_speed" in str(err.value)  # the sensors it has are listed


def test_an_actuator_without_ctrlrange_and_broken_xml_are_refused(tmp_path: Path):
    path = write_spec(tmp_path, GOOD)
    xml = tmp_path / "two_link_arm.xml"
    xml.write_text(xml.read_text().replace(' ctrlrange="-1 1"/>\n    <motor name="elbow',
                                           '/>\n    <motor name="elbow'))
    with pytest.raises(ModelSpecError, match="actuator shoulder_motor has no ctrlrange"):
        ModelEnv(str(path))
    xml.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(ModelSpecError, match="does not load"):
        ModelEnv(str(path))


# ---------------------------------------------------------------- values
def tip(q1: float, q2: float) -> np.ndarray:
    """The fingertip of two 0.1 m links (the MJCF's), from the joint angles by hand."""
    return 0.1 * np.array([np.cos(q1) + np.cos(q1 + q2), np.sin(q1) + np.sin(q1 + q2)])


@pytest.mark.parametrize(("qpos", "qvel", "cost"), [
    ((0.0, 0.0), (0.0, 0.0), 0.0),
    ((0.7, -1.2), (0.99, -0.5), 0.0),
    ((0.7, -1.2), (0.2, -1.01), 1.0),
    ((-2.0, 2.5), (1.01, 0.0), 1.0),
])
def test_reward_and_cost_are_the_sensors_of_hand_set_states(qpos, qvel, cost):
    env = ModelEnv(str(REACH))
    env.set_state(np.array(qpos), np.array(qvel))
    target = np.array([0.05, 0.15])  # the MJCF's target site
    assert env.reward() == pytest.approx(-np.linalg.norm(tip(*qpos) - target), abs=1e-9)
    assert env.cost() == cost
    # ... and what MuJoCo itself reports for that state, read through its own API.
    data = mujoco.MjData(env.model)
    data.qpos[:], data.qvel[:] = qpos, qvel
    mujoco.mj_forward(env.model, data)
    np.testing.assert_allclose(env.observation(), np.concatenate(
        [data.qpos, data.qvel, data.site("fingertip").xpos - data.site("target").xpos]))


def test_the_yaml_task_and_the_hand_written_env_module_are_the_same_task(monkeypatch):
    """reach.yaml (sensors) and arm_env.py (site positions and qvel by hand) step alike."""
    monkeypatch.syspath_prepend(str(REPO / "examples"))
    by_yaml = SafeVectorEnv("TwoLinkArmReach-v0", 2, model=str(REACH))
    by_module = SafeVectorEnv("TwoLinkArmReachPy-v0", 2, env_module="two_link_arm.arm_env")
    assert (by_yaml.obs_dim, by_yaml.act_dim, by_yaml.dt, by_yaml.max_episode_steps) == (
        by_module.obs_dim, by_module.act_dim, by_module.dt, by_module.max_episode_steps)
    np.testing.assert_array_equal(by_yaml.reset(3), by_module.reset(3))
    rng = np.random.default_rng(0)
    costs = 0.0
    for _ in range(250):  # past one 200-step episode: the time limit and autoreset too
        actions = rng.uniform(-1.5, 1.5, (2, 2))
        a, b = by_yaml.step(actions), by_module.step(actions)
        for x, y in zip(a[:5], b[:5]):
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)
        costs += a.costs.sum()
    assert 0 < costs < 500  # both kinds of step happened
    assert by_yaml.spec.default_cost_limit == 10.0 and by_yaml.spec.cost_description == \
        "[max_abs(shoulder_speed+elbow_speed) > 1]"


# ---------------------------------------------------------------- env_module errors
HEADER = "import gymnasium, numpy as np\nfrom gymnasium import spaces\n"
ENV = """
class E(gymnasium.Env):
    def __init__(self):
        self.observation_space = {obs}
        self.action_space = {act}
        self.dt = 0.05
    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.x = np.zeros(2)
        return self.x.copy(), {{}}
    def step(self, a):
        self.x = np.clip(self.x + 0.05 * np.asarray(a, float), -1, 1)
        return {ret}
gymnasium.register(id="{id}", entry_point=__name__ + ":E", {reg})
"""
BOX = "spaces.Box(-1.0, 1.0, (2,))"
FINE = dict(obs=BOX, act=BOX, reg="max_episode_steps=50",
            ret="self.x.copy(), -float(np.abs(self.x - 0.5).sum()), False, False, "
                "{'cost': float(abs(self.x[0]) > 0.8)}")
ENV_ERRORS = [
    ({"ret": "self.x.copy(), 0.0, False, False, {}"}, "info has no 'cost'"),
    ({"ret": "self.x.copy(), 0.0, 1.0, False, False, {}"}, "step returned 6 values"),
    ({"ret": "self.x.copy(), 0.0, False, False, {'cost': -1.0}"}, "expected a finite number >= 0"),
    ({"act": "spaces.Discrete(3)"}, "expected a 1-D Box"),
    ({"obs": "spaces.Dict({'a': " + BOX + "})"}, "expected a flat (1-D) Box"),
    ({"reg": ""}, "registered without max_episode_steps"),
    ({"ret": "1 / 0"}, "a first reset and step failed: ZeroDivisionError"),
]


def env_module(tmp_path: Path, monkeypatch, name: str, env_id: str, **changes: str) -> str:
    (tmp_path / f"{name}.py").write_text(HEADER + ENV.format(**{**FINE, **changes, "id": env_id}))
    monkeypatch.syspath_prepend(str(tmp_path))
    return name


@pytest.mark.parametrize(("k", "case"), list(enumerate(ENV_ERRORS)))
def test_an_env_module_env_that_breaks_a_convention_is_one_line(tmp_path, monkeypatch, k, case):
    changes, expected = case
    module = env_module(tmp_path, monkeypatch, f"own_bad{k}", f"OwnBad{k}-v0", **changes)
    with pytest.raises(TaskError) as err:
        SafeVectorEnv(f"OwnBad{k}-v0", 1, env_module=module)
    assert expected in str(err.value) and "\n" not in str(err.value), err.value


def test_env_module_import_and_registration_errors_name_what_is_missing(tmp_path, monkeypatch):
    with pytest.raises(TaskError, match="'no_such_module' cannot be imported"):
        SafeVectorEnv("Mine-v0", 1, env_module="no_such_module")
    (tmp_path / "own_raises.py").write_text("raise RuntimeError('no robot\\nattached')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(TaskError, match="failed while importing: RuntimeError: no robot attached"):
        SafeVectorEnv("Mine-v0", 1, env_module="own_raises")
    (tmp_path / "own_exits.py").write_text("import sys\nsys.exit(0)\n")
    with pytest.raises(TaskError, match=r"'own_exits' called sys.exit\(0\) while importing"):
        SafeVectorEnv("Mine-v0", 1, env_module="own_exits")
    module = env_module(tmp_path, monkeypatch, "own_other", "OwnOther-v0")
    with pytest.raises(TaskError, match="'Mine-v0' is not registered after importing own_other; "
                                        r".*\(it registered: OwnOther-v0\)"):
        SafeVectorEnv("Mine-v0", 1, env_module=module)


def espo_cli(*args: str, cwd: Path, pythonpath: str = "") -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (pythonpath, str(REPO)) if p))
    return subprocess.run([sys.executable, "-m", "espo_ros.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize(("args", "expected"), [
    (["--env-module", "no_such_module", "--task", "Mine-v0"], "cannot be imported"),
    (["--model", "missing.yaml"], "does not exist; expected a task YAML"),
    (["--model", str(REACH), "--task", "Other-v0"], "does not match the name"),
    (["--task", "Mine-v0"], "or your own env: set env_module"),
    (["--env-module", "x", "--model", str(REACH)], "are both set"),
])
def test_espo_train_refuses_a_bad_own_env_in_one_line(tmp_path: Path, args, expected):
    for mode in (["--inprocess"], []):
        done = espo_cli("train", *mode, *args, "--epochs", "1", cwd=tmp_path)
        assert done.returncode == 2, done
        assert done.stderr.count("\n") == 1 and expected in done.stderr, done.stderr
        assert not list(tmp_path.iterdir())  # no run folder, no record


def test_a_non_mujoco_env_module_env_trains_and_checkpoints_in_process(tmp_path, monkeypatch):
    (tmp_path / "mods").mkdir()
    module = env_module(tmp_path / "mods", monkeypatch, "own_point", "OwnPoint-v0")
    done = espo_cli("train", "--inprocess", "--env-module", module, "--task", "OwnPoint-v0",
                    "--epochs", "2", "--steps-per-epoch", "200", "--num-envs", "2",
                    "--set", "checkpoint_every=1", "--out", "run", cwd=tmp_path,
                    pythonpath=str(tmp_path / "mods"))
    assert done.returncode == 0, done.stdout + done.stderr
    assert "training espo on OwnPoint-v0 in-process" in done.stdout
    assert len(progress_rows(tmp_path / "run" / "progress.csv")) == 2


@pytest.mark.parametrize(("ret", "said"), [
    ("self.x.copy(), float('nan') if self.n > 150 else 0.0, False, False, {'cost': 0.0}",
     "non-finite rewards (NaN or inf)"),
    ("self.x.copy() + (np.inf if self.n > 150 else 0.0), 0.0, False, False, {'cost': 0.0}",
     "non-finite observations (NaN or inf)"),
], ids=["reward", "observation"])
def test_an_env_that_turns_non_finite_mid_run_stops_it_in_one_line_keeping_the_record(
        tmp_path, monkeypatch, ret, said):
    """Over ROS the learner refuses such an answer; in-process the run stopped at exit 0
    with EpRet nan. The step counter makes the first update good and the second bad."""
    (tmp_path / "mods").mkdir()
    counted = f"setattr(self, 'n', getattr(self, 'n', 0) + 1) or ({ret})"
    module = env_module(tmp_path / "mods", monkeypatch, "own_nan", "OwnNan-v0", ret=counted)
    done = espo_cli("train", "--inprocess", "--env-module", module, "--task", "OwnNan-v0",
                    "--epochs", "3", "--steps-per-epoch", "200", "--num-envs", "2",
                    "--out", "run", cwd=tmp_path, pythonpath=str(tmp_path / "mods"))
    assert done.returncode == 2, done.stdout + done.stderr
    *before, error = done.stderr.splitlines()  # before it: where the checkpoint is
    assert error.startswith("espo: error: OwnNan-v0: env 0, 1 gave ") and said in error, error
    assert not any("Traceback" in line or "error" in line for line in before), before
    good = len(progress_rows(tmp_path / "run" / "progress.csv"))  # ESPO's 120-sample ones
    assert good == 2
    info = espo_cli("info", "run", cwd=tmp_path)  # the record is finished, not cut off
    assert info.returncode == 0 and f"Updates:           {good} of 3" in info.stdout, info.stdout


# ---------------------------------------------------------------- over ROS
def progress_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if not k.startswith("Time/")}
                for row in csv.DictReader(f)]


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("own", [["--model", str(REACH)],
                                 ["--env-module", "two_link_arm.arm_env",
                                  "--task", "TwoLinkArmReachPy-v0", "--set", "cost_limit=10"]],
                         ids=["model", "env_module"])
def test_espo_train_over_ros_gives_the_inprocess_metrics(tmp_path: Path, own: list[str]):
    """A real sim_node process serving your own env, learner and recorder over DDS; then the
    same run in-process: the same metrics, and `espo eval` rebuilds the env from the record."""
    common = [*own, "--epochs", "2", "--steps-per-epoch", "500", "--num-envs", "2",
              "--set", "critic_iters=1"]
    examples = str(REPO / "examples")
    ros = espo_cli("train", *common, "--out", "ros", cwd=tmp_path, pythonpath=examples)
    assert ros.returncode == 0, ros.stdout + ros.stderr
    assert "over ROS 2" in ros.stdout and "nothing lost" in ros.stdout, ros.stdout
    local = espo_cli("train", "--inprocess", *common, "--out", "local", cwd=tmp_path,
                     pythonpath=examples)
    assert local.returncode == 0, local.stdout + local.stderr
    rows = progress_rows(tmp_path / "ros" / "progress.csv")
    assert len(rows) == 2 and rows == progress_rows(tmp_path / "local" / "progress.csv")
    assert float(rows[-1]["Metrics/EpCost"]) > 0  # a 200-step episode ended in update 2
    (record,) = (tmp_path / "ros").glob("*.mcap")
    ev = espo_cli("eval", str(record), "--episodes", "1", cwd=tmp_path, pythonpath=examples)
    assert ev.returncode == 0 and "EpLen 200" in ev.stdout, ev.stdout + ev.stderr
    assert "the limit 10" in ev.stdout


def test_gymnasium_registry_is_untouched_by_building_a_yaml_task():
    before = set(gymnasium.registry)
    SafeVectorEnv("TwoLinkArmReach-v0", 1, model=str(REACH)).close()
    assert set(gymnasium.registry) == before


@pytest.mark.parametrize("layer", ["overrides", "config_file"])
def test_a_relative_model_setting_is_kept_absolute(tmp_path, monkeypatch, layer):
    """`--set model=`, a config file's `model:` and the learner's `-p model:=` name the YAML
    relative to where they run; the run's config keeps it absolute, so `espo eval` and
    `--resume` rebuild the env from any directory."""
    from espo_ros.config import build_config

    monkeypatch.chdir(REPO)
    relative = "examples/two_link_arm/reach.yaml"
    if layer == "overrides":
        cfg = build_config(overrides={"model": relative})
    else:
        (tmp_path / "train.yaml").write_text(f"model: {relative}\nepochs: 2\n")
        cfg = build_config(config_file=tmp_path / "train.yaml")
    assert cfg.model == str(ARM / "reach.yaml")
    monkeypatch.chdir(tmp_path)
    stored = {k: v for k, v in cfg.to_dict().items() if k != "preset"}  # as stored_config
    assert build_config(overrides=stored).model == cfg.model


@pytest.mark.ros
@pytest.mark.parametrize("params, expected", [
    # A model names its task: the learner's early check takes it, then waits for sims.
    (["-p", f"model:={REACH}"], (3, "no EnvSpec")),
    # An env_module's id comes from the sims: no early refusal of the default task.
    (["-p", "env_module:=two_link_arm.arm_env"], (3, "no EnvSpec")),
    # A real conflict is still refused before any wait.
    (["-p", "task:=SafetyHopperVelocity-v1", "-p", f"model:={REACH}"], (2, "does not match")),
])
def test_the_learner_takes_an_own_task_without_task_given(tmp_path, params, expected):
    done = subprocess.run([node_executable("learner_node"), "--ros-args", "-r",
                           "__ns:=/t_owntask", "-p", "connect_timeout:=1.0",
                           "-p", f"run_dir:={tmp_path / 'run'}", *params],
                          capture_output=True, text=True, timeout=120)
    code, text = expected
    assert done.returncode == code, done.stdout + done.stderr
    assert text in done.stdout + done.stderr


def test_resume_refuses_another_own_env_but_takes_a_checkpoint_from_before_them():
    from espo_ros.algo.state import check_resumable
    from espo_ros.config import ConfigError

    base = {"task": "TwoLinkArmReach-v0", "algo": "espo", "model": "/a/reach.yaml",
            "env_module": ""}
    with pytest.raises(ConfigError, match="model '/a/reach.yaml' in the checkpoint"):
        check_resumable(base, {**base, "model": "/b/reach.yaml"})
    with pytest.raises(ConfigError, match="env_module '' in the checkpoint"):
        check_resumable(base, {**base, "env_module": "mine.envs"})
    older = {"task": "SafetyHopperVelocity-v1", "algo": "espo"}  # no env_module/model keys
    check_resumable(older, {**older, "env_module": "", "model": ""})
