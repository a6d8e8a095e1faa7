"""A finished campaign run's updates, kept in git when its MCAP records are not.

A Hopper run's records are 80-130 MB, so a campaign's ``runs/`` folder stays out of git, and a
fresh machine starts without it. The report reads only a run's metadata and its UpdateStats
rows, so the benchmark writes those to ``OUT/digests/NAME.json`` whenever it loads a finished
run from its records; the digest is committed with the report. A finished run whose records
are gone is then neither trained again nor left out of the report: it is read from its digest,
and the report says which runs were.

The rows are the records' own (``load_run_parts``: every part of a resumed run) and come back
equal, types included: bools and ints as JSON's, floats as JSON numbers, and a non-finite
float as the string "nan", "inf" or "-inf" (JSON has no NaN), which no string metric can be
mistaken for since only ``STRING_METRICS`` hold strings. ``records`` names each source file
with its size and SHA-256, so a copy of the records can be checked against the digest.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

from espo_ros.record.bag import bag_file_name
from espo_ros.record.fields import MODE_METRIC, SAMPLE_TIMING_METRIC
from espo_ros.record.report_data import RunData

FORMAT = "espo_ros campaign run digest 1"
FOLDER = "digests"
STRING_METRICS = frozenset({MODE_METRIC, SAMPLE_TIMING_METRIC})
_NON_FINITE = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}


def digest_path(out: Path, name: str) -> Path:
    return out / FOLDER / f"{name}.json"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _encode(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


def _decode(key: str, value: Any, where: str) -> Any:
    if key in STRING_METRICS or not isinstance(value, str):
        return value
    if value not in _NON_FINITE:
        raise ValueError(f"{where}: {key} is {value!r}; a number, or one of "
                         f"{', '.join(_NON_FINITE)}, was expected")
    return _NON_FINITE[value]


def write_digest(out: Path, run: RunData, records: list[Path], config: dict[str, Any]) -> Path:
    """OUT/digests/NAME.json for a finished run read from ``records`` (its folder's parts);
    ``config`` is the run folder's config.json (the settings a campaign checks on reuse).
    Rewritten only when its content changes, so a rebuilt report leaves git clean."""
    path = digest_path(out, run.name)
    data = {"format": FORMAT, "run": run.name, "stats_topic": run.stats_topic,
            "meta": run.meta, "config": config,
            "records": [{"file": p.name, "bytes": p.stat().st_size, "sha256": _sha256(p)}
                        for p in records],
            "rows": [{k: _encode(v) for k, v in row.items()} for row in run.rows]}
    text = json.dumps(data, indent=1, allow_nan=False) + "\n"
    if not path.exists() or path.read_text() != text:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return path


def read_digest(path: Path) -> tuple[RunData, dict[str, Any]]:
    """(the run as its records would load it, the run's config.json); ValueError saying what
    is wrong with a digest that is not one."""
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a readable run digest ({e})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{path}: not a run digest (format {FORMAT!r} expected)")
    if data.get("run") != path.stem or not isinstance(data.get("rows"), list) \
            or not data["rows"]:
        raise ValueError(f"{path}: a digest of run {path.stem} with its update rows expected, "
                         f"got run {data.get('run')!r}")
    rows = [{k: _decode(k, v, f"{path} row {i}") for k, v in row.items()}
            for i, row in enumerate(data["rows"])]
    # Where its first record was, so that the run's name is the folder's, as when loaded.
    folder = path.parent.parent / "runs" / path.stem
    first = folder / bag_file_name(folder, 0)
    run = RunData(path=first, meta={str(k): str(v) for k, v in data["meta"].items()},
                  rows=rows, stats_topic=str(data.get("stats_topic", "")))
    return run, dict(data.get("config") or {})
