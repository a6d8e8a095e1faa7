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
    results = call_service(set_params, SetParameters.Request(parameters=changes),
                           timeout=120).results
    for result, name in zip(results, ("gamma", "cost_limit"), strict=True):
        assert not result.successful, name
        assert f"training setting {name} cannot be changed" in result.reason, result.reason
        assert "waiting for its sims" in result.reason and f"-p {name}:=VALUE" in result.reason
    got = call_service(get_params, GetParameters.Request(names=["gamma"])).values
    assert got[0].double_value == 0.97  # what it was started with, still
    learner.stop()
    assert "Traceback" not in learner.output, learner.output
    assert not (tmp_path / "run").exists()  # it never found a sim: no run folder
