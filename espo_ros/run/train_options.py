"""``espo train``'s command line: its options, the settings they give and their checks.

The options are shared with learner_node's own command line; everything here is checked
before a run folder or a process exists, so a refused command leaves nothing behind.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from espo_ros.config import ALGORITHMS, ConfigError, build_config, parse_set_options
from espo_ros.protocol import read_key_file
from espo_ros.run.folder import resolve_checkpoint


def add_train_options(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``espo train`` and the learner node's command line."""
    parser.add_argument("--task", default=None, help="safe task (see `espo envs`)")
    parser.add_argument("--env-module", default=None,
                        help="your own env: the module that registers --task (a Gymnasium id)")
    parser.add_argument("--model", default=None,
                        help="your own MuJoCo model: its task YAML (docs/own-robot.md)")
    parser.add_argument("--algo", default=None, help=f"one of {', '.join(ALGORITHMS)}")
    parser.add_argument("--epochs", type=int, default=None, help="number of updates")
    parser.add_argument("--steps-per-epoch", type=int, default=None,
                        help="base sample size X (transitions per update)")
    parser.add_argument("--num-envs", type=int, default=None,
                        help="parallel environments N (in total, over all sim nodes)")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--groups", type=int, default=None,
                        help="env groups of pipelined lockstep (0: auto, 1: plain lockstep)")
    parser.add_argument("--config", default=None, help="YAML file of setting overrides")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override any setting (repeatable)")


def explicit_overrides(args: argparse.Namespace) -> dict:
    """Settings the user gave on the command line (--set and the named options)."""
    overrides = parse_set_options(args.set)
    for key in ("algo", "epochs", "steps_per_epoch", "num_envs", "seed", "groups",
                "env_module"):
        value = getattr(args, key)
        if value is None:
            continue
        if key in overrides and str(overrides[key]) != str(value):  # neither silently wins
            flag = "--" + key.replace("_", "-")
            raise ConfigError(f"{flag} {value} and --set {key}={overrides[key]} disagree; "
                              f"give {key} once")
        overrides[key] = value
    if args.model is not None:  # absolute: the record's config rebuilds it from anywhere
        overrides["model"] = str(Path(args.model).resolve()) if args.model else ""
    if args.task is not None:
        if overrides.get("task", args.task) != args.task:
            raise ConfigError(f"--task {args.task} and --set task={overrides['task']} disagree; "
                              "name one task")
        overrides["task"] = args.task
    return overrides


def config_from_args(args: argparse.Namespace):
    """Preset, config file, then command line; on --resume the run's stored config."""
    if getattr(args, "resume", None):
        if args.config:
            raise ConfigError("--config cannot be combined with --resume "
                              "(the run's stored config is used; override with --set)")
        from espo_ros.run.session import config_from_checkpoint  # torch: resume only

        return config_from_checkpoint(resolve_checkpoint(args.resume), explicit_overrides(args))
    return build_config(args.task, args.config, explicit_overrides(args))


# An absolute ROS namespace: /token(/token)*, each token a letter or _ then [A-Za-z0-9_].
NAMESPACE_RE = re.compile(r"(/[A-Za-z_][A-Za-z0-9_]*)+")


def remote_sims(args: argparse.Namespace) -> list[str]:
    """The namespaces of --remote-sims (comma-separated, the flag repeatable), in order."""
    return [ns.strip() for value in args.remote_sims for ns in value.split(",")]


def check_ros_options(args: argparse.Namespace, num_envs: int) -> None:
    """The ROS-mode options of ``espo train`` (not TrainConfig settings), checked up front."""
    sims = remote_sims(args)
    if sims and args.sim_nodes is not None:
        raise ConfigError("--sim-nodes and --remote-sims cannot be combined: --sim-nodes "
                          "starts sims here, --remote-sims uses sims already running; name one")
    if (sims or args.key_file) and args.inprocess:
        raise ConfigError("--remote-sims and --key-file are ROS mode options; --inprocess "
                          "runs the envs in this process")
    if args.key_file and not sims:
        raise ConfigError("--key-file is for --remote-sims (the key the sims were started "
                          "with); for the sims it starts, espo train writes a fresh run key")
    for ns in sims:
        if not NAMESPACE_RE.fullmatch(ns):
            raise ConfigError(f"--remote-sims: {ns!r} is not a sim namespace; expected "
                              "absolute ROS namespaces such as /espo/sim0,/espo/sim1")
    if len(set(sims)) != len(sims) or len(sims) > num_envs:
        raise ConfigError(f"--remote-sims {','.join(sims)} is invalid; expected distinct "
                          f"namespaces, at most num_envs ({num_envs})")
    if args.key_file:
        read_key_file(args.key_file)  # unreadable, open to others, short: one line now
    if args.restarts < 0 or (args.restarts and args.inprocess):
        raise ConfigError(f"--restarts {args.restarts} is invalid; expected a count >= 0 of "
                          "learner restarts in ROS mode (--inprocess has no learner process "
                          "of its own to restart)")
    if args.markers_env is not None and (args.inprocess or sims):
        raise ConfigError("--markers-env is for the sims espo train starts; --inprocess has "
                          "no sim node, and sims of --remote-sims take -p markers_env:=I")
    if args.markers_env is not None and not 0 <= args.markers_env < num_envs:
        raise ConfigError(f"--markers-env {args.markers_env} is invalid; expected an env "
                          f"index 0 <= I < num_envs ({num_envs})")
    if not args.markers_rate > 0:
        raise ConfigError(f"--markers-rate {args.markers_rate} is invalid; expected markers "
                          "per second of sim time > 0")
    if args.sim_nodes is not None and not 1 <= args.sim_nodes <= num_envs:
        raise ConfigError(f"--sim-nodes {args.sim_nodes} is invalid; expected 1 <= sim-nodes "
                          f"<= num_envs ({num_envs})")
    for name, value in (("step-timeout", args.step_timeout),
                        ("connect-timeout", args.connect_timeout)):
        if not 0 < value <= 3600:  # NaN fails too
            raise ConfigError(f"--{name} {value} is invalid; expected 0 < {name} <= 3600 "
                              "seconds")
