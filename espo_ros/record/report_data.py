"""A run's record as data: its metrics rows, its summary and groups of runs.

ROS-free and without matplotlib (``espo info`` needs only this). The learner's stats topic is
found by its type (``espo_msgs/msg/UpdateStats``), in whatever namespace the learner ran, and
decoded from the CDR bytes with ``mcap_ros2`` using the ``ros2msg`` schema stored in the file.
A row's columns are the message's own ``keys`` in their order, then its typed fields that
``keys`` lacks, then the string metrics (``ESPO/Mode`` from the message, ``ESPO/SampleTiming``
from the ``espo_run`` metadata): no list of metrics is kept here.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader

from espo_ros.contract import (
    DEFAULT_NAMESPACE,
    DIAGNOSTICS,
    LEARNER_STATS,
    MODES,
    RESTART_STATUS,
    RUN_METADATA,
    UPDATE_STATS_TYPE,
    in_namespace,
    is_foreign_topic,
)
from espo_ros.record.bag import record_name
from espo_ros.record.fields import MODE_METRIC, SAMPLE_TIMING_METRIC, STATS_FIELD_METRICS
from espo_ros.record.metadata import of_the_run, run_session
from espo_ros.record.reader import McapInfo, QuietDecoderFactory, inspect

STATS_TYPE = UPDATE_STATS_TYPE
STATS_TOPIC = in_namespace(DEFAULT_NAMESPACE, LEARNER_STATS)
"""Where a learner in the default namespace publishes its stats (found by type, not name)."""
# Formatting hints: values arrive as float64 in UpdateStats.values; these columns are
# written back as the bools and counts the trainer reported (progress.csv: True, 3).
BOOL_KEYS = frozenset({
    "Train/LineSearchAccepted", "ESPO/SoftRegion", "ESPO/Conflict", "ESPO/ToppedUp",
    "ESPO/ConflictAtDecision", "Train/UpdateSkipped"})
INT_KEYS = frozenset({
    "Train/Epoch", "TotalEnvSteps", "Metrics/EpisodesFinished", "Train/ClippedActions",
    "ESPO/SamplesUsed", "ESPO/NextSamples", "ESPO/JcSource", "Train/NonFiniteObs",
    "Train/SkippedUpdates"})
FINAL_FRACTION = 0.1
"""Share of the last updates whose episodes make the "final" EpRet/EpCost."""
EPISODES = "Metrics/EpisodesFinished"

Row = dict[str, Any]


# ---------------------------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------------------------

@dataclass
class RunData:
    """One recorded run: its ``espo_run`` metadata and one metrics row per update."""

    path: Path
    """The .mcap file."""
    meta: dict[str, str]
    """The ``espo_run`` record (empty when the file has none)."""
    rows: list[Row]
    """Per update, metric name -> value (bools, ints, floats; ESPO/Mode a string)."""
    stats_topic: str = field(default="")
    """The UpdateStats topic the rows came from."""

    @property
    def name(self) -> str:
        """The file's stem; for the first file of a run folder (``RUN/RUN_0.mcap``) RUN."""
        return record_name(self.path)

    @property
    def task(self) -> str:
        return self.meta.get("task", "") or "unknown-task"

    @property
    def algo(self) -> str:
        return self.meta.get("algo", "") or "unknown-algo"

    @property
    def seed(self) -> str:
        return self.meta.get("seed", "")

    @property
    def columns(self) -> list[str]:
        """Every metric of the rows, in the order they first appear (progress.csv's header)."""
        return list(dict.fromkeys(key for row in self.rows for key in row))

    @property
    def cost_limit(self) -> float:
        """From the metadata, else the last row's Metrics/CostLimit, else NaN."""
        text = self.meta.get("cost_limit", "")
        if text:
            try:
                return float(text)
            except ValueError:
                pass
        return float(self.rows[-1].get("Metrics/CostLimit", math.nan)) if self.rows else math.nan

    @property
    def label(self) -> str:
        seed = f" s{self.seed}" if self.seed else ""
        return f"{self.task} {self.algo}{seed}"

    def column(self, key: str) -> np.ndarray:
        """One metric over all updates as float64 (NaN where absent)."""
        return np.array([_as_float(r.get(key, math.nan)) for r in self.rows], dtype=np.float64)


