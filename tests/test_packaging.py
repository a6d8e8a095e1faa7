"""The repository is a real ROS 2 workspace: both packages parse and build with colcon.

`make setup` (which `make test` runs first) builds espo_msgs with colcon into the venv's
prefix; the test here builds espo_ros with colcon against that underlay, as a user's
workspace on top of an installed espo_msgs would (a second rosidl build of the messages
cost ~2 minutes of the suite and proved nothing setup had not).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from catkin_pkg.package import parse_package

REPO = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.slow  # a colcon build


def test_package_manifests_are_valid_format_3() -> None:
    root = parse_package(REPO / "package.xml")
    assert root.name == "espo_ros" and root.package_format == 3
    assert root.get_build_type() == "ament_python"
    run_deps = {d.name for d in root.exec_depends}
    assert {"rclpy", "espo_msgs", "std_msgs", "rosgraph_msgs", "diagnostic_msgs"} <= run_deps
    msgs = parse_package(REPO / "msg_schemas" / "package.xml")
    assert msgs.name == "espo_msgs" and msgs.get_build_type() == "ament_cmake"
    assert "rosidl_interface_packages" in {g.name for g in msgs.member_of_groups}


def test_colcon_builds_espo_ros_on_the_installed_messages(tmp_path: Path) -> None:
    venv = Path(sys.prefix)
    env = dict(os.environ, PATH=f"{venv / 'bin'}:{os.environ['PATH']}",
               AMENT_PREFIX_PATH=str(venv), CMAKE_PREFIX_PATH=str(venv),
               COLCON_HOME=str(tmp_path / "home"))
    # Both packages are found in the workspace; espo_msgs comes from the underlay (the
    # venv, where setup's colcon build installed it).
    listed = subprocess.run([str(venv / "bin" / "colcon"), "list", "--names-only",
                             "--base-paths", ".", "msg_schemas"], cwd=REPO, env=env,
                            capture_output=True, text=True, timeout=120)
    assert sorted(listed.stdout.split()) == ["espo_msgs", "espo_ros"], listed.stderr
    cmd = [str(venv / "bin" / "colcon"), "--log-base", str(tmp_path / "log"), "build",
           "--base-paths", ".", "msg_schemas", "--packages-select", "espo_ros",
           "--build-base", str(tmp_path / "build"), "--install-base", str(tmp_path / "install"),
           "--event-handlers", "console_direct-", "status-"]
    done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "1 package finished" in done.stdout
    install = tmp_path / "install"
    for exe in ("sim_node", "learner_node", "recorder_node", "policy_node"):
        assert (install / "espo_ros" / "lib" / "espo_ros" / exe).exists()
    assert (install / "espo_ros" / "share" / "espo_ros" / "launch" / "train.launch.py").exists()
    assert (install / "espo_ros" / "share" / "ament_index" / "resource_index" / "packages"
            / "espo_ros").exists()
    # setup's colcon build of the messages: an ament package in the venv's prefix
    assert (venv / "share" / "espo_msgs" / "msg" / "StepBatch.msg").exists()
    assert (venv / "share" / "ament_index" / "resource_index" / "rosidl_interfaces"
            / "espo_msgs").exists()
