"""ros2 launch espo_ros train.launch.py: sim node, learner and recorder, as `espo train` does.

    ros2 launch espo_ros train.launch.py task:=SafetyHopperVelocity-v1 algo:=espo \
        num_envs:=16 epochs:=500 seed:=0 record:=true output:=runs/hopper.mcap

All three nodes in one namespace (namespace:=/espo by default; every topic follows it, and
the learner and the recorder find the sim in their own namespace); add more sim nodes in
their own namespaces and set the learner's and the recorder's sim_namespaces to scale out.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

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
    "output": ("runs/launch.mcap", "MCAP file of the recorder"),
}


def generate_launch_description() -> LaunchDescription:
    args = [DeclareLaunchArgument(name, default_value=default, description=doc)
            for name, (default, doc) in ARGS.items()]
    cfg = {name: LaunchConfiguration(name) for name in ARGS}
    sim = Node(package="espo_ros", executable="sim_node", name="sim_node",
               namespace=cfg["namespace"], output="screen",
               parameters=[{"task": cfg["task"], "num_envs": cfg["num_envs"],
                            "seed": cfg["seed"]}])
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
    return LaunchDescription([*args, sim, recorder, learner, stop_all])
