"""A finished run's digest: its update rows, config and records' hashes, kept in git.

A run's records (80-130 MB for a Hopper run) stay out of git, so a campaign's report reads,
for every finished run, what it needs of them (the ``espo_run`` metadata and the UpdateStats
rows) from ``OUT/digests/NAME.json``, written whenever the run is read from its records and
committed with the report. A machine without the records then still reports the run.

The rows come back equal, types included: bools and ints as JSON's, floats as JSON numbers,
and a non-finite float as the string "nan", "inf" or "-inf" (JSON has no NaN), which no
string metric can be mistaken for since only :data:`STRING_METRICS` hold strings; the
config's non-finite values (SafetyReacher-v4's h- = -inf) are written the same way.
``records`` names each source file with its size and SHA-256, so a copy of the records can
be checked against the digest. The format string is the one the first campaigns' digests
carry (written before espo sweep), so every committed digest loads.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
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
    """Where campaign folder OUT keeps run NAME's digest."""
    return Path(out) / FOLDER / f"{name}.json"


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _encode(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


def _encode_config(value: Any) -> Any:
    """config.json's values with non-finite floats as strings (Reacher's h- is -inf)."""
    if isinstance(value, dict):
        return {k: _encode_config(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_encode_config(v) for v in value]
    return _encode(value)


def _decode_config(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _decode_config(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode_config(v) for v in value]
    return _NON_FINITE.get(value, value) if isinstance(value, str) else value


def _decode(key: str, value: Any, where: str) -> Any:
    if key in STRING_METRICS or not isinstance(value, str):
        return value
    if value not in _NON_FINITE:
        raise ValueError(f"{where}: {key} is {value!r}; a number, or one of "
                         f"{', '.join(_NON_FINITE)}, was expected")
    return _NON_FINITE[value]


def write_if_changed(path: Path, data: bytes) -> bool:
    """Writes ``data`` unless the file holds it already (a rebuilt report leaves git clean);
    whether it wrote."""
    if path.exists() and path.read_bytes() == data:
        return False
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return True


def record_entries(records: Sequence[Path]) -> list[dict[str, Any]]:
    """Each record's name, size and SHA-256."""
    return [{"file": r.name, "bytes": r.stat().st_size, "sha256": sha256(r)} for r in records]


def digest_bytes(run: RunData, records: Sequence[Path], config: dict[str, Any]) -> bytes:
    """The digest file of ``run`` (read from ``records``; ``config``: its config.json)."""
    data: dict[str, Any] = {
        "format": FORMAT, "run": run.name, "stats_topic": run.stats_topic, "meta": run.meta,
        "config": _encode_config(config), "records": record_entries(records),
        "rows": [{k: _encode(v) for k, v in row.items()} for row in run.rows]}
    return (json.dumps(data, indent=1, allow_nan=False) + "\n").encode()


def write_digest(path: Path, run: RunData, records: Sequence[Path],
                 config: dict[str, Any]) -> Path:
    """Writes (or, when unchanged, leaves) the digest of ``run`` at ``path``."""
    write_if_changed(Path(path), digest_bytes(run, records, config))
    return Path(path)


def read_digest(path: Path, name: str | None = None) -> tuple[RunData, dict[str, Any]]:
    """(the run as its records would load it, its config.json) from the digest at ``path``
    of run ``name`` (default: the file's stem); ValueError saying what is wrong with a file
    that is not such a digest."""
    path = Path(path)
    name = path.stem if name is None else name
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a readable run digest ({e}); expected the JSON that "
                         f"espo report writes for a finished run (format {FORMAT!r})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{path}: not a run digest (format {FORMAT!r} expected)")
    rows, meta = data.get("rows"), data.get("meta")
    if (data.get("run") != name or not isinstance(rows, list) or not rows
            or not all(isinstance(r, dict) for r in rows) or not isinstance(meta, dict)):
        raise ValueError(f"{path}: a digest of run {name} with its metadata and update rows "
                         f"expected, got run {data.get('run')!r}")
    rows = [{k: _decode(k, v, f"{path} row {i}") for k, v in row.items()}
            for i, row in enumerate(rows)]
    # Where its first record was, so that the run's name is the folder's, as when loaded.
    folder = path.parent.parent / "runs" / name
    run = RunData(path=folder / bag_file_name(folder, 0),
                  meta={str(k): str(v) for k, v in meta.items()},
                  rows=rows, stats_topic=str(data.get("stats_topic", "")))
    return run, dict(_decode_config(data.get("config") or {}))
