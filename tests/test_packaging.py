"""The repository is a real ROS 2 workspace: both packages parse and build with colcon."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from catkin_pkg.package import parse_package

REPO = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.slow  # a colcon build of both packages


def test_package_manifests_are_valid_format_3() -> None:
    root = parse_package(REPO / "package.xml")
    assert root.name == "espo_ros" and root.package_format == 3
    assert root.get_build_type() == "ament_python"
    run_deps = {d.name for d in root.exec_depends}
    assert {"rclpy", "espo_msgs", "std_msgs", "rosgraph_msgs", "diagnostic_msgs"} <= run_deps
    msgs = parse_package(REPO / "msg_schemas" / "package.xml")
    assert msgs.name == "espo_msgs" and msgs.get_build_type() == "ament_cmake"
    assert "rosidl_interface_packages" in {g.name for g in msgs.member_of_groups}


def test_colcon_builds_both_packages_into_a_ros_install_layout(tmp_path: Path) -> None:
    venv = Path(sys.prefix)
    env = dict(os.environ, PATH=f"{venv / 'bin'}:{os.environ['PATH']}",
               AMENT_PREFIX_PATH=str(venv), CMAKE_PREFIX_PATH=str(venv),
               COLCON_HOME=str(tmp_path / "home"))
    cmd = [str(venv / "bin" / "colcon"), "--log-base", str(tmp_path / "log"), "build",
           "--base-paths", ".", "msg_schemas", "--build-base", str(tmp_path / "build"),
           "--install-base", str(tmp_path / "install"),
           "--event-handlers", "console_direct-", "status-",
           "--cmake-args", f"-DPython3_EXECUTABLE={sys.executable}", "-DBUILD_TESTING=OFF"]
    done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "2 packages finished" in done.stdout
    install = tmp_path / "install"
    for exe in ("sim_node", "learner_node", "recorder_node"):
        assert (install / "espo_ros" / "lib" / "espo_ros" / exe).exists()
    assert (install / "espo_ros" / "share" / "espo_ros" / "launch" / "train.launch.py").exists()
    assert (install / "espo_ros" / "share" / "ament_index" / "resource_index" / "packages"
            / "espo_ros").exists()
    assert (install / "espo_msgs" / "share" / "espo_msgs" / "msg" / "StepBatch.msg").exists()
