"""ros2 launch espo_ros train.launch.py: sim node, learner and recorder, as `espo train` does.

    ros2 launch espo_ros train.launch.py task:=SafetyHopperVelocity-v1 algo:=espo \
        num_envs:=16 epochs:=500 seed:=0 record:=true run_dir:=runs/hopper
    ros2 launch espo_ros train.launch.py resume:=runs/hopper epochs:=800

A resumed run trains on with the settings stored in its folder (config.json): only the
settings given on the command line are passed to the learner, which applies or refuses a
change as `espo train --resume` does; its record is the folder's next file (hopper_1.mcap).

All three nodes in one namespace (namespace:=/espo by default; every topic follows it, and
the learner and the recorder find the sim in their own namespace); add more sim nodes in
their own namespaces and set the learner's and the recorder's sim_namespaces to scale out.

The sim node is a managed lifecycle node (autostart false): this file configures it (the
envs are built) and, once configured, activates it (it serves; the learner waits for its
EnvSpec, published on activate), by lifecycle events as a lifecycle manager would. Only the
configure transition triggers the activation, so `ros2 lifecycle set /espo/sim_node
deactivate` by hand stays inactive.
"""

import json
from pathlib import Path

from launch import LaunchContext, LaunchDescription
from launch.actions import (
    DeclareLaunchArgument,
    EmitEvent,
    OpaqueFunction,
    RegisterEventHandler,
)
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown, matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition

from espo_ros.run.folder import new_recording_path

# The training settings: "" is "not given", so that a resumed run keeps its own (as
# `espo train --resume` does) and a new run gets NEW_RUN's.
SETTINGS = {
    "task": "safe task (espo envs); new run: SafetyHopperVelocity-v1",
    "algo": "espo, pcrpo, crpo, trpo_lag, ppo_lag, ...; new run: espo",
    "num_envs": "environments in the sim node; new run: 16",
    "epochs": "updates (on resume: the new total); new run: 500",
    "steps_per_epoch": "base sample size X; new run: 20000",
    "seed": "seed of policy and envs; new run: 0",
}
NEW_RUN = {"task": "SafetyHopperVelocity-v1", "algo": "espo", "num_envs": "16",
           "epochs": "500", "steps_per_epoch": "20000", "seed": "0"}
ARGS = {
    "namespace": ("/espo", "ROS namespace of the run's nodes and topics"),
    **{name: ("", doc) for name, doc in SETTINGS.items()},
    "run_dir": ("runs/launch", "run folder (progress.csv, checkpoints)"),
    "resume": ("", "run folder to continue from its checkpoint, with its stored settings; "
                   "a setting given here changes it, or is refused, as with espo train"),
    "record": ("true", "record the run to MCAP with recorder_node"),
    # Inside the run folder, named as rosbag2 names its files: the folder is then a bag too
    # (metadata.yaml beside it), as with `espo train`; a resumed run's is the next free one.
    "output": ("", "MCAP file of the recorder (default: RUN_DIR/NAME_N.mcap, N the next "
                   "free index)"),
}


def settings_of(context: LaunchContext, resume: str) -> tuple[dict, dict]:
    """(what the learner is given, what the sim runs): on resume the learner gets only the
    settings given here, and the sim the run's task and envs from its config.json."""
    given = {name: LaunchConfiguration(name).perform(context) for name in SETTINGS}
    given = {name: value for name, value in given.items() if value != ""}
    if not resume:
        full = {**NEW_RUN, **given}
        return full, full
    stored = json.loads((Path(resume) / "config.json").read_text())
    sim = {name: str(stored[name]) for name in ("task", "num_envs", "seed")}
    return given, {**sim, **{k: v for k, v in given.items() if k in sim}}


def typed(settings: dict) -> dict:
    """Launch arguments are strings; the nodes declare ints for these."""
    ints = ("num_envs", "epochs", "steps_per_epoch", "seed")
    return {k: int(v) if k in ints else v for k, v in settings.items()}


def nodes(context: LaunchContext) -> list:
    resume = LaunchConfiguration("resume").perform(context)
    run_dir = resume or LaunchConfiguration("run_dir").perform(context)
    output = LaunchConfiguration("output").perform(context) or str(new_recording_path(
        Path(run_dir)))
    learner_settings, sim_settings = settings_of(context, resume)
    cfg = {name: LaunchConfiguration(name) for name in ("namespace", "record")}
    sim = LifecycleNode(package="espo_ros", executable="sim_node", name="sim_node",
                        namespace=cfg["namespace"], output="screen",
                        parameters=[{**typed({k: sim_settings[k] for k in
                                              ("task", "num_envs", "seed")}),
                                     "autostart": False}])
    configure = EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(sim),
                                            transition_id=Transition.TRANSITION_CONFIGURE))
    activate = RegisterEventHandler(OnStateTransition(
        target_lifecycle_node=sim, start_state="configuring", goal_state="inactive",
        entities=[EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(sim),
                                              transition_id=Transition.TRANSITION_ACTIVATE))]))
    recorder = Node(package="espo_ros", executable="recorder_node", name="recorder_node",
                    namespace=cfg["namespace"], output="screen",
                    condition=IfCondition(cfg["record"]), parameters=[{"output": output}])
    learner = Node(package="espo_ros", executable="learner_node", name="learner_node",
                   namespace=cfg["namespace"], output="screen",
                   parameters=[{**typed(learner_settings), "run_dir": run_dir,
                                **({"resume": resume} if resume else {}),
                                "wait_for_recorder": cfg["record"]}])
    # The learner's end is the run's end: stop the sim and the recorder (SIGINT: the
    # recorder finishes its file).
    stop_all = RegisterEventHandler(OnProcessExit(target_action=learner,
                                                  on_exit=[EmitEvent(event=Shutdown())]))
    return [sim, activate, configure, recorder, learner, stop_all]


def generate_launch_description() -> LaunchDescription:
    args = [DeclareLaunchArgument(name, default_value=default, description=doc)
            for name, (default, doc) in ARGS.items()]
    return LaunchDescription([*args, OpaqueFunction(function=nodes)])
