"""Bad input of every kind gives one line naming what was wrong, a non-zero exit, no traceback
and no new file: random bad settings to `espo train` and random bytes to every file command
(property-based, hypothesis); the nodes' parameters are in tests/test_node_errors.py.

The cases call the CLI's main() in this process (no command spawns anything before its
input is checked, so a process per example would only add start-up time).
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from unittest import mock

import pytest
import yaml
from conftest import REPO
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.writer import Writer

from espo_ros import cli
from espo_ros.config import CONFIG_FIELDS
from espo_ros.config_ranges import RANGES
from espo_ros.envs.tasks import TASKS
from espo_ros.record.reader import RecordError, inspect
from espo_ros.run import inprocess, launcher

FAST = settings(database=None, deadline=None, max_examples=150,
                suppress_health_check=[HealthCheck.too_slow])


@contextlib.contextmanager
def in_empty_dir() -> Iterator[Path]:
    """A fresh, empty working directory for one example (restored and removed after)."""
    old = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="espo-errors-") as d:
        os.chdir(d)
        try:
            yield Path(d)
        finally:
            os.chdir(old)


class StartedTraining(AssertionError):
    """Bad input got past the checks: a run would start (500 updates by default)."""


def _refuse_to_train(*_args, **_kwargs):
    raise StartedTraining("a run started: the input was not refused")


def espo(*args: str, train: bool = False) -> tuple[int, str, str]:
    """cli.main in this process: (exit code, stdout, stderr). A traceback would raise here.

    Unless ``train``, starting a run fails the test at once instead of training for minutes.
    """
    out, err = io.StringIO(), io.StringIO()
    with contextlib.ExitStack() as stack:
        if not train:
            stack.enter_context(mock.patch.object(inprocess, "train_inprocess", _refuse_to_train))
            stack.enter_context(mock.patch.object(launcher, "train_ros", _refuse_to_train))
        stack.enter_context(contextlib.redirect_stdout(out))
        stack.enter_context(contextlib.redirect_stderr(err))
        code = cli.main(list(args))
    return code, out.getvalue(), err.getvalue()


def assert_one_line_error(code: int, out: str, err: str, *names: str) -> None:
    assert code != 0, (out, err)
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("espo: error: "), err
    for name in names:
        assert name in lines[0], (name, err)
    assert "Traceback" not in out + err


# ------------------------------------------------------------------ settings (espo train)
# The meaning of each setting, written out here (not read from config_ranges), so that a
# range missing or wrong there fails these tests.
MUST_BE_FINITE = ["gamma", "gae_lambda", "cost_limit", "zeta_plus", "zeta_minus", "x_r", "x_c",
                  "crpo_distance", "target_kl", "cg_damping", "line_search_decay",
                  "accept_ratio", "critic_lr", "critic_l2", "log_std_init", "obs_clip",
                  "max_grad_norm", "lagrange_init", "lagrange_lr", "ppo_clip", "ppo_lr"]
FLOATS = MUST_BE_FINITE + ["h_plus", "h_minus", "ppo_target_kl"]
# h_plus may be negative too (a soft region below b, only h_minus <= h_plus is required).
NOT_NEGATIVE = [n for n in FLOATS if n not in ("crpo_distance", "h_plus", "h_minus",
                                               "zeta_minus", "log_std_init")]
COUNTS = ["seed", "epochs", "steps_per_epoch", "num_envs", "safety_start_epoch", "cg_iters",
          "line_search_steps", "critic_iters", "critic_batch_size", "ppo_iters",
          "ppo_batch_size", "torch_threads", "checkpoint_every"]
POSITIVE_COUNTS = [n for n in COUNTS if n not in ("seed", "safety_start_epoch")]
BOOLS = ["decay_h_plus", "obs_normalize"]
CHOICES = {"task": list(TASKS), "algo": ["espo", "pcrpo", "crpo", "trpo_lag", "ppo_lag",
                                         "espo_trpo_lag", "espo_crpo"],
           "sample_timing": ["top_up", "next_epoch"], "activation": ["tanh", "relu"]}
BOOL_WORDS = {"true", "false", "yes", "no", "on", "off", "y", "n", "1", "0"}


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _junk(text: str) -> bool:
    """True when ``--set name=text`` can be no number, count or boolean (YAML reads it so)."""
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return True
    if value is None or isinstance(value, (bool, int, float)):
        return False  # YAML 1.1 reads 1_000, 0x1A, 1:20, .inf, ~ and yes as these
    return not (isinstance(value, str)
                and (_is_number(value) or value.strip().lower() in BOOL_WORDS))


def _as_yaml_str(text: str) -> str:
    try:
        return str(yaml.safe_load(text)).strip()
    except yaml.YAMLError:
        return text.strip()


words = st.text(st.characters(codec="utf-8", exclude_categories=("Cs", "Cc")),
                min_size=1, max_size=12).filter(lambda t: t.strip() and _junk(t))
neg = st.floats(max_value=-1e-9, allow_nan=False, allow_infinity=False).map(repr)
huge = st.integers(min_value=2**63, max_value=2**80).map(str)
fraction = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6
                     ).filter(lambda x: not x.is_integer()).map(repr)

bad_settings = st.one_of(
    st.tuples(st.sampled_from(FLOATS), st.sampled_from(["nan", ".nan", "NaN"])),
    st.tuples(st.sampled_from(MUST_BE_FINITE), st.sampled_from(["inf", "-inf", ".inf"])),
    st.tuples(st.sampled_from(NOT_NEGATIVE), neg),
    st.tuples(st.sampled_from(FLOATS + COUNTS), words | st.sampled_from(["true", "[1, 2]"])),
    st.tuples(st.sampled_from(COUNTS), st.integers(max_value=-1).map(str) | huge | fraction),
    st.tuples(st.sampled_from(POSITIVE_COUNTS), st.just("0")),
    st.tuples(st.sampled_from(BOOLS), words | st.integers(min_value=2).map(str)
              | st.just("0.5")),
    st.sampled_from(list(CHOICES)).flatmap(lambda n: st.tuples(
        st.just(n), words.filter(lambda t: _as_yaml_str(t) not in CHOICES[n]))),
    st.tuples(st.just("hidden_sizes"), st.sampled_from(
        ["[]", "[0]", "[-3, 4]", "[2.5]", "[64, 1000000000]", "abc", "[[1]]", "true"])),
    st.tuples(st.sampled_from(["x_r", "x_c"]),
              st.floats(0.0, 1.0).filter(lambda x: abs(x - 0.5) > 1e-6).map(repr)),
    st.tuples(st.sampled_from(["zeta_minus"]), st.sampled_from(["-1", "-1.5", "0.1"])),
    st.tuples(st.from_regex(r"[a-z_]{1,12}", fullmatch=True).filter(
        lambda n: n not in CONFIG_FIELDS or n == "preset"), st.just("1")),
)


def test_every_setting_has_a_checked_range() -> None:
    assert set(RANGES) | {"task", "algo", "preset"} == set(CONFIG_FIELDS)


@FAST
@given(bad_settings)
def test_a_bad_setting_is_one_line_before_any_file(setting: tuple[str, str]) -> None:
    name, value = setting
    with in_empty_dir() as cwd:
        code, out, err = espo("train", "--inprocess", "--set", f"{name}={value}")
        assert_one_line_error(code, out, err, name)
        assert list(cwd.iterdir()) == []


@pytest.mark.parametrize("args, names", [
    (["--sim-nodes", "0"], ["--sim-nodes"]), (["--sim-nodes", "99"], ["--sim-nodes"]),
    (["--step-timeout", "nan"], ["--step-timeout"]), (["--step-timeout", "0"], ["--step-timeout"]),
    (["--step-timeout", "-1"], ["--step-timeout"]), (["--seed", "-1"], ["seed"]),
    (["--num-envs", "100000"], ["num_envs"]), (["--task", "NoSuchTask-v0"], ["task"]),
    (["--task", "SafetyReacher-v4", "--set", "task=SafetyHopperVelocity-v1"], ["task"]),
    # A named option and --set of the same setting: neither silently wins.
    (["--epochs", "3", "--set", "epochs=5"], ["--epochs 3", "epochs=5", "disagree"]),
    (["--seed", "1", "--set", "seed=2"], ["--seed 1", "seed=2"]),
    # The last env's seed, seed + num_envs - 1, must be a seed too (nav tasks failed late).
    (["--task", "SafetyPointGoal1-v0", "--seed", "4294967295", "--num-envs", "4"],
     ["seed=4294967295", "num_envs=4", "seed + num_envs <= 2**32"]),
    (["--algo", "espo", "--set", "algo=pcrpo"], ["--algo espo", "algo=pcrpo"]),
])
def test_bad_train_options_over_ros_fail_before_anything_starts(args, names) -> None:
    with in_empty_dir() as cwd:
        code, out, err = espo("train", *args)
        assert_one_line_error(code, out, err, *names)
        assert list(cwd.iterdir()) == []


@pytest.mark.parametrize("command", [["train", "--inprocess", "--config", "twice.yaml"],
                                     ["train", "--inprocess", "--model", "twice.yaml"],
                                     ["sweep", "--file", "twice.yaml"]])
def test_a_yaml_file_that_gives_a_key_twice_is_refused_naming_it(command) -> None:
    with in_empty_dir() as cwd:
        (cwd / "twice.yaml").write_text("epochs: 3\ngamma: 0.9\nepochs: 5\n")
        code, out, err = espo(*command)
        assert_one_line_error(code, out, err, "'epochs' is given twice (lines 1 and 3)")
        assert [p.name for p in cwd.iterdir()] == ["twice.yaml"]


def test_another_tasks_preset_is_refused_naming_both_tasks() -> None:
    with in_empty_dir() as cwd:
        preset = cwd / "SafetyHopperVelocity-v1.yaml"
        shutil.copy(REPO / "config" / preset.name, preset)
        code, out, err = espo("train", "--inprocess", "--task", "SafetyReacher-v4",
                              "--config", str(preset))
        assert_one_line_error(code, out, err, "SafetyReacher-v4", "SafetyHopperVelocity-v1")
        # a config file that names its task conflicts just the same
        (cwd / "mine.yaml").write_text("task: SafetyWalker2d-v4\nepochs: 3\n")
        code, out, err = espo("train", "--inprocess", "--task", "SafetyReacher-v4",
                              "--config", "mine.yaml")
        assert_one_line_error(code, out, err, "SafetyReacher-v4", "SafetyWalker2d-v4")
        assert sorted(p.name for p in cwd.iterdir()) == [preset.name, "mine.yaml"]


# ------------------------------------------------------------------ file commands
def file_commands(path: str) -> list[list[str]]:
    return [["info", path], ["eval", path, "--episodes", "1"],
            ["replay", path, "--wait", "0", "--rate", "0"],
            ["recover", path, "-o", "recovered.mcap"], ["report", path, "--out", "rep"]]


@FAST
@given(st.binary(max_size=4096), st.integers(0, 4))
def test_random_bytes_to_any_file_command(data: bytes, which: int) -> None:
    with in_empty_dir() as cwd:
        (cwd / "in.mcap").write_bytes(data)
        code, out, err = espo(*file_commands("in.mcap")[which])
        assert_one_line_error(code, out, err, "in.mcap")
        assert [p.name for p in cwd.iterdir()] == ["in.mcap"]


def foreign_mcap(path: Path) -> None:
    """A valid MCAP file that espo did not write: JSON messages, no ROS 2 profile."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="someone else")
        sid = w.register_schema(name="Foo", encoding="jsonschema", data=b"{}")
        cid = w.register_channel(topic="/foo", message_encoding="json", schema_id=sid)
        w.add_message(channel_id=cid, log_time=1, data=b"{}", publish_time=1)
        w.finish()


