"""ros2 launch espo_ros train.launch.py: sim node, learner and recorder, as `espo train` does.

    ros2 launch espo_ros train.launch.py task:=SafetyHopperVelocity-v1 algo:=espo \
        num_envs:=16 epochs:=500 seed:=0 record:=true \
        run_dir:=runs/hopper output:=runs/hopper/hopper_0.mcap

All three nodes in one namespace (namespace:=/espo by default; every topic follows it, and
the learner and the recorder find the sim in their own namespace); add more sim nodes in
their own namespaces and set the learner's and the recorder's sim_namespaces to scale out.

The sim node is a managed lifecycle node (autostart false): this file configures it (the
envs are built) and, once configured, activates it (it serves; the learner waits for its
EnvSpec, published on activate), by lifecycle events as a lifecycle manager would. Only the
configure transition triggers the activation, so `ros2 lifecycle set /espo/sim_node
deactivate` by hand stays inactive.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown, matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition

ARGS = {
    "namespace": ("/espo", "ROS namespace of the run's nodes and topics"),
    "task": ("SafetyHopperVelocity-v1", "safe task (espo envs)"),
    "algo": ("espo", "espo, pcrpo, crpo, trpo_lag, ppo_lag, espo_trpo_lag, espo_crpo"),
    "num_envs": ("16", "environments in the sim node"),
    "epochs": ("500", "updates"),
    "steps_per_epoch": ("20000", "base sample size X"),
    "seed": ("0", "seed of policy and envs"),
    "run_dir": ("runs/launch", "run folder (progress.csv, checkpoints)"),
    "record": ("true", "record the run to MCAP with recorder_node"),
    # Inside run_dir, named as rosbag2 names its files: the run folder is then a bag too
    # (metadata.yaml beside it), as with `espo train`.
    "output": ("runs/launch/launch_0.mcap", "MCAP file of the recorder (RUN_DIR/NAME_0.mcap)"),
}


def generate_launch_description() -> LaunchDescription:
    args = [DeclareLaunchArgument(name, default_value=default, description=doc)
            for name, (default, doc) in ARGS.items()]
    cfg = {name: LaunchConfiguration(name) for name in ARGS}
    sim = LifecycleNode(package="espo_ros", executable="sim_node", name="sim_node",
                        namespace=cfg["namespace"], output="screen",
                        parameters=[{"task": cfg["task"], "num_envs": cfg["num_envs"],
                                     "seed": cfg["seed"], "autostart": False}])
    configure = EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(sim),
                                            transition_id=Transition.TRANSITION_CONFIGURE))
    activate = RegisterEventHandler(OnStateTransition(
        target_lifecycle_node=sim, start_state="configuring", goal_state="inactive",
        entities=[EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(sim),
                                              transition_id=Transition.TRANSITION_ACTIVATE))]))
    recorder = Node(package="espo_ros", executable="recorder_node", name="recorder_node",
                    namespace=cfg["namespace"], output="screen",
                    condition=IfCondition(cfg["record"]),
                    parameters=[{"output": cfg["output"]}])
    learner = Node(package="espo_ros", executable="learner_node", name="learner_node",
                   namespace=cfg["namespace"], output="screen",
                   parameters=[{"task": cfg["task"], "algo": cfg["algo"],
                                "num_envs": cfg["num_envs"], "epochs": cfg["epochs"],
                                "steps_per_epoch": cfg["steps_per_epoch"],
                                "seed": cfg["seed"], "run_dir": cfg["run_dir"],
                                "wait_for_recorder": cfg["record"]}])
    # The learner's end is the run's end: stop the sim and the recorder (SIGINT: the
    # recorder finishes its file).
    stop_all = RegisterEventHandler(OnProcessExit(target_action=learner,
                                                  on_exit=[EmitEvent(event=Shutdown())]))
    return LaunchDescription([*args, sim, activate, configure, recorder, learner, stop_all])
