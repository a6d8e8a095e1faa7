"""learner_node: runs the espo trainer with sim nodes as its environments.

Every TrainConfig setting is a ROS parameter of the same name (``espo train --set`` and the
YAML presets use the same names). Publishes learner/stats (UpdateStats, one per update),
learner/policy (PolicyCheckpoint, latched) and learner/run_info (RunInfo, latched: settings,
versions, commit and session, for any recorder). Progress lines go through the node's
logger. Exits non-zero with a clear message when a sim stops answering within step_timeout.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from espo_msgs.msg import PolicyCheckpoint, RunInfo, UpdateStats
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from espo_ros.config import (
    CONFIG_FIELDS,
    ConfigError,
    TrainConfig,
    build_config,
    field_docs,
    load_overrides,
)
from espo_ros.contract import (
    EXIT_CHECKPOINT_FAILED,
    EXIT_NO_RECORDER,
    EXIT_SIM_TIMEOUT,
    EXIT_USAGE,
    LEARNER_POLICY,
    LEARNER_RUN_INFO,
    LEARNER_STATS,
)
from espo_ros.envs.groups import describe_groups
from espo_ros.presets import DEFAULT_TASK, task_of_config_file
from espo_ros.protocol import Signer
from espo_ros.record.metadata import run_metadata
from espo_ros.ros.convert import policy_msg, run_info_msg, stats_msg
from espo_ros.ros.node_help import declare_seconds
from espo_ros.ros.node_main import NodeEntry, NodeRun, node_main
from espo_ros.ros.qos import LATCHED_QOS, STATS_QOS
from espo_ros.ros.remote_env import RemoteVectorEnv, SimMismatchError, SimTimeoutError
from espo_ros.ros.spinning import BackgroundSpinner, tear_down
from espo_ros.run.folder import (
    CheckpointWriteError,
    RunFolder,
    default_run_name,
    resolve_checkpoint,
)
from espo_ros.run.hints import NODE_HINTS
from espo_ros.run.run_lock import hold_run_folder
from learner_node.run_start import (
    RecorderTimeoutError,
    announce_restart,
    take_over_the_sims,
    wait_for_recorder,
)

if TYPE_CHECKING:  # torch: imported once the parameters and the sims are checked (train_with)
    from espo_ros.algo.trainer import Metrics, Trainer


class LearnerNode(Node):
    def __init__(self) -> None:
        super().__init__("learner_node")
        fixed = dict(read_only=True)
        self.declare_parameter("config_file", "", ParameterDescriptor(
            description="YAML file of setting overrides (as espo train --config)", **fixed))
        self.declare_parameter("run_dir", "", ParameterDescriptor(
            description="run folder for progress.csv and checkpoints (default runs/<name>)",
            **fixed))
        self.declare_parameter("resume", "", ParameterDescriptor(
            description="checkpoint to continue from", **fixed))
        self.declare_parameter("sim_namespaces", [self.get_namespace()], ParameterDescriptor(
            description="namespaces of the sim nodes whose envs this learner uses", **fixed))
        self.step_timeout = declare_seconds(
            self, "step_timeout", 10.0, "seconds to wait for a sim's answer before failing",
            0.001, 3600.0)
        self.connect_timeout = declare_seconds(
            self, "connect_timeout", 30.0, "seconds to wait for the sim nodes at start", 0.001,
            3600.0)
        self.declare_parameter("key_file", "", ParameterDescriptor(
            description="run key (0600 file): commands and resets are signed with it and "
                        "only answers signed with it are used (empty: unsigned)", **fixed))
        self.resend_after = declare_seconds(
            self, "resend_after", 0.5, "seconds without an answer before a command is sent "
            "again", 0.001, 3600.0)
        self.declare_parameter("wait_for_recorder", False, ParameterDescriptor(
            description="wait (connect_timeout) until a recorder subscribes to every run "
                        "topic before the first step, so the record starts at step 0",
            **fixed))
        self.given, self.file_task = self._read_given_settings()
        if self.param("resume") and not resolve_checkpoint(self.param("resume")).is_file():
            raise ConfigError(f"parameter resume:={self.param('resume')}: no such checkpoint "
                              "or run folder; expected a run folder with "
                              "checkpoint.safetensors, or the checkpoint file")
        self.cfg: TrainConfig | None = None  # set by configure(), once the sims are known
        # A setting is read once, at start: a later `ros2 param set` could only be ignored
        # (before the sims answer) or come too late (after), so it is refused, not
        # answered "successful" and then replaced by the preset.
        self._showing_settings = False
        self.add_on_set_parameters_callback(self._refuse_setting_changes)
        self.stats_pub = self.create_publisher(UpdateStats, LEARNER_STATS, STATS_QOS)
        self.policy_pub = self.create_publisher(PolicyCheckpoint, LEARNER_POLICY,
                                                LATCHED_QOS)
        self.run_info_pub = self.create_publisher(RunInfo, LEARNER_RUN_INFO, LATCHED_QOS)
        self.session_id, self.signer = 0, Signer(None)  # set by publish_run_info

    def param(self, name: str):
        return self.get_parameter(name).value

    def _read_given_settings(self) -> tuple[dict, str | None]:
        """The settings given as parameters, checked now (before waiting for any sim).

        Every TrainConfig setting is declared unset: a value is "given" only when the command
        line (or a launch file) sets it, so the task's preset, config_file and the sims'
        EnvSpec fill the rest in configure(). Dynamic typing: "-p cost_limit:=25" arrives as
        an int and build_config coerces it.
        """
        docs = field_docs()
        given = {}
        for name in CONFIG_FIELDS:
            if name == "preset":
                continue
            self.declare_parameter(name, None, ParameterDescriptor(
                description=docs.get(name, ""), dynamic_typing=True))
            if self.param(name) is not None:
                given[name] = self.param(name)
        config_file = self.param("config_file") or None
        file_task = task_of_config_file(config_file) if config_file else None
        # Bad values fail here, in one line, not after the connect timeout. With no task
        # named, a model names its own (None lets build_config read it from the YAML), and
        # an env_module's id comes from the sims: the other settings are checked now.
        early = dict(given)
        task = given.get("task") or file_task
        if task is None and early.get("env_module"):
            del early["env_module"]
        build_config(task or (None if early.get("model") else DEFAULT_TASK), config_file, early)
        return given, file_task

    def configure(self, sim_task: str, sim_num_envs: int) -> TrainConfig:
        """The run's settings: parameters, else config_file, else what the sims run.

        Only a real conflict fails: a task or num_envs given (parameter or config_file)
        that differs from the sims'. Afterwards each parameter holds the value in use
        (``ros2 param get``) and none can be changed.
        """
        config_file = self.param("config_file") or None
        file_layer = load_overrides(config_file) if config_file else {}
        task = self.given.get("task") or self.file_task or sim_task
        overrides = dict(self.given)
        if "num_envs" not in overrides and "num_envs" not in file_layer:
            overrides["num_envs"] = sim_num_envs
        resume = self.param("resume") or None
        if resume:  # the run's stored settings, changed only where given, as espo train does
            from espo_ros.run.session import config_from_checkpoint  # torch: resume only

            cfg = config_from_checkpoint(resolve_checkpoint(resume),
                                         {**file_layer, **self.given}, NODE_HINTS)
        else:
            cfg = build_config(task, config_file, overrides)
        for name, have in (("task", sim_task), ("num_envs", sim_num_envs)):
            if getattr(cfg, name) != have:
                source = "parameter" if name in self.given else f"config_file {config_file}"
                raise SimMismatchError(
                    f"the sims run {name}={have!r} but the learner's {source} sets "
                    f"{name}={getattr(cfg, name)!r}: give the learner the sims' {name}, or "
                    "leave it out so the learner takes it from the sims")
        self._showing_settings = True  # the values in use, for `ros2 param get`
        try:
            self.set_parameters([Parameter(name, value=list(v) if isinstance(v, tuple) else v)
                                 for name, v in cfg.to_dict().items()
                                 if name != "preset" and name in CONFIG_FIELDS])
        finally:
            self._showing_settings = False
        self.cfg = cfg
        return cfg

    def _refuse_setting_changes(self, params: list[Parameter]) -> SetParametersResult:
        names = [p.name for p in params if p.name in CONFIG_FIELDS]
        if self._showing_settings or not names:
            return SetParametersResult(successful=True)
        when = ("they are fixed once the run starts" if self.cfg is not None else
                "they are read once, at start, and this run is waiting for its sims")
        return SetParametersResult(successful=False, reason=(
            f"training setting {', '.join(names)} cannot be changed: {when}; give it at start "
            f"(-p {names[0]}:=VALUE, or in config_file)"))

    def publish_run_info(self, cfg: TrainConfig, session_id: int, signer: Signer) -> None:
        """What this run is, latched (a late recorder gets it): once the settings are
        resolved; the session id is the env's, fixed before its first reset."""
        self.session_id, self.signer = session_id, signer  # for every later output too
        self.run_info_pub.publish(run_info_msg(
            run_metadata(cfg, "ros", sys.argv), session_id, self.get_fully_qualified_name(),
            self.get_clock().now().nanoseconds, signer))

    def publish_update(self, row: Metrics) -> None:
        self.stats_pub.publish(stats_msg(row, self.get_clock().now().nanoseconds,
                                         self.session_id, self.signer))

    def publish_policy(self, trainer: Trainer) -> None:
        from espo_ros.algo.checkpoint import FORMAT as CHECKPOINT_FORMAT  # torch: see train_with
        from espo_ros.algo.state import policy_payload  # torch: idem

        payload = policy_payload(trainer)  # safetensors of policy + normaliser, never pickle
        self.policy_pub.publish(policy_msg(
            trainer.epoch, CHECKPOINT_FORMAT, payload, self.get_clock().now().nanoseconds,
            self.session_id, self.signer))

    def flush_publishers(self, timeout: float = 5.0) -> None:
        """Waits (bounded) until subscribers such as the recorder have the last messages."""
        if not self.context.ok():
            return
        # One deadline for both: a dead recorder still counts as a subscriber until its
        # liveliness lapses, and must not hold the stop up twice.
        deadline = time.monotonic() + timeout
        try:
            for pub in (self.stats_pub, self.policy_pub):
                if pub.get_subscription_count() == 0:
                    continue
                left = deadline - time.monotonic()
                if left <= 0 or not pub.wait_for_all_acked(Duration(seconds=left)):
                    break
        except KeyboardInterrupt:  # a second Ctrl-C: stop waiting
            pass