@pytest.mark.parametrize("which", range(5))
@pytest.mark.parametrize("kind", ["directory", "missing", "foreign"])
def test_file_commands_refuse_a_directory_a_missing_path_and_a_foreign_mcap(kind, which):
    with in_empty_dir() as cwd:
        if kind == "directory":
            (cwd / "in.mcap").mkdir()
        elif kind == "foreign":
            foreign_mcap(cwd / "in.mcap")
        before = sorted(p.name for p in cwd.iterdir())
        code, out, err = espo(*file_commands("in.mcap")[which])
        if (kind, which) == ("foreign", 0):  # info describes any MCAP file: not an error
            assert code == 0 and "Topic: /foo" in out and err == ""
        else:
            assert_one_line_error(code, out, err, "in.mcap")
        assert sorted(p.name for p in cwd.iterdir()) == before


@pytest.fixture(scope="module")
def record(tmp_path_factory) -> Path:
    """A complete record of a one-update in-process run."""
    d = tmp_path_factory.mktemp("record")
    code, _, err = espo("train", "--inprocess", "--epochs", "1", "--steps-per-epoch", "200",
                        "--num-envs", "2", "--set", "critic_iters=1", "--out", str(d / "run"),
                        train=True)
    assert code == 0, err
    (path,) = d.glob("run/*.mcap")  # inside the run folder (a rosbag2 bag)
    return path


