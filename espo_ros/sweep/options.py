"""``espo sweep``: its command line, and the spec it builds from a sweep file and flags.

Ray is imported only when trials are about to run (``espo_ros.sweep.runner``): the command's
checks, ``--status`` and every other command of ``espo`` never load it.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from espo_ros.config_files import ConfigError
from espo_ros.contract import EXIT_RECORD_INCOMPLETE
from espo_ros.sweep.spec import (
    SweepSpec,
    default_jobs,
    load_sweep_file,
    read_resolved,
    spec_from_mapping,
    write_resolved,
)
from espo_ros.sweep.status import status_text, sweep_status


def add_sweep_parser(sub: Any) -> None:
    sweep = sub.add_parser(
        "sweep", help="train a grid of runs with Ray Tune (this machine or a Ray cluster)",
        description="Each trial is one `espo train` run in OUT/runs/NAME. Flags override "
                    "the sweep file's keys (docs/sweeps.md).")
    sweep.add_argument("--file", default=None, help="sweep file (YAML, bench/campaigns/*.yaml)")
    sweep.add_argument("--tasks", nargs="+", default=None)
    sweep.add_argument("--algos", nargs="+", default=None)
    sweep.add_argument("--seeds", nargs="+", type=int, default=None)
    sweep.add_argument("--epochs", type=int, default=None, help="updates per run")
    sweep.add_argument("--steps-per-epoch", type=int, default=None, help="base sample size X")
    sweep.add_argument("--num-envs", action="append", default=[], metavar="N|TASK=N",
                       help="envs per run, for every task or for one (repeatable)")
    sweep.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="a setting for every trial (repeatable)")
    sweep.add_argument("--ros", action="store_true",
                       help="trials over ROS 2 (sim, learner, recorder); default in-process")
    sweep.add_argument("--out", default=None, help="sweep folder (default: the file's out)")
    sweep.add_argument("--jobs", type=int, default=None,
                       help="trials at once (default: this machine's cores / cores per trial; "
                            "with --address: as many as the cluster fits)")
    sweep.add_argument("--cpus-per-trial", type=float, default=None,
                       help="CPUs Ray gives each trial (default 1 in-process, 2 over ROS)")
    sweep.add_argument("--address", default=None, metavar="HOST:PORT",
                       help="an existing Ray cluster (ray start --head; or ray://HOST:PORT)")
    sweep.add_argument("--max-failures", type=int, default=3,
                       help="retries of a trial whose training or worker died (default 3)")
    sweep.add_argument("--resume", default=None, metavar="OUT",
                       help="continue the sweep in OUT (finished trials are not trained again)")
    sweep.add_argument("--status", default=None, metavar="OUT",
                       help="each trial's state, updates, samples, time and ETA; then exit")
    sweep.set_defaults(func=cmd_sweep)


def _num_envs(items: list[str], tasks: list[str]) -> dict[str, int]:
    found: dict[str, int] = {}
    for item in items:
        task, sep, n = item.rpartition("=")
        if not n.strip().isdigit() or int(n) < 1:
            raise ConfigError(f"--num-envs {item!r} is invalid; expected N or TASK=N, N >= 1")
        for t in ([task.strip()] if sep else tasks):
            found[t] = int(n)
    return found


def spec_from_args(args: argparse.Namespace) -> SweepSpec:
    """The sweep file's mapping, then the flags given, validated as one spec."""
    data: dict[str, Any] = load_sweep_file(args.file) if args.file else {}
    for key in ("tasks", "algos", "seeds", "epochs", "steps_per_epoch", "out"):
        if getattr(args, key) is not None:
            data[key] = getattr(args, key)
    if args.ros:
        data["transport"] = "ros"
    if args.set:
        data["settings"] = [*(data.get("settings") or []), *args.set]
    if args.num_envs:
        tasks = data.get("tasks") or []
        base = data.get("num_envs") or {}
        base = {t: base for t in tasks} if isinstance(base, int) else dict(base)
        data["num_envs"] = base | _num_envs(args.num_envs, list(tasks))
    source = args.file or "the command line"
    if "out" not in data or not data["out"]:
        raise ConfigError(f"{source}: no sweep folder; give --out OUT (or out: in the file)")
    return spec_from_mapping(data, source)


def cmd_sweep(args: argparse.Namespace) -> int:
    if args.status:
        print(status_text(Path(args.status)))
        return 0
    if args.resume:
        out = Path(args.resume).resolve()
        resolved = read_resolved(out)
        resolved.pop("trials", None)
        spec = spec_from_mapping(resolved, str(out / "sweep.yaml"))
    else:
        spec = spec_from_args(args)
        out = Path(spec.out).resolve()
        if (out / "sweep.yaml").exists():
            raise ConfigError(f"{out} already holds a sweep (its sweep.yaml); continue it with "
                              f"espo sweep --resume {out}, or give a new --out")
    if args.max_failures < 0 or (args.jobs is not None and args.jobs < 1):
        raise ConfigError("--jobs must be >= 1 and --max-failures >= 0")
    cpus = args.cpus_per_trial or (2.0 if spec.transport == "ros" else 1.0)
    if cpus <= 0:
        raise ConfigError(f"--cpus-per-trial {cpus} is invalid; expected a number > 0")
    jobs = args.jobs or (None if args.address else default_jobs(os.cpu_count() or 1, cpus))
    write_resolved(spec, out)
    from espo_ros.sweep.runner import run_sweep  # Ray: only once the sweep is valid

    failed = run_sweep(spec, out, jobs, cpus, args.address, args.max_failures,
                       resume=bool(args.resume))
    # Finished is what the run folders hold: a sweep stopped by Ctrl-C has trials that
    # neither failed nor finished.
    unfinished = [s.name for s in sweep_status(out) if s.state != "finished"]
    total = len(spec.trials())
    print(f"espo sweep: {total - len(unfinished)} of {total} trials finished in {out}"
          + (f"; failed: {', '.join(failed)}" if failed else "")
          + (f"; continue with espo sweep --resume {out}" if unfinished else ""))
    return EXIT_RECORD_INCOMPLETE if unfinished else 0