def learn(node: LearnerNode) -> int:
    signer = Signer.from_key_file(node.param("key_file") or None)
    env = RemoteVectorEnv(node, list(node.param("sim_namespaces")),
                          step_timeout=node.step_timeout, connect_timeout=node.connect_timeout,
                          signer=signer, resend_after=node.resend_after)
    try:
        cfg = node.configure(env.task, env.num_envs)
        node.publish_run_info(cfg, env.session_id, signer)
        if node.param("wait_for_recorder"):
            wait_for_recorder(node, env, node.connect_timeout)
        announce_restart(node, env)
        return train_with(node, env, cfg)
    finally:
        env.close()


def train_with(node: LearnerNode, env: RemoteVectorEnv, cfg: TrainConfig) -> int:
    run_dir = Path(node.param("run_dir") or Path("runs") / default_run_name(cfg))
    resume = node.param("resume") or None
    run_dir.mkdir(parents=True, exist_ok=True)
    lock = hold_run_folder(run_dir)  # espo train's, inherited, or taken here (by hand)
    try:
        return _train_locked(node, env, cfg, run_dir, resume)
    finally:
        os.close(lock)


def _train_locked(node: LearnerNode, env: RemoteVectorEnv, cfg: TrainConfig, run_dir: Path,
                  resume: str | None) -> int:
    # torch (seconds to import on a loaded machine) only now: a node refusing a parameter or
    # finding no sim answers without it.
    from espo_ros.algo.trainer import Trainer  # torch: see above
    from espo_ros.run.session import run_training  # torch: idem

    log = node.get_logger()
    trainer = Trainer(cfg, env)
    folder = RunFolder(run_dir, cfg, resume=resume is not None)
    take_over_the_sims(env, run_dir, resume is not None, log)
    log.info(f"training {cfg.algo} on {cfg.task} with {env.num_envs} envs from "
             f"{len(env.links)} sim node(s), {describe_groups(cfg.groups, env.num_envs)}; "
             f"run folder {run_dir}")

    def after_update(row: Metrics) -> None:
        node.publish_update(row)
        node.publish_policy(trainer)

    run_training(trainer, folder, resume, hints=NODE_HINTS, extra_callbacks=[after_update],
                 progress_line=log.info)
    log.info(f"done: {trainer.total_steps} env steps in {trainer.epoch} updates")
    rejected = sum(env.rejected.values())
    if rejected or env.resent or env.resent_resets or env.stranger_resets:
        log.warn(f"answers rejected: {rejected} ({env.rejection_summary() or 'none'}); "
                 f"commands sent again: {env.resent}; resets sent again: "
                 f"{env.resent_resets}; answers to earlier steps dropped: {env.earlier}; "
                 f"reset answers of another run's sim: {env.stranger_resets}")
    return 0


