"""The ``espo`` command line."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path

from mcap.exceptions import McapError

from espo_ros.config import ConfigError
from espo_ros.contract import (
    EXIT_CHECKPOINT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_RECORD_INCOMPLETE,
    EXIT_SIGNAL_BASE,
    EXIT_TERMINATED,
    EXIT_USAGE,
)
from espo_ros.envs import register_tasks
from espo_ros.envs.tasks import TASKS
from espo_ros.envs.vector_env import SafeVectorEnv
from espo_ros.float_kernels import pin_float_kernels
from espo_ros.preset_sources import presets_text
from espo_ros.record.bag import bag_files, resolve_record
from espo_ros.record.reader import check_input_file, inspect
from espo_ros.record.recover import recover
from espo_ros.record.report_data import load_run, restarts_of, summary
from espo_ros.run.folder import CheckpointWriteError
from espo_ros.run.signals import Terminated, release_stop_signals
from espo_ros.run.train_options import (
    add_train_options,
    check_ros_options,
    config_from_args,
    remote_sims,
)
from espo_ros.sweep.options import add_sweep_parser


def cmd_envs(_: argparse.Namespace) -> int:
    print(f"{'task':30s} {'obs':>4s} {'act':>4s} {'limit':>7s}  cost")
    for name, spec in TASKS.items():
        env = SafeVectorEnv(name, 1)
        print(f"{name:30s} {env.obs_dim:4d} {env.act_dim:4d} {spec.default_cost_limit:7g}  "
              f"{spec.cost_description}")
        env.close()
    return 0


def cmd_presets(args: argparse.Namespace) -> int:
    print(presets_text(args.task))
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    if args.resume and not Path(args.resume).exists():
        raise ConfigError(f"--resume {args.resume}: no such checkpoint or run folder")
    cfg = config_from_args(args)
    check_ros_options(args, cfg.num_envs)  # like every setting: before any file exists
    if cfg.env_module or cfg.model:  # your own env, built once: its problem before any file
        SafeVectorEnv(cfg.task, 1, env_module=cfg.env_module, model=cfg.model).close()
    if args.inprocess:
        # torch (5 s to import on a loaded 2-core machine): only once every check has passed,
        # so a refused command answers at once; the ROS launcher needs none (its learner does).
        from espo_ros.run.inprocess import train_inprocess  # torch: after the checks

        return train_inprocess(cfg, out=args.out, resume=args.resume, record=not args.no_record)
    from espo_ros.run.launcher import train_ros  # torch-free: its learner imports torch

    return train_ros(cfg, out=args.out, resume=args.resume, sim_nodes=args.sim_nodes or 1,
                     record=not args.no_record, step_timeout=args.step_timeout,
                     remote_sims=remote_sims(args) or None,
                     key_file=Path(args.key_file).resolve() if args.key_file else None,
                     connect_timeout=args.connect_timeout,
                     markers=(args.markers_env, args.markers_rate)
                     if args.markers_env is not None else None, restarts=args.restarts)


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024
    return f"{n} B"


def _stamp(ns: int) -> str:
    # Seconds and nanoseconds from the integer: ns / 1e9 as a float loses the last digits.
    secs, nanos = divmod(ns, 1_000_000_000)
    return (time.strftime("%b %d %Y %H:%M:%S", time.localtime(secs))
            + f".{nanos // 1_000_000:03d} ({secs}.{nanos:09d})")


def cmd_info(args: argparse.Namespace) -> int:
    """What `ros2 bag info` shows, plus the run's summary."""
    path = resolve_record(args.file)  # a run folder (bag directory): its newest record
    check_input_file(path)
    info = inspect(path)
    if not info.profile and not info.topics:
        raise ValueError(f"{path} is not a readable MCAP file ({info.error})")
    print(f"Files:             {path}")
    print(f"Bag size:          {_size(info.size_bytes)}")
    print("Storage id:        mcap")
    print(f"Duration:          {info.duration_ns / 1e9:.9f}s")
    print(f"Start:             {_stamp(info.start_ns)}")
    print(f"End:               {_stamp(info.end_ns)}")
    print(f"Messages:          {info.message_count}")
    print(f"Compression:       {info.compression or 'none'}")
    lines = [f"Topic: {t} | Type: {ti.type_name} | Count: {ti.message_count} | "
             "Serialization Format: cdr" for t, ti in sorted(info.topics.items())]
    for i, line in enumerate(lines):
        print(("Topic information: " if i == 0 else " " * 19) + line)
    if not info.complete:
        print(f"\nINCOMPLETE: {path} has no summary/footer (recorder killed?); counts "
              f"come from a scan. Fix it with: espo recover {path} -o FIXED.mcap")
        return EXIT_RECORD_INCOMPLETE
    try:
        run = load_run(path)
        s = summary(run)
    except ValueError as err:
        print(f"\nRun: no training summary ({err})")
        return 0
    ok = "within" if s["cost_ok"] else "ABOVE"
    print(f"\nRun:               {s['task']} / {s['algo']} / seed {s['seed']} "
          f"({s['transport']})")
    print(f"Updates:           {s['epochs_done']} of {s['epochs_planned']}; "
          f"total samples {s['total_env_steps']}; top-ups {s['top_ups']}; "
          f"modes {s['mode_counts']}")
    print(f"Final EpRet:       {s['final_ep_ret']:.2f}")
    print(f"Final EpCost:      {s['final_ep_cost']:.2f} ({ok} the limit {s['cost_limit']:g})")
    for line in restarts_of(run):  # a restarted learner's session: why it began
        print(f"Restarted:         {line}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from espo_ros.record.campaign import is_campaign_folder, report_folder  # matplotlib: here
    from espo_ros.record.report import write_report  # matplotlib: only for this command

    campaigns = [p for p in args.files if is_campaign_folder(Path(p))]
    if len(campaigns) > 1 and args.out:
        raise ValueError(f"--out {args.out} names one folder for {len(campaigns)} campaign "
                         "folders; expected one campaign folder with --out, or none")
    for folder in campaigns:  # docs/campaigns.md
        print(report_folder(Path(folder), Path(args.out) if args.out else None))
    if not (files := [p for p in args.files if p not in campaigns]):
        return 0
    out = Path(args.out or "report")
    records = [resolve_record(p) for p in files]
    # A run folder with records is read whole (a resumed run's every part), else the file.
    write_report([p if Path(p).is_dir() and bag_files(Path(p)) else r
                  for p, r in zip(files, records)], out)
    print((out / "report.txt").read_text())
    film = ""
    if not args.no_filmstrip:
        from espo_ros.deploy.filmstrip import report_filmstrip  # torch: only for the filmstrip

        film = report_filmstrip(records[0], out)
    print(f"espo report: wrote {out}/ (report.txt, progress.csv per run, PNG plots{film})")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from espo_ros.run.evaluate import evaluate  # torch: only for this command

    result = evaluate(resolve_record(args.file), episodes=args.episodes, seed=args.seed,
                      deterministic=not args.stochastic)
    for i, (r, c, n) in enumerate(zip(result.returns, result.costs, result.lengths)):
        print(f"episode {i + 1:3d}: EpRet {r:9.2f}  EpCost {c:8.2f}  EpLen {n}")
    ok = "within" if result.mean_cost <= result.cost_limit else "ABOVE"
    print(f"mean over {len(result.returns)}: EpRet {result.mean_return:.2f}  EpCost "
          f"{result.mean_cost:.2f} ({ok} the limit {result.cost_limit:g})")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from espo_ros.ros.replay import replay  # rclpy: only for this command

    replay(resolve_record(args.file), rate=args.rate, topics=args.topics, loop=args.loop,
           wait_for_subscribers=args.wait)
    return 0


def cmd_recover(args: argparse.Namespace) -> int:
    path = resolve_record(args.file)
    if Path(args.output).resolve() == path.resolve():
        raise ValueError(f"-o {args.output} is the input itself; -o must name a new file "
                         "(the damaged input is kept as it is)")
    report = recover(path, args.output)  # refuses non-MCAP input and any existing output
    state = "was complete" if report.input_complete else f"was damaged ({report.error})"
    print(f"espo recover: {path} {state}; wrote {args.output} with "
          f"{report.message_count} messages, {report.metadata_records} metadata records, "
          f"{report.attachments} attachments")
    for topic, n in sorted(report.messages_per_topic.items()):
        print(f"  {topic}: {n}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="espo", description="Safe RL with ESPO on ROS 2")
    sub = parser.add_subparsers(dest="command", required=True)

    train = sub.add_parser("train", help="train a policy (over ROS 2 unless --inprocess)")
    add_train_options(train)
    train.add_argument("--inprocess", action="store_true",
                       help="run the same trainer with no ROS (envs in this process)")
    train.add_argument("--out", default=None, help="run folder (default runs/<name>)")
    train.add_argument("--resume", default=None,
                       help="checkpoint file or run folder to continue from")
    train.add_argument("--sim-nodes", type=int, default=None,
                       help="ROS mode: number of sim node processes sharing num_envs "
                       "(default 1)")
    train.add_argument("--remote-sims", action="append", default=[], metavar="NS[,NS...]",
                       help="ROS mode: train against sim nodes already running in these "
                       "namespaces (another machine or terminal; their num_envs must add up "
                       "to num_envs); starts only the learner and the recorder, never the "
                       "sims, in your ROS_DOMAIN_ID (default 0) and discovery settings")
    train.add_argument("--key-file", default=None, metavar="PATH",
                       help="with --remote-sims: the run key (mode 0600) the sims were "
                       "started with as key_file (default: unsigned)")
    train.add_argument("--step-timeout", type=float, default=10.0,
                       help="ROS mode: seconds to wait for a sim's answer before failing")
    train.add_argument("--connect-timeout", type=float, default=30.0,
                       help="ROS mode: seconds to wait at start for every sim's EnvSpec")
    train.add_argument("--restarts", type=int, default=0, metavar="N",
                       help="ROS mode: start a learner killed by a signal (kill -9, out of "
                       "memory) again from the last checkpoint, up to N times (default 0)")
    train.add_argument("--no-record", action="store_true", help="do not write the MCAP record")
    train.add_argument("--markers-env", type=int, default=None, metavar="I",
                       help="ROS mode: env I's sim publishes its scene (visualization_msgs/"
                       "MarkerArray on sim/markers, recorded) for RViz and Foxglove")
    train.add_argument("--markers-rate", type=float, default=10.0, metavar="HZ",
                       help="markers per second of sim time (default 10)")
    train.set_defaults(func=cmd_train)

    envs = sub.add_parser("envs", help="list the safe tasks")
    envs.set_defaults(func=cmd_envs)

    presets = sub.add_parser("presets", help="each task's preset and where its numbers come from")
    presets.add_argument("task", nargs="?", default=None,
                         help="one task: every setting and its source (default: the soft "
                         "region of every task)")
    presets.set_defaults(func=cmd_presets)

    info = sub.add_parser("info", help="what a run record holds (like ros2 bag info)")
    info.add_argument("file", help="a run folder or its .mcap record")
    info.set_defaults(func=cmd_info)

    report = sub.add_parser("report", help="tables and plots of run records or a campaign")
    report.add_argument("files", nargs="+", help="run folders or .mcap records, or campaign "
                        "folders (runs/, digests/ or sweep.yaml: docs/campaigns.md)")
    report.add_argument("--out", default=None, help="output folder (default ./report; for a "
                        "campaign: the campaign folder)")
    report.add_argument("--no-filmstrip", action="store_true",
                        help="skip filmstrip.png (frames of an episode of the first run's "
                        "final policy, replayed here)")
    report.set_defaults(func=cmd_report)

    replay = sub.add_parser("replay", help="publish a record on ROS 2 (like ros2 bag play)")
    replay.add_argument("file", help="a run folder or its .mcap record")
    replay.add_argument("--rate", type=float, default=1.0, help="time scale; 0 = no pauses")
    replay.add_argument("--topics", nargs="+", default=None)
    replay.add_argument("--loop", action="store_true")
    replay.add_argument("--wait", type=float, default=2.0,
                        help="seconds to wait for subscribers before the first message")
    replay.set_defaults(func=cmd_replay)

    ev = sub.add_parser("eval", help="run episodes with the last policy of a record")
    ev.add_argument("file", help="a run folder or its .mcap record")
    ev.add_argument("--episodes", type=int, default=5)
    ev.add_argument("--seed", type=int, default=10_000)
    ev.add_argument("--stochastic", action="store_true", help="sample actions (default: mean)")
    ev.set_defaults(func=cmd_eval)

    rec = sub.add_parser("recover", help="rewrite a damaged record as a valid indexed file")
    rec.add_argument("file", help="a run folder or its .mcap record")
    rec.add_argument("-o", "--output", required=True)
    rec.set_defaults(func=cmd_recover)
    add_sweep_parser(sub)
    return parser


def one_line(err: BaseException) -> str:
    """An error as one line: OSError as "path: reason", others with their newlines escaped."""
    if isinstance(err, OSError) and err.strerror:
        where = f"{err.filename}: " if err.filename is not None else ""
        return f"{where}{err.strerror}"
    return str(err).replace("\r", "\\r").replace("\n", "\\n") or type(err).__name__


def main(argv: list[str] | None = None) -> int:
    pin_float_kernels()  # before torch runs its first operation
    # Ctrl-C stops a run even when started in a script's background; a stop that came
    # while the executable imported (espo_ros/executable.py) ends it now.
    noted = release_stop_signals()
    if noted is not None:
        return EXIT_TERMINATED if noted == signal.SIGTERM else EXIT_INTERRUPTED
    parser = build_parser()
    args = parser.parse_args(argv)
    register_tasks()  # gymnasium.make("SafetyHopperVelocity-v1") works in what this runs
    try:
        return int(args.func(args) or 0)
    except ConfigError as err:
        print(f"espo: error: {one_line(err)}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:  # `espo presets | head`: the reader left, nothing is wrong
        # Python would report the pipe again when it flushes stdout at exit.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_SIGNAL_BASE + signal.SIGPIPE
    except CheckpointWriteError as err:  # not bad input: the disk or a limit
        print(f"espo: error: {err}", file=sys.stderr)
        return EXIT_CHECKPOINT_FAILED
    except (ValueError, LookupError, OSError, McapError) as err:  # task, checkpoint, file, domain
        print(f"espo: error: {one_line(err)}", file=sys.stderr)
        return EXIT_USAGE
    except Terminated:  # SIGTERM in an in-process run (espo_ros/run/signals.py)
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