def test_recover_never_overwrites_an_existing_file(record: Path) -> None:
    with in_empty_dir() as cwd:
        (cwd / "keep.mcap").write_text("someone's file")
        for target in ("keep.mcap", str(record)):
            code, out, err = espo("recover", str(record), "-o", target)
            assert_one_line_error(code, out, err, target)
        assert (cwd / "keep.mcap").read_text() == "someone's file"
        assert inspect(record).complete


@pytest.mark.slow
@settings(database=None, deadline=None, max_examples=25,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.floats(0.0, 1.0, exclude_max=True), st.sampled_from(["eval", "replay", "recover"]))
def test_a_record_cut_anywhere(record: Path, where: float, command: str) -> None:
    """Cut short: eval and replay refuse it in one line; recover refuses or writes a whole file."""
    data = record.read_bytes()
    with in_empty_dir() as cwd:
        (cwd / "in.mcap").write_bytes(data[:int(where * len(data))])
        args = {"eval": ["eval", "in.mcap", "--episodes", "1"],
                "replay": ["replay", "in.mcap", "--wait", "0", "--rate", "0"],
                "recover": ["recover", "in.mcap", "-o", "recovered.mcap"]}[command]
        code, out, err = espo(*args)
        if command == "recover" and code == 0:
            assert inspect(cwd / "recovered.mcap").complete
            return
        assert_one_line_error(code, out, err, "in.mcap")
        assert [p.name for p in cwd.iterdir()] == ["in.mcap"]