def _as_float(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _recover_hint(path: Path) -> str:
    return (f"if the run crashed or is still being written, repair a copy with "
            f"`espo recover {path} -o FIXED.mcap` (espo_ros.record.recover.recover) and load that")


def stats_topic(path: Path, info: McapInfo, topic: str | None = None) -> str:
    """The one topic of ``info`` with UpdateStats messages (``topic`` if given); else raise."""
    found = ", ".join(sorted(info.topics)) or "none"
    if topic is not None:
        got = info.topics.get(topic)
        if got is None or got.type_name != STATS_TYPE or got.message_count == 0:
            raise ValueError(f"{path}: no {STATS_TYPE} messages on {topic} "
                             f"(topics in the file: {found})")
        return topic
    # A recorder writes stats that are not the run's on a foreign topic: never a candidate.
    candidates = [t for t in info.topics_of_type(STATS_TYPE)
                  if info.topics[t].message_count and not is_foreign_topic(t)]
    if not candidates:
        raise ValueError(
            f"{path}: no {STATS_TYPE} messages on any topic (a learner publishes them on "
            f"<namespace>/{LEARNER_STATS}, {STATS_TOPIC} by default; topics in the file: "
            f"{found}); was the learner's stats topic recorded? For a file cut short, "
            + _recover_hint(path))
    if len(candidates) > 1:
        raise ValueError(
            f"{path}: {len(candidates)} topics carry {STATS_TYPE} messages "
            f"({', '.join(candidates)}); a run record holds one learner's stats: "
            "load one of them with load_run(path, topic=...)")
    return candidates[0]


def _check_recording(path: Path, topic: str | None) -> tuple[str, dict[str, str]]:
    """(stats topic, espo_run) of a finished MCAP file; ValueError with the fix otherwise."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such recording")
    info = inspect(path)
    if not info.complete:
        raise ValueError(
            f"{path}: not a finished MCAP recording ({info.error or 'no summary'}); "
            + _recover_hint(path))
    return stats_topic(path, info, topic), dict(info.metadata.get(RUN_METADATA, {}))


def _coerce(key: str, value: float) -> bool | int | float:
    if key in BOOL_KEYS:
        return bool(value)
    if key in INT_KEYS and math.isfinite(value):
        return int(value)
    return float(value)


def row_from_msg(msg: Any, meta: Mapping[str, str]) -> Row:
    """A metrics row from a decoded UpdateStats: ``keys`` in order, then the typed fields
    ``keys`` lacks, then ESPO/Mode and ESPO/SampleTiming (from ``meta``)."""
    row: Row = {key: _coerce(key, float(value)) for key, value in zip(msg.keys, msg.values)}
    for name, metric in STATS_FIELD_METRICS.items():
        if metric not in row:
            row[metric] = _coerce(metric, float(getattr(msg, name)))
    row[MODE_METRIC] = str(msg.mode)
    row[SAMPLE_TIMING_METRIC] = meta.get("sample_timing", "")
    return row


def load_run(path: str | os.PathLike[str], topic: str | None = None) -> RunData:
    """Read one recording's ``espo_run`` metadata and its stats rows (in log-time order).

    Args:
        path: the .mcap file.
        topic: the UpdateStats topic to read; by default the only one the file has.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is unfinished or damaged (repair it with ``espo recover``), has
            no UpdateStats messages, or has several stats topics; the message names the file
            and what is missing.
    """
    path = Path(path)
    topic, meta = _check_recording(path, topic)
    session = run_session(meta)
    rows: list[Row] = []
    others = 0
    # The summary's schemas have no CRC: a damaged one fails in the rosidl parser (quiet
    # here), which is a damaged record, not a crash.
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[QuietDecoderFactory()])
        try:
            for _, _, _, msg in reader.iter_decoded_messages(topics=[topic],
                                                             log_time_order=True):
                if of_the_run(msg, session):
                    rows.append(row_from_msg(msg, meta))
                else:  # another session's (a replay, a rogue) on the run's topic
                    others += 1
        except Exception as exc:  # noqa: BLE001 - any parser or decoder error: damage
            raise ValueError(f"{path}: the {topic} messages do not decode with the schema the "
                             f"record holds ({type(exc).__name__}: {exc}); the record is "
                             "damaged") from None
    if others and not rows:
        raise ValueError(f"{path}: none of the {others} {STATS_TYPE} messages on {topic} is "
                         f"of the run's session {session:016x} (espo_run session_id); the "
                         "record holds no update of its own run")
    return RunData(path=path, meta=meta, rows=rows, stats_topic=topic)


def restarts_of(run: RunData) -> list[str]:
    """Why this record's session began, where `espo train --restarts` started its learner
    again: the messages of the ``<learner>: restart`` statuses on /diagnostics that name the
    run's session (a status naming another is not the run's)."""
    session = run_session(run.meta)
    found: list[str] = []
    if session is None:
        return found
    with run.path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[QuietDecoderFactory()])
        try:
            for _, _, _, msg in reader.iter_decoded_messages(topics=[DIAGNOSTICS],
                                                             log_time_order=True):
                for status in msg.status:
                    values = {kv.key: kv.value for kv in status.values}
                    if (status.name.endswith(RESTART_STATUS)
                            and values.get("session") == f"{session:016x}"):
                        found.append(f"restart {values.get('restart', '?')}: {status.message}")
        except Exception:  # noqa: BLE001 - a damaged diagnostics message tells nothing
            return found
    return found


# ---------------------------------------------------------------------------------------------
# Summary and groups
# ---------------------------------------------------------------------------------------------

def final_updates(n_updates: int, fraction: float = FINAL_FRACTION) -> int:
    """How many of the last updates make a run's final value: 10%, at least 1 (0 of 0)."""
    return max(1, math.ceil(fraction * n_updates)) if n_updates > 0 else 0


