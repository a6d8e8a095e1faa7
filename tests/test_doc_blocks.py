"""The console blocks of README.md and docs/ show what the commands print now.

A console block is a fenced block with a ``$ `` command line, or one marked ``console``.
Each is either run here, its commands in a scratch folder, and every line it shows found
among what they print (``...`` stands for lines left out, an epoch line's seconds and the
repository's path aside), or preceded by a ``<!-- not run by the tests: WHY -->`` line that
says why (it needs ros2cli or ros2launch, which are not on PyPI; it quotes one real run's
ids and times; it is a node's log from a test that checks it).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
NOT_RUN = re.compile(r"^<!-- not run by the tests: \S.* -->$")
SECONDS = re.compile(r" \| [0-9.]+s$")
# The blocks run here, by their first line; each runs in under a minute on 2 cores.
RUN = {
    "docs/policy-node.md": ["$ espo train --inprocess --task SafetyHopperVelocity-v1 --epochs 2"],
    "docs/own-robot.md": ["$ mkdir -p /tmp/arm && cp examples/two_link_arm/two_link_arm.xml",
                          "$ PYTHONPATH=examples espo train --inprocess --env-module",
                          "$ espo train --inprocess --env-module two_link_arm.arm_env"],
}
# The README's tour quotes `make demo`: tests/test_readme.py checks it.
CHECKED_ELSEWHERE = {"README.md": ["espo: training espo on SafetyHopperVelocity-v1 over ROS 2"]}


@dataclass
class Block:
    doc: str
    line: int
    fence: str
    """The opening fence line (```console, ```bash, ```)."""
    above: str
    """The line above the fence (where a ``<!-- not run by the tests: WHY -->`` goes)."""
    lines: list[str]

    @property
    def is_console(self) -> bool:
        return self.fence.endswith("console") or any(
            line.startswith("$ ") for line in self.lines)


def blocks(path: Path) -> list[Block]:
    text = path.read_text().splitlines()
    found, i = [], 0
    while i < len(text):
        if text[i].lstrip().startswith("```"):
            end = next(j for j in range(i + 1, len(text)) if text[j].lstrip().startswith("```"))
            found.append(Block(str(path.relative_to(REPO)), i + 1, text[i].strip(),
                               text[i - 1] if i else "", text[i + 1:end]))
            i = end + 1
        else:
            i += 1
    return found


def all_console_blocks() -> list[Block]:
    return [b for path in DOCS for b in blocks(path) if b.is_console]


def listed(block: Block, table: dict[str, list[str]]) -> bool:
    return any(block.lines and block.lines[0].startswith(first)
               for first in table.get(block.doc, []))


def test_every_console_block_is_run_or_says_why_not() -> None:
    unmarked = []
    for block in all_console_blocks():
        if not (listed(block, RUN) or listed(block, CHECKED_ELSEWHERE)
                or NOT_RUN.match(block.above)):
            unmarked.append(f"{block.doc}:{block.line}: {block.lines[0][:80]}")
    assert not unmarked, ("console blocks neither run by tests/test_doc_blocks.py nor "
                          "preceded by '<!-- not run by the tests: WHY -->':\n"
                          + "\n".join(unmarked))


def test_every_block_listed_here_exists() -> None:
    for doc, firsts in RUN.items():
        docs_blocks = [b for b in blocks(REPO / doc) if b.is_console]
        for first in firsts:
            assert any(b.lines[0].startswith(first) for b in docs_blocks), (doc, first)


def commands_and_lines(block: Block) -> list[tuple[str, list[str]]]:
    """(command, the lines the block shows it printing), in order."""
    steps: list[tuple[str, list[str]]] = []
    for line in block.lines:
        if line.startswith("$ "):
            steps.append((line[2:], []))
        elif line.strip() != "..." and steps:
            steps[-1][1].append(line)
    return steps


def scratch(text: str, tmp: Path) -> str:
    """The block's paths in this test's scratch folder: /tmp/X -> TMP/X, the repo's path
    as it is here."""
    return text.replace("/tmp/", f"{tmp}/").replace("/work/main/", f"{REPO}/")


def runnable_blocks() -> list[Block]:
    return [b for b in all_console_blocks() if listed(b, RUN)]


@pytest.mark.parametrize("block", runnable_blocks(), ids=lambda b: f"{b.doc}:{b.line}")
def test_a_console_block_prints_what_it_shows(block: Block, tmp_path: Path) -> None:
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    for command, shown in commands_and_lines(block):
        done = subprocess.run(["bash", "-c", scratch(command, tmp_path)], cwd=REPO, env=env,
                              capture_output=True, text=True, timeout=300)
        printed = {SECONDS.sub("", line) for line in (done.stdout + done.stderr).splitlines()}
        missing = [line for line in shown
                   if SECONDS.sub("", scratch(line, tmp_path)) not in printed]
        assert not missing, (f"{block.doc}:{block.line}: `{command}` no longer prints:\n"
                             + "\n".join(missing) + "\n--- it printed:\n"
                             + done.stdout + done.stderr)
