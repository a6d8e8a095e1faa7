"""A checkpoint that cannot be written (disk full, a file size limit) is one line and exit 7.

No traceback, no half-written temp file, and nothing already kept is lost: the last whole
checkpoint stays loadable and the message says to continue from it. A file size limit
(RLIMIT_FSIZE, EFBIG) stands in for a full disk (ENOSPC): both are an OSError out of the
same write.
"""

from __future__ import annotations

import resource
import subprocess
import sys
from pathlib import Path

from espo_ros.algo.checkpoint import load_checkpoint
from espo_ros.contract import EXIT_CHECKPOINT_FAILED, EXIT_OK

TINY = ["--inprocess", "--no-record", "--steps-per-epoch", "200", "--num-envs", "2",
        "--set", "critic_iters=1", "--set", "checkpoint_every=1"]
LIMIT = 64 * 1024  # above progress.csv and config.json, below a checkpoint (about 200 KiB)


def train(run: Path, *extra: str, limit: int | None = None) -> subprocess.CompletedProcess:
    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.run([sys.executable, "-m", "espo_ros.cli", "train", *TINY, "--out",
                           str(run), *extra], capture_output=True, text=True, timeout=300,
                          preexec_fn=cap if limit else None)


def test_a_first_checkpoint_that_cannot_be_written_is_one_line_and_exit_7(tmp_path):
    run = tmp_path / "run"
    done = train(run, "--epochs", "2", limit=LIMIT)
    assert done.returncode == EXIT_CHECKPOINT_FAILED, done.stderr
    assert "Traceback" not in done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("espo: error:")]
    assert errors == [f"espo: error: cannot write the checkpoint of update 1 to "
                      f"{run / 'checkpoint.safetensors'}: File too large; no checkpoint of "
                      "this run was written"], done.stderr
    assert sorted(p.name for p in run.iterdir() if p.name.endswith(".tmp")) == []
    assert not (run / "checkpoint.safetensors").exists()
    assert len((run / "progress.csv").read_text().splitlines()) == 2  # header, update 1


def test_a_later_checkpoint_that_cannot_be_written_keeps_the_last_whole_one(tmp_path):
    run = tmp_path / "run"
    assert train(run, "--epochs", "1").returncode == EXIT_OK
    kept = (run / "checkpoint.safetensors").read_bytes()
    done = train(run, "--epochs", "3", "--resume", str(run), limit=LIMIT)
    assert done.returncode == EXIT_CHECKPOINT_FAILED, done.stderr
    assert "Traceback" not in done.stderr
    assert (f"cannot write the checkpoint of update 2 to {run / 'checkpoint.safetensors'}: "
            f"File too large; the checkpoint of update 1 stays: continue with --resume {run}"
            in done.stderr), done.stderr
    assert (run / "checkpoint.safetensors").read_bytes() == kept
    assert load_checkpoint(run / "checkpoint.safetensors")[1]["epoch"] == 1
    assert [p.name for p in run.iterdir() if p.name.endswith(".tmp")] == []