@pytest.mark.slow
@pytest.mark.ros  # replay publishes what it can read
@settings(database=None, deadline=None, max_examples=12,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.floats(0.0, 1.0, exclude_max=True), st.integers(1, 255)),
                min_size=1, max_size=8), st.sampled_from(["eval", "replay"]))
def test_a_damaged_record_is_used_or_refused_never_a_traceback(
        record: Path, flips: list[tuple[float, int]], command: str) -> None:
    data = bytearray(record.read_bytes())
    for where, xor in flips:
        data[int(where * len(data))] ^= xor
    with in_empty_dir() as cwd:
        (cwd / "in.mcap").write_bytes(bytes(data))
        args = (["eval", "in.mcap", "--episodes", "1"] if command == "eval"
                else ["replay", "in.mcap", "--wait", "0", "--rate", "0"])
        code, out, err = espo(*args)
        if code != 0:
            assert_one_line_error(code, out, err)
        assert "Traceback" not in out + err
        assert [p.name for p in cwd.iterdir()] == ["in.mcap"]


@pytest.mark.ros  # replay publishes what it can read
def test_a_damaged_schema_in_the_summary_is_refused_in_one_line(record: Path) -> None:
    """The summary's schemas have no CRC: a flipped byte there reaches the message parser
    (found by the test above: 'Mode' is no valid field name, '!' no float64 default)."""
    data = bytearray(record.read_bytes())
    at = data.rindex(b"string mode")  # the summary's copy; the chunks' copies are compressed
    data[at + len("string ")] ^= 0x20  # 'mode' -> 'Mode'
    with in_empty_dir() as cwd:
        (cwd / "in.mcap").write_bytes(bytes(data))
        code, out, err = espo("replay", "in.mcap", "--wait", "0", "--rate", "0")
        assert_one_line_error(code, out, err, "in.mcap")
        assert "UpdateStats schema the record holds" in err and "damaged" in err
        code, out, err = espo("report", "in.mcap", "--out", "report")
        assert_one_line_error(code, out, err, "in.mcap")
        assert "stats messages do not decode with the schema" in err and "damaged" in err
        assert [p.name for p in cwd.iterdir()] == ["in.mcap"]
        code, out, err = espo("info", "in.mcap")  # what it can read, and why not the rest
        assert code == 0 and "Traceback" not in out + err and "the record is damaged" in out


def test_a_damaged_policy_schema_in_the_summary_is_refused_in_one_line(record: Path,
                                                                      capfd) -> None:
    """'/' ^ 1 is '.': mcap_ros2's rosidl parser prints 'builtin_interfaces.Time' as an
    invalid name to stderr before it raises, which would make two lines. Eval and the policy
    node."""
    from espo_ros.deploy.policy import read_policy  # torch: only when this test runs

    data = bytearray(record.read_bytes())
    schema = data.rindex(b"PolicyCheckpoint")  # the summary's Schema record: name, then text
    at = data.index(b"builtin_interfaces/Time stamp", schema) + len("builtin_interfaces")
    data[at] ^= 1  # '/' -> '.'
    with in_empty_dir() as cwd:
        (cwd / "in.mcap").write_bytes(bytes(data))
        code, out, err = espo("eval", "in.mcap", "--episodes", "1")
        assert_one_line_error(code, out, err, "in.mcap")
        assert "is damaged" in err and "builtin_interfaces.Time" in err, err
        assert [p.name for p in cwd.iterdir()] == ["in.mcap"]
        capfd.readouterr()
        with pytest.raises(RecordError, match="in.mcap is damaged .*builtin_interfaces.Time"):
            read_policy(cwd / "in.mcap")
        assert capfd.readouterr().err == ""