def serve(run: NodeRun) -> int:
    # A stop signal landing inside the executor's constructor would leave a half-built
    # executor whose __del__ prints a traceback: signals wait until it is built, then
    # arrive in node_main's try.
    stops = {signal.SIGINT, signal.SIGTERM}
    signal.pthread_sigmask(signal.SIG_BLOCK, stops)
    try:
        run.executor = SingleThreadedExecutor()
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, stops)
    run.node = LearnerNode()
    run.executor.add_node(run.node)
    # The executor delivers messages on its own thread; the epoch loop runs here.
    run.spinner = BackgroundSpinner(run.executor).start()
    return learn(run.node)


def flush_then_tear_down(run: NodeRun, code: int) -> int:
    """The last stats and policy reach the recorder; the executor thread stops before any
    destroy."""
    if run.node is not None:
        run.node.flush_publishers()
    tear_down(run.executor, run.spinner, run.node)
    return code


# Our own signal handling: Ctrl-C / SIGTERM raise KeyboardInterrupt in the epoch loop while
# the context stays valid, so the last stats and policy still reach the recorder. Either is
# a requested stop: exit 0, as ROS nodes do under ros2 run / ros2 launch.
ENTRY = NodeEntry(
    "learner_node", __doc__, [
        "config_file", "run_dir", "resume", "sim_namespaces", "step_timeout",
        "connect_timeout", "key_file", "resend_after", "wait_for_recorder",
        *(k for k in CONFIG_FIELDS if k != "preset")],
    errors=[(SimTimeoutError, EXIT_SIM_TIMEOUT), (RecorderTimeoutError, EXIT_NO_RECORDER),
            (SimMismatchError, EXIT_USAGE),  # ConfigError is a ValueError: EXIT_USAGE too
            (CheckpointWriteError, EXIT_CHECKPOINT_FAILED)],
    own_signals=True, tear_down=flush_then_tear_down)


def main(args: list[str] | None = None) -> int:
    return node_main(ENTRY, serve, args)


if __name__ == "__main__":
    sys.exit(main())
