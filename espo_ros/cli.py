"""The ``espo`` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from espo_ros.config import ALGORITHMS, ConfigError, build_config, parse_set_options
from espo_ros.tasks import TASKS


def add_train_options(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``espo train`` and the learner node's command line."""
    parser.add_argument("--task", default=None, help="safe task (see `espo envs`)")
    parser.add_argument("--algo", default=None, help=f"one of {', '.join(ALGORITHMS)}")
    parser.add_argument("--epochs", type=int, default=None, help="number of updates")
    parser.add_argument("--steps-per-epoch", type=int, default=None,
                        help="base sample size X (transitions per update)")
    parser.add_argument("--num-envs", type=int, default=None,
                        help="parallel environments N (in total, over all sim nodes)")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--config", default=None, help="YAML file of setting overrides")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override any setting (repeatable)")


def explicit_overrides(args: argparse.Namespace) -> dict:
    """Settings the user gave on the command line (--set and the named options)."""
    overrides = parse_set_options(args.set)
    for key in ("algo", "epochs", "steps_per_epoch", "num_envs", "seed"):
        value = getattr(args, key)
        if value is not None:
            overrides[key] = value
    if args.task is not None:
        overrides["task"] = args.task
    return overrides


def config_from_args(args: argparse.Namespace):
    """Preset, config file, then command line; on --resume the run's stored config."""
    if getattr(args, "resume", None):
        from espo_ros.run import config_from_checkpoint
        from espo_ros.training import resolve_checkpoint

        if args.config:
            raise ConfigError("--config cannot be combined with --resume "
                              "(the run's stored config is used; override with --set)")
        return config_from_checkpoint(resolve_checkpoint(args.resume), explicit_overrides(args))
    return build_config(args.task, args.config, explicit_overrides(args))


def cmd_envs(_: argparse.Namespace) -> int:
    from espo_ros.vector_env import SafeVectorEnv

    print(f"{'task':30s} {'obs':>4s} {'act':>4s} {'limit':>7s}  cost")
    for name, spec in TASKS.items():
        env = SafeVectorEnv(name, 1)
        print(f"{name:30s} {env.obs_dim:4d} {env.act_dim:4d} {spec.default_cost_limit:7g}  "
              f"{spec.cost_description}")
        env.close()
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from espo_ros.training import train_inprocess, train_ros

    if args.resume and not Path(args.resume).exists():
        raise ConfigError(f"--resume {args.resume}: no such checkpoint or run folder")
    cfg = config_from_args(args)
    if args.inprocess:
        return train_inprocess(cfg, out=args.out, resume=args.resume, record=not args.no_record)
    return train_ros(cfg, out=args.out, resume=args.resume, sim_nodes=args.sim_nodes,
                     record=not args.no_record, step_timeout=args.step_timeout)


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
    train.add_argument("--sim-nodes", type=int, default=1,
                       help="ROS mode: number of sim node processes sharing num_envs")
    train.add_argument("--step-timeout", type=float, default=10.0,
                       help="ROS mode: seconds to wait for a sim's answer before failing")
    train.add_argument("--no-record", action="store_true", help="do not write the MCAP record")
    train.set_defaults(func=cmd_train)

    envs = sub.add_parser("envs", help="list the safe tasks")
    envs.set_defaults(func=cmd_envs)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as err:
        print(f"espo: error: {err}", file=sys.stderr)
        return 2
    except ValueError as err:  # unknown task / algorithm, bad checkpoint
        print(f"espo: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
