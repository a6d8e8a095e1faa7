"""The README's quick tour shows what the code prints now (it cannot go stale unnoticed).

The tour quotes `make demo`, a run over ROS 2. ROS mode and in-process give the same numbers
bit for bit (tests/test_ros_nodes.py), so the demo's settings are read from the Makefile and
trained in-process here; every epoch line the README quotes and its summary line must be
among what that run prints (the wall-clock seconds at the end of an epoch line aside).
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def demo_arguments() -> list[str]:
    """The `espo train ...` arguments of the Makefile's demo target."""
    text = (REPO / "Makefile").read_text()
    match = re.search(r"^demo:.*\n\t\$\(V\)/bin/espo train (.+)$", text, re.M)
    assert match, "no `espo train` line under the Makefile's demo target"
    return shlex.split(match.group(1))


def tour_lines() -> tuple[list[str], str]:
    """The epoch lines and the summary line the README quotes from `make demo`."""
    readme = (REPO / "README.md").read_text()
    epochs = [line for line in readme.splitlines() if line.startswith("epoch ")]
    summary = [line for line in readme.splitlines() if line.startswith("espo: summary:")]
    assert epochs and len(summary) == 1, "the README's tour lost its demo output"
    return epochs, summary[0]


def without_seconds(line: str) -> str:
    return re.sub(r" \| [0-9.]+s$", "", line)


@pytest.mark.slow  # the demo's 30 updates, in-process
def test_readme_tour_matches_what_make_demo_prints(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "espo_ros.cli", "train", *demo_arguments(), "--inprocess",
         "--no-record", "--out", str(tmp_path / "demo")],
        capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    printed = done.stdout.splitlines()
    epochs, summary = tour_lines()
    got = {without_seconds(line) for line in printed if line.startswith("epoch ")}
    stale = [line for line in epochs if without_seconds(line) not in got]
    assert not stale, ("README epoch lines the demo no longer prints (if the code did not "
                       "change: is the float-kernel pin of espo_ros/__init__.py in force on "
                       "this CPU? docs/testing.md, 'Same seed, same run'):\n"
                       + "\n".join(stale))
    ours = [line for line in printed if line.startswith("espo: summary:")]
    assert len(ours) == 1
    # The README's line names the record ("; record runs/...mcap"); --no-record prints none.
    assert summary.split("; record ")[0] == ours[0], (summary, ours[0])
