"""How a user gives a run's settings, for the hints in messages: `espo train` takes flags,
learner_node takes ROS parameters; a hint names only what the reader can type."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class SettingHints:
    epochs: Callable[[int], str]
    """How to ask for N updates in all."""
    resume: Callable[[Path], str]
    """How to continue the run in a folder."""


CLI_HINTS = SettingHints(epochs=lambda n: f"--epochs {n}",
                         resume=lambda run: f"--resume {run}")
NODE_HINTS = SettingHints(epochs=lambda n: f"-p epochs:={n}",
                          resume=lambda run: f"-p resume:={run} -p run_dir:={run}")
