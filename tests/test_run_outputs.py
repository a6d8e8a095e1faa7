"""Readers of a record take the run's own learner outputs only, whoever wrote the file.

A recorder with the run key puts a forged output on its foreign topic; a record written
without the key (or crafted) may still hold another session's stats or policies on the
run's topics. ``load_run`` (espo report, espo info) and ``run_policies`` (espo eval, the
filmstrip, policy_node) read the run's session from the record's espo_run and skip the rest.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from test_report import T0_NS, make_meta, make_rows

from espo_ros.contract import POLICY_CHECKPOINT_TYPE, UPDATE_STATS_TYPE, foreign_topic
from espo_ros.record.fields import policy_fields, stats_fields
from espo_ros.record.policies import run_policies
from espo_ros.record.qos import qos_profile_yaml
from espo_ros.record.report_data import load_run
from espo_ros.record.writer import RunRecorder
from espo_ros.wire.cdr import CODEC

RUN, OTHER = 0x1234, 0x9999
STATS, POLICY = "/espo/learner/stats", "/espo/learner/policy"


def write_record(path: Path, messages: list[tuple[str, str, dict]],
                 session: int | None = RUN) -> Path:
    meta = make_meta()
    if session is not None:
        meta["session_id"] = f"{session:016x}"
    with RunRecorder(path, metadata={"espo_run": meta}) as rec:
        channels: dict[str, int] = {}
        for i, (topic, type_name, fields) in enumerate(messages):
            if topic not in channels:
                channels[topic] = rec.add_channel(topic, type_name, qos_profile_yaml())
            t = T0_NS + i * 1_000_000
            rec.write(channels[topic], CODEC.encode(type_name, fields), t, t)
    return path


def stats(row: dict, session: int) -> tuple[str, str, dict]:
    return STATS, UPDATE_STATS_TYPE, stats_fields(row, T0_NS, session)


def policy(epoch: int, data: bytes, session: int, topic: str = POLICY) -> tuple[str, str, dict]:
    return topic, POLICY_CHECKPOINT_TYPE, policy_fields(epoch, "x", data, T0_NS, session)


def test_stats_of_another_session_on_the_runs_topic_are_not_the_runs(tmp_path: Path) -> None:
    rows = make_rows(["reward"] * 3)
    forged = dict(rows[0], **{"Metrics/EpRet": 1e6})
    path = write_record(tmp_path / "r.mcap", [stats(rows[0], RUN), stats(forged, OTHER),
                                              stats(rows[1], RUN), stats(rows[2], RUN)])
    got = load_run(path).rows
    assert [r["Metrics/EpRet"] for r in got][1:] == [r["Metrics/EpRet"] for r in rows][1:]
    assert len(got) == 3


def test_a_foreign_stats_topic_is_never_taken_for_the_runs(tmp_path: Path) -> None:
    rows = make_rows(["reward"] * 2)
    path = write_record(tmp_path / "r.mcap", [
        stats(rows[0], RUN), stats(rows[1], RUN),
        (foreign_topic(STATS), UPDATE_STATS_TYPE, stats_fields(rows[0], T0_NS, RUN))])
    assert load_run(path).stats_topic == STATS  # not "2 topics carry UpdateStats"


def test_a_record_with_only_other_sessions_stats_is_refused_in_one_line(tmp_path) -> None:
    path = write_record(tmp_path / "r.mcap", [stats(r, OTHER) for r in make_rows(["cost"] * 2)])
    with pytest.raises(ValueError, match="none of the 2 .* of the run's session "
                                         "0000000000001234") as err:
        load_run(path)
    assert "\n" not in str(err.value)


def test_the_deployed_policy_is_the_runs_last_not_a_later_forged_one(tmp_path: Path) -> None:
    path = write_record(tmp_path / "r.mcap", [
        policy(1, b"one", RUN), policy(2, b"two", RUN), policy(999, b"forged", OTHER),
        policy(998, b"forged", RUN, topic=foreign_topic(POLICY))])
    found = run_policies(path)
    assert found.chosen == (b"two", POLICY, 2)
    assert found.epochs == [1, 2] and found.others == 1
    assert run_policies(path, epoch=999).chosen is None


def test_a_record_with_no_policy_of_its_run_says_so(tmp_path: Path) -> None:
    path = write_record(tmp_path / "r.mcap", [policy(5, b"forged", OTHER)])
    found = run_policies(path)
    assert found.chosen is None
    assert found.missing(-1) == (f"{path} holds no {POLICY_CHECKPOINT_TYPE} message of the "
                                 "run's session 0000000000001234 (1 of other sessions)")


def test_a_record_that_names_no_session_keeps_every_message(tmp_path: Path) -> None:
    """Older records (and tools that write no espo_run session): nothing to tell apart by."""
    path = write_record(tmp_path / "r.mcap", [policy(1, b"a", RUN), policy(2, b"b", OTHER)],
                        session=None)
    assert run_policies(path).chosen == (b"b", POLICY, 2)
