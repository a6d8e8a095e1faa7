"""``espo train`` in ROS mode: sim node(s), learner and recorder as separate processes.

The Python counterpart of launch/train.launch.py for machines without ros2launch: the same
executables with the same parameters (run/node_commands.py), in a ROS domain no one else on
this machine uses (run/domain.py) with localhost-only discovery. Every child is watched the
whole run: a sim or recorder that dies, or a recorder that stops making progress, stops the
run at once with a message that says so. SIGINT/SIGTERM are forwarded (learner first);
every wait is bounded. Exit codes: docs/ros.md, "Exit codes".
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

from espo_ros.config import TrainConfig
from espo_ros.contract import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_RECORD_FAILED,
    EXIT_SIGNAL_BASE,
    EXIT_TERMINATED,
    RESTART_ENV,
)
from espo_ros.envs.groups import describe_groups
from espo_ros.protocol import write_key_file
from espo_ros.record.bag import bag_files, bag_index
from espo_ros.record.metadata import run_metadata
from espo_ros.run.children import (
    STOP_TIMEOUT,
    Child,
    Heartbeat,
    Progress,
    StopSignals,
    own_session,
    stop,
)
from espo_ros.run.domain import DomainChoice, choose_domain, parse_domain
from espo_ros.run.folder import (
    new_log_path,
    new_recording_path,
    print_run_summary,
    resolve_checkpoint,
    run_folder_for,
)
from espo_ros.run.node_commands import (
    learner_command,
    learner_environment,
    recorder_command,
    ros_environment,
    sim_command,
    sim_namespaces,
    split_envs,
)
from espo_ros.run.record_outcome import empty_record, recording_outcome
from espo_ros.run.run_lock import LOCK_FD_ENV, hold_run_folder
from espo_ros.run.watching import (
    LearnerErrors,
    Outcome,
    finish_record_part,
    restart_reason,
    watch,
)

# A recorder beats every flush period (1 s); an fsync at a policy may take a few seconds on a
# slow disk, so only a much longer silence counts as hung.
RECORDER_STALL_TIMEOUT = 20.0


def plural(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def sims_text(layout: list[tuple[int, int]], namespaces: list[str]) -> str:
    if layout:
        return f"{len(layout)} sim node(s)"
    return f"sim node(s) already running in {', '.join(namespaces)}"


def launch_training(cfg: TrainConfig, run_dir: Path, resume: str | Path | None = None,
                    sim_nodes: int = 1, record: bool = True, step_timeout: float = 10.0,
                    recording_path: Path | None = None,
                    recorder_stall_timeout: float = RECORDER_STALL_TIMEOUT,
                    remote_sims: list[str] | None = None, key_file: Path | None = None,
                    connect_timeout: float = 30.0,
                    markers: tuple[int, float] | None = None, restarts: int = 0) -> int:
    """Starts sims, recorder and learner; with ``remote_sims``, only recorder and learner,
    against the sims already running in those namespaces (signed with ``key_file``, the
    key they were started with, if any), never starting or stopping them. ``markers``:
    (global env, Hz of sim time) whose scene its sim publishes on sim/markers. A learner
    killed by a signal is started again from the last checkpoint up to ``restarts`` times,
    each time with a new record part."""
    run_dir = Path(run_dir).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    lock = hold_run_folder(run_dir)  # before the domain, the key or any file of the run
    try:
        return _launch_training(cfg, run_dir, lock, resume, sim_nodes, record, step_timeout,
                                recording_path, recorder_stall_timeout, remote_sims,
                                key_file, connect_timeout, markers, restarts)
    finally:
        os.close(lock)


def _launch_training(cfg: TrainConfig, run_dir: Path, lock: int, resume: str | Path | None,
                     sim_nodes: int, record: bool, step_timeout: float,
                     recording_path: Path | None, recorder_stall_timeout: float,
                     remote_sims: list[str] | None, key_file: Path | None,
                     connect_timeout: float, markers: tuple[int, float] | None,
                     restarts: int) -> int:
    env = ros_environment(local=not remote_sims)
    key_dir = None
    if remote_sims:  # their domain as it is (ROS's 0 unless set), busy by design: no lease
        layout, namespaces = [], list(remote_sims)
        domain = DomainChoice(parse_domain(os.environ.get("ROS_DOMAIN_ID") or "0"), None)
    else:
        layout = split_envs(cfg.num_envs, sim_nodes)
        namespaces = sim_namespaces(sim_nodes)
        domain = choose_domain(os.environ.get("ROS_DOMAIN_ID"),
                               env["ROS_AUTOMATIC_DISCOVERY_RANGE"])
        # The run key: a fresh one per launch, in a folder only this user can enter, gone
        # after.
        key_dir = Path(tempfile.mkdtemp(prefix="espo-key-"))
        key_file = write_key_file(key_dir / "run.key")
    env["ROS_DOMAIN_ID"] = str(domain.domain)
    if domain.warning:
        print(domain.warning, file=sys.stderr, flush=True)
    try:
        with StopSignals() as signals:
            return _launch(cfg, run_dir, resume, layout, namespaces, record, step_timeout,
                           recording_path, recorder_stall_timeout, env, signals, key_file,
                           connect_timeout, markers, lock, restarts)
    finally:
        domain.release()
        if key_dir is not None:
            shutil.rmtree(key_dir, ignore_errors=True)


def _launch(cfg: TrainConfig, run_dir: Path, resume: str | Path | None,
            layout: list[tuple[int, int]], namespaces: list[str], record: bool,
            step_timeout: float, recording_path: Path | None, stall_timeout: float,
            env: dict[str, str], signals: StopSignals, key_file: Path | None = None,
            connect_timeout: float = 30.0,
            markers: tuple[int, float] | None = None, lock: int | None = None,
            restarts: int = 0) -> int:
    config_file = run_dir / "train_config.yaml"
    config_file.write_text(yaml.safe_dump(
        {k: v for k, v in cfg.to_dict().items() if k != "preset"}, sort_keys=False))
    print(f"espo: training {cfg.algo} on {cfg.task} over ROS 2 (ROS_DOMAIN_ID="
          f"{env['ROS_DOMAIN_ID']}, {sims_text(layout, namespaces)}, {cfg.num_envs} envs, "
          f"{describe_groups(cfg.groups, cfg.num_envs)}); run folder {run_dir}", flush=True)
    progress = Progress(run_dir / "progress.csv")
    sims: list[Child] = []
    recorder: Child | None = None
    heartbeat: Heartbeat | None = None
    learner: Child | None = None
    path: Path | None = None
    logs = []

    errors: LearnerErrors | None = None

    def start(name: str, cmd: list[str], log_path: Path | None,
              child_env: dict[str, str] | None = None, pass_fds: tuple[int, ...] = ()) -> Child:
        log = open(log_path, "w") if log_path is not None else None  # noqa: SIM115
        if log is not None:
            logs.append(log)
        popen = subprocess.Popen(cmd, env=child_env or env, stdout=log, preexec_fn=own_session,
                                 stderr=subprocess.STDOUT if log is not None else
                                 subprocess.PIPE, text=True, pass_fds=pass_fds)
        return Child(name, popen, log_path)

    def start_sim(k: int) -> Child:
        (n, offset), ns = layout[k], namespaces[k]
        return start(f"sim_node {ns}", sim_command(cfg, ns, n, offset, k == 0, key_file,
                                                   markers),
                     new_log_path(run_dir, f"sim{k}.log"))

    outcome = Outcome(EXIT_OK)
    try:
        for k in range(len(layout)):
            sims.append(start_sim(k))
        if record:
            path = Path(recording_path or new_recording_path(run_dir)).resolve()
            meta_file = run_dir / "run_metadata.json"
            meta_file.write_text(json.dumps(run_metadata(cfg, "ros", sys.argv)))
            heartbeat = Heartbeat(run_dir / "recorder.heartbeat", stall_timeout)
            recorder = start("recorder_node", recorder_command(path, namespaces, meta_file,
                                                               heartbeat.path, key_file),
                             new_log_path(run_dir, "recorder.log"))
            print(f"espo: recording to {path}", flush=True)
            # No wait here: the learner (wait_for_recorder) starts stepping only once the
            # recorder has subscribed to every run topic, and gives up after its timeout.
        restarted = sims_lost = rejoined = 0
        sim_back: Progress | None = None  # after a sim's restart: has the run gone on since?
        restart_note: dict[str, str] = {}  # the restarted learner's why, for its record
        while signals.first is None:
            learner = start("learner_node", learner_command(
                config_file, run_dir, namespaces, step_timeout, resume,
                wait_for_recorder=record, key_file=key_file,
                connect_timeout=connect_timeout), None,
                # The learner shares the run folder's lock: it holds it while it trains.
                learner_environment(env) | ({LOCK_FD_ENV: str(lock)} if lock is not None
                                            else {}) | restart_note,
                () if lock is None else (lock,))
            errors = LearnerErrors(learner.popen.stderr)
            outcome = watch(learner, sims, recorder, heartbeat, signals, progress)
            if sim_back is not None and sim_back.started():
                rejoined += 1  # the restarted sim and the new learner trained on
            sim_back = None
            reason = restart_reason(outcome, learner, signals, errors)
            if restarted >= restarts or reason is None:
                break
            restarted += 1
            sims_lost += outcome.lost_sim is not None
            for line in reason:
                print(line, file=sys.stderr, flush=True)
            restart_note = {RESTART_ENV: f"{restarted} of {restarts}: "
                            + reason[0].removeprefix("espo: ").split("; last lines")[0]}
            if outcome.lost_sim is not None:
                sim_back = Progress(run_dir / "progress.csv")
                errors.restarting = True
                stop([learner])  # stopped, it checkpoints its last finished update
                sims[outcome.lost_sim] = start_sim(outcome.lost_sim)
            outcome = Outcome(EXIT_OK)
            # From the last checkpoint, as --resume would; with none yet, from the start.
            resume = run_dir if resolve_checkpoint(run_dir).exists() else resume
            print(f"espo: restarting the learner (restart {restarted} of {restarts}) "
                  + (f"from the checkpoint in {run_dir}" if resume == run_dir else
                     "from the start: it had written no checkpoint"), flush=True)
            if recorder is not None:  # the record's next part holds the new session
                outcome = finish_record_part(recorder, path)
                if outcome is not None:
                    break
                path = new_recording_path(run_dir)
                heartbeat = Heartbeat(run_dir / "recorder.heartbeat", stall_timeout)
                recorder = start("recorder_node", recorder_command(
                    path, namespaces, run_dir / "run_metadata.json", heartbeat.path,
                    key_file), new_log_path(run_dir, "recorder.log"))
                print(f"espo: recording to {path}", flush=True)
        else:
            outcome = Outcome(EXIT_SIGNAL_BASE + signals.first)
        if restarted:
            print(f"espo: restarts: {restarted} of {restarts}: {plural(sims_lost, 'sim')} "
                  f"lost, {rejoined} rejoined; {plural(restarted - sims_lost, 'learner')} lost",
                  flush=True)
    finally:
        if signals.first is not None:
            outcome.messages.insert(0, f"espo: {signals.first.name}: stopping the learner, "
                                    "then the sims and the recorder")
        for message in outcome.messages:  # at once: the stop below may take a while
            print(message, file=sys.stderr, flush=True)
        outcome.messages = shut_down(learner, sims, recorder)
        for log in logs:
            log.close()
        if heartbeat is not None:
            heartbeat.remove()
    return report(outcome, learner, recorder, path, run_dir, errors, progress.started())


def shut_down(learner: Child | None, sims: list[Child],
              recorder: Child | None) -> list[str]:
    """The learner first (it checkpoints and publishes its last messages), then the rest."""
    messages = []
    helpers = sims + ([recorder] if recorder is not None else [])
    for group in ([learner] if learner is not None else [], helpers):
        for child in stop(group):
            messages.append(f"espo: {child.name} did not stop within {STOP_TIMEOUT:g} s of "
                            "SIGTERM and was killed")
    return messages


def report(outcome: Outcome, learner: Child | None, recorder: Child | None,
           path: Path | None, run_dir: Path, errors: LearnerErrors | None = None,
           trained: bool = True) -> int:
    """Prints what happened and returns the exit status of `espo train`."""
    code = outcome.code
    messages = list(outcome.messages)
    failed = learner is not None and learner.poll() is not None \
        and learner.status() != EXIT_OK and code == learner.status()
    if failed:
        error = errors.last() if errors is not None else None  # its one line is the error
        messages.append(f"espo: error: {error}" if error is not None else
                        f"espo: {learner.name} {learner.ended()}; logs in {run_dir}")
    if failed and not trained and path is not None and empty_record(path):
        path = None  # it failed before its first step: nothing to record, nothing lost
    stopped = code in (EXIT_INTERRUPTED, EXIT_TERMINATED)
    if stopped and not trained and path is not None and (not path.exists()
                                                          or empty_record(path)):
        # A stop during start-up: nothing was recorded, so nothing is damaged or lost.
        print(f"espo: stopped before the run's first step; {path} "
              + ("holds no messages" if path.exists() else "was never written"), flush=True)
        path = None
    if recorder is not None and recorder.poll() not in (None, EXIT_OK) \
            and not outcome.record_broken:
        messages.append(f"espo: {recorder.name} {recorder.ended()}{recorder.last_lines()}")
        outcome.record_broken = True
    if path is not None:
        intact, line = recording_outcome(path)
        if not intact or outcome.record_broken:
            if "espo recover" not in line:
                line += (f"; the file may be damaged: repair a copy with "
                         f"`espo recover {path} -o FIXED.mcap`")
            messages.append(line)
            if code == EXIT_OK:
                code = EXIT_RECORD_FAILED
        else:
            print(line, flush=True)
    for message in messages:
        print(message, file=sys.stderr, flush=True)
    return code


def train_ros(cfg: TrainConfig, out: str | Path | None = None,
              resume: str | Path | None = None, sim_nodes: int = 1, record: bool = True,
              step_timeout: float = 10.0, remote_sims: list[str] | None = None,
              key_file: Path | None = None, connect_timeout: float = 30.0,
              markers: tuple[int, float] | None = None, restarts: int = 0) -> int:
    run_dir = run_folder_for(cfg, out, resume)
    mcap = new_recording_path(run_dir) if record else None
    code = launch_training(cfg, run_dir=run_dir, resume=resume, sim_nodes=sim_nodes,
                           record=record, step_timeout=step_timeout, recording_path=mcap,
                           remote_sims=remote_sims, key_file=key_file,
                           connect_timeout=connect_timeout, markers=markers,
                           restarts=restarts)
    # After a restart the record goes on in the bag's next files: name the bag (the folder).
    later = mcap is not None and any(bag_index(p) > bag_index(mcap) for p in bag_files(run_dir))
    print_run_summary(run_dir, run_dir if later else mcap)
    return code
