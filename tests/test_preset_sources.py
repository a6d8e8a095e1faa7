"""`espo presets`: every task's preset exists and names the source of each of its numbers."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from espo_ros.envs.tasks import TASKS
from espo_ros.preset_sources import (
    DEFAULT_SOURCE,
    SOFT_REGION_KEYS,
    line_sources,
    preset_values,
    presets_text,
    relative_to_limit,
)
from espo_ros.presets import preset_path


@pytest.mark.parametrize("task", list(TASKS))
def test_every_task_has_a_preset_that_sets_and_sources_its_soft_region(task: str) -> None:
    path = preset_path(task)
    assert path is not None, f"{task} trains from TrainConfig's defaults: give it a preset"
    text = {line.split(":")[0]: line for line in path.read_text().splitlines()
            if not line.startswith("#") and ":" in line}
    for key in SOFT_REGION_KEYS:
        assert key in text, f"{path.name} does not set {key}"
        assert "#" in text[key], f"{path.name}: {key} has no source comment of its own"


def test_a_line_without_a_comment_takes_the_heading_above_it(tmp_path: Path) -> None:
    preset = tmp_path / "SafetyHopperVelocity-v1.yaml"
    preset.write_text("# the file's header\ngamma: 0.99\n# block heading\nh_plus: 9\n"
                      "h_minus: -9  # its own source # with a hash\n")
    assert line_sources(preset) == {"gamma": "the file's header", "h_plus": "block heading",
                                    "h_minus": "its own source # with a hash"}


def test_settings_outside_the_preset_are_the_defaults() -> None:
    values = {v.key: v for v in preset_values("SafetyPointGoal1-v0")}
    assert values["seed"].source == DEFAULT_SOURCE
    assert values["cost_limit"].value == 15.0 and values["cost_limit"].source != DEFAULT_SOURCE


def test_h_relative_to_the_limit() -> None:
    assert relative_to_limit(9.0, 25.0) == "+0.36 b"
    assert relative_to_limit(-3.0, 15.0) == "-0.20 b"
    assert relative_to_limit(float("-inf"), 40.0) == "-inf"
    assert relative_to_limit(1.0, 0.0) == "n/a"


def test_espo_presets_lists_every_task_and_refuses_an_unknown_one() -> None:
    table = presets_text()
    for task in TASKS:
        assert task in table
    done = subprocess.run([sys.executable, "-m", "espo_ros.cli", "presets", "NoSuchTask-v0"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode != 0
    assert done.stderr.count("\n") == 1 and "unknown task 'NoSuchTask-v0'" in done.stderr


def test_a_reader_that_leaves_the_pipe_early_gets_no_error_line():
    read_end, write_end = os.pipe()
    os.close(read_end)  # `espo presets | head` once head has exited: every write is EPIPE
    try:
        done = subprocess.run([sys.executable, "-m", "espo_ros.cli", "presets"],
                              stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(write_end)
    assert (done.returncode, done.stderr) == (128 + signal.SIGPIPE, "")
