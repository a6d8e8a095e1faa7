"""learner_node's training settings over `ros2 param set`: refused, with the reason, while
the node waits for its sims (they were answered "successful" and then silently replaced by
the preset) and once it trains. Real DDS: the node, and a parameter client in this test."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import call_service, node_executable

pytestmark = pytest.mark.ros


def test_a_setting_set_while_waiting_for_the_sims_is_refused_saying_why(
        procs, ros_node, tmp_path: Path) -> None:
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParameters

    ns = "/t_params"  # no sim here: the node waits for one
    learner = procs([node_executable("learner_node"), "--ros-args", "-r", f"__ns:={ns}",
                     "-p", f"run_dir:={tmp_path / 'run'}", "-p", "connect_timeout:=120.0",
                     "-p", "gamma:=0.97"])
    set_params = ros_node.create_client(SetParameters, f"{ns}/learner_node/set_parameters")
    get_params = ros_node.create_client(GetParameters, f"{ns}/learner_node/get_parameters")
    changes = [Parameter(name="gamma", value=ParameterValue(
                   type=ParameterType.PARAMETER_DOUBLE, double_value=5.0)),
               Parameter(name="cost_limit", value=ParameterValue(
                   type=ParameterType.PARAMETER_STRING, string_value="abc"))]
    # Asked again if no answer comes: an answer sent before this client's reply reader
    # matched is lost on a loaded machine (CI once), and a refused change repeats safely.
    results = call_service(set_params, SetParameters.Request(parameters=changes),
                           timeout=120, resend_after=5.0).results
    for result, name in zip(results, ("gamma", "cost_limit"), strict=True):
        assert not result.successful, name
        assert f"training setting {name} cannot be changed" in result.reason, result.reason
        assert "waiting for its sims" in result.reason and f"-p {name}:=VALUE" in result.reason
    got = call_service(get_params, GetParameters.Request(names=["gamma"]),
                       resend_after=5.0).values
    assert got[0].double_value == 0.97  # what it was started with, still
    learner.stop()
    assert "Traceback" not in learner.output, learner.output
    assert not (tmp_path / "run").exists()  # it never found a sim: no run folder


def test_a_resume_by_hand_trains_on_with_the_runs_stored_settings(procs, tmp_path) -> None:
    """`ros2 run espo_ros learner_node --ros-args -p resume:=RUN -p run_dir:=RUN -p epochs:=2`
    of a run trained with steps_per_epoch 800 went on with the preset's 16000."""
    import csv
    import json

    ns, run = "/t_resume_hand", tmp_path / "run"

    def learner(*params: str) -> int:
        sim = procs([node_executable("sim_node"), "--ros-args", "-r", f"__ns:={ns}",
                     "-p", "num_envs:=2"])
        node = procs([node_executable("learner_node"), "--ros-args", "-r", f"__ns:={ns}",
                      "-p", f"run_dir:={run}", *params])
        code = node.wait(timeout=300)
        sim.stop()
        assert "Traceback" not in node.output, node.output
        return code, node.output

    code, output = learner("-p", "steps_per_epoch:=800", "-p", "critic_iters:=1",
                           "-p", "epochs:=1", "-p", "checkpoint_every:=1")
    assert code == 0, output
    code, output = learner("-p", f"resume:={run}", "-p", "epochs:=2")
    assert code == 0, output
    assert "resuming with changed settings: epochs 1 -> 2" in output, output
    with open(run / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2
    assert all(int(r["ESPO/SamplesUsed"]) <= 800 * 1.1 for r in rows), rows  # not 16000
    assert json.loads((run / "config.json").read_text())["steps_per_epoch"] == 800
    # Nothing left to do: the hint names the node's parameter, not espo train's --epochs.
    code, output = learner("-p", f"resume:={run}", "-p", "epochs:=2")
    assert code == 2, output
    assert ("learner_node: error: nothing to do: the checkpoint has 2 epochs done and "
            "-p epochs:=2 asks for no more; ask for more (-p epochs:=3 or above)") in output


def test_a_resume_of_no_checkpoint_is_one_line_and_leaves_no_folder(tmp_path) -> None:
    import subprocess

    done = subprocess.run([node_executable("learner_node"), "--ros-args", "-r",
                           "__ns:=/t_resume_none", "-p", f"resume:={tmp_path / 'none'}",
                           "-p", f"run_dir:={tmp_path / 'none'}"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stdout + done.stderr
    errors = [ln for ln in done.stderr.splitlines() if "error" in ln]
    assert len(errors) == 1 and "resume:=" in errors[0] and "no such checkpoint" in errors[0]
    assert not (tmp_path / "none").exists()