def episode_final(values: np.ndarray, episodes: np.ndarray,
                  fraction: float = FINAL_FRACTION) -> float:
    """The mean over the episodes that finished in the last :func:`final_updates` updates.

    ``values[i]`` is update i's mean over the episodes it finished and ``episodes[i]`` their
    number, so the mean weighted by ``episodes`` is the mean over those episodes. An update
    that finished none weighs 0 (the trainer reports the window of older episodes there);
    NaN when no update of the tail finished one. Without episode counts (a record from
    before ``Metrics/EpisodesFinished``) it is the plain mean of the tail's finite values.
    """
    k = final_updates(values.size, fraction)
    if k == 0:
        return math.nan
    v, n = values[-k:], episodes[-k:]
    if not np.isfinite(n).any():
        finite = v[np.isfinite(v)]
        return float(finite.mean()) if finite.size else math.nan
    keep = np.isfinite(v) & np.isfinite(n) & (n > 0)
    if not keep.any():
        return math.nan
    return float(np.sum(v[keep] * n[keep]) / np.sum(n[keep]))


def _mode_counts(run: RunData) -> dict[str, int]:
    counts = dict.fromkeys(MODES, 0)
    for row in run.rows:
        mode = str(row.get(MODE_METRIC, ""))
        counts[mode] = counts.get(mode, 0) + 1
    return counts


def _seed_value(text: str) -> int | str:
    try:
        return int(text)
    except ValueError:
        return text


def summary(run: RunData) -> dict[str, Any]:
    """The run at a glance.

    Keys: run, path, task, algo, seed, transport, epochs_planned, epochs_done (updates
    recorded), total_env_steps (last TotalEnvSteps), samples_used (sum of ESPO/SamplesUsed),
    final_ep_ret, final_ep_cost (mean over the episodes of the last 10% of updates, at least
    one update: :func:`episode_final`), cost_limit,
    cost_ok (final EpCost <= limit), mode_counts (reward/soft/cost/lagrangian, and any other
    mode seen), top_ups, wall_time_s (last Time/Total).
    """
    last = run.rows[-1] if run.rows else {}
    episodes = run.column(EPISODES)
    final_cost = episode_final(run.column("Metrics/EpCost"), episodes)
    limit = run.cost_limit
    planned = run.meta.get("epochs", "")
    return {
        "run": run.name,
        "path": str(run.path),
        "task": run.task,
        "algo": run.algo,
        "seed": _seed_value(run.seed),
        "transport": run.meta.get("transport", ""),
        "epochs_planned": int(planned) if planned.isdigit() else None,
        "epochs_done": len(run.rows),
        "total_env_steps": int(last.get("TotalEnvSteps", 0)),
        "samples_used": int(np.nansum(run.column("ESPO/SamplesUsed"))),
        "final_ep_ret": episode_final(run.column("Metrics/EpRet"), episodes),
        "final_ep_cost": final_cost,
        "cost_limit": limit,
        "cost_ok": bool(final_cost <= limit),  # False for NaN
        "mode_counts": _mode_counts(run),
        "top_ups": sum(1 for r in run.rows if r.get("ESPO/ToppedUp")),
        "wall_time_s": _as_float(last.get("Time/Total", math.nan)),
    }


@dataclass(frozen=True)
class RunGroup:
    """Runs sharing (task, algo): seeds of one experiment."""

    task: str
    algo: str
    runs: tuple[RunData, ...]

    @property
    def seeds(self) -> tuple[str, ...]:
        return tuple(r.seed for r in self.runs)

    @property
    def label(self) -> str:
        if len(self.runs) == 1:
            return self.runs[0].label
        return f"{self.task} {self.algo} ({len(self.runs)} seeds)"


def group_runs(runs: Sequence[RunData]) -> list[RunGroup]:
    """Group runs by (task, algo), in order of first appearance."""
    groups: dict[tuple[str, str], list[RunData]] = {}
    for run in runs:
        groups.setdefault((run.task, run.algo), []).append(run)
    return [RunGroup(task, algo, tuple(members)) for (task, algo), members in groups.items()]
