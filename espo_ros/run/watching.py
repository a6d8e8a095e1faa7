"""The launcher's watch over a run's children: why a run ends, and which ends a restart may
mend (a learner killed by a signal, a sim that died, sims lost to the learner).

Split from launcher.py, which starts and stops the children (docs/ros.md, "`espo train`
(ROS mode)").
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from espo_ros.contract import (
    EXIT_OK,
    EXIT_RECORD_FAILED,
    EXIT_SIGNAL_BASE,
    EXIT_SIM_TIMEOUT,
)
from espo_ros.run.children import Child, Heartbeat, Progress, StopSignals, stop
from espo_ros.run.record_outcome import recording_outcome

POLL_PERIOD = 0.1


class LearnerErrors:
    """The learner's stderr, passed on as it comes, except its one-line errors
    (``learner_node: error: ...``), which `espo train` reports as its own error line."""

    PREFIX = "learner_node: error: "
    RESUME_HINT = "; continue it with "

    def __init__(self, stream) -> None:
        self.lines: list[str] = []
        # Set when the launcher stops the learner to restart it: its stop line's advice to
        # resume by hand would be wrong, the launcher resumes it.
        self.restarting = False
        self.thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self.thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            if line.startswith(self.PREFIX):
                self.lines.append(line[len(self.PREFIX):].rstrip("\n"))
                continue
            if self.restarting and self.RESUME_HINT in line:
                line = line[:line.index(self.RESUME_HINT)] + "\n"
            sys.stderr.write(line)
            sys.stderr.flush()

    def last(self) -> str | None:
        self.thread.join(timeout=5.0)  # the learner has exited: its stderr is at its end
        return self.lines[-1] if self.lines else None


@dataclass
class Outcome:
    """Why the watch loop ended, the messages to print and the exit status."""

    code: int
    messages: list[str] = field(default_factory=list)
    record_broken: bool = False
    lost_sim: int | None = None
    """The index of the sim whose exit ended the watch."""


def watch(learner: Child, sims: list[Child], recorder: Child | None,
          heartbeat: Heartbeat | None, signals: StopSignals, progress: Progress) -> Outcome:
    """Polls every child until the learner ends, a signal arrives or another child fails."""
    while True:
        if signals.first is not None:
            return Outcome(EXIT_SIGNAL_BASE + signals.first)
        if learner.poll() is not None:
            return Outcome(learner.status())
        for sim in sims:
            if sim.poll() is not None:
                when = "during training" if progress.started() else "during start-up"
                return Outcome(EXIT_SIM_TIMEOUT, [
                    f"espo: {sim.name} {sim.ended()} {when}{sim.last_lines()}"],
                    lost_sim=sims.index(sim))
        if recorder is not None:
            if recorder.poll() is not None:
                return Outcome(EXIT_RECORD_FAILED, [
                    f"espo: {recorder.name} {recorder.ended()} while recording"
                    f"{recorder.last_lines()}"], record_broken=True)
            stale = heartbeat.stale_for() if heartbeat is not None else None
            if stale is not None:
                recorder.popen.kill()  # a hung recorder finishes nothing: no stop timeout
                return Outcome(EXIT_RECORD_FAILED, [
                    f"espo: {recorder.name} stopped making progress (no heartbeat for "
                    f"{stale:.0f} s, limit {heartbeat.stall_timeout:g} s) and was killed"
                    f"{recorder.last_lines()}"], record_broken=True)
        time.sleep(POLL_PERIOD)


def restart_reason(outcome: Outcome, learner: Child, signals: StopSignals,
                   errors: LearnerErrors) -> list[str] | None:
    """The lines that say what a restart mends: a sim of this launcher that died, a
    learner killed by a signal this launcher did not send (kill -9, the OOM killer, a
    crash), or a learner that lost its sims (status 3: stopped answering, unreachable).
    None for any other end: a stop asked for, or a status the learner chose (an error)."""
    if signals.first is not None:
        return None
    if outcome.lost_sim is not None:
        return outcome.messages
    if learner.poll() is None:
        return None
    if learner.popen.returncode < 0:
        return [f"espo: {learner.name} {learner.ended()}"]
    if learner.status() == EXIT_SIM_TIMEOUT:
        return [f"espo: {learner.name} lost its sims: {errors.last() or learner.ended()}"]
    return None


def finish_record_part(recorder: Child, path: Path) -> Outcome | None:
    """Ends a record part between two learner sessions: its recorder stops (the file is
    finished) and its outcome line is printed; an Outcome if the part is not whole."""
    late = stop([recorder])
    intact, line = recording_outcome(path)
    if late or recorder.status() != EXIT_OK or not intact:
        return Outcome(EXIT_RECORD_FAILED, [
            f"espo: {recorder.name} {recorder.ended()} finishing {path}"
            f"{recorder.last_lines()}", line], record_broken=True)
    print(line, flush=True)
    return None
