"""ros2 launch espo_ros policy.launch.py: policy_node alone, as a managed lifecycle node.

    ros2 launch espo_ros policy.launch.py params_file:=my_robot.yaml \
        observation:=/joint_states action:=/effort_controller/commands

The node starts unconfigured; with activate:=true (the default) this launch file configures
it and, once it is inactive, activates it (lifecycle events, as a lifecycle manager would).
Its topics are relative names, remapped here: observation, action, cost, episode_cost
(and trajectory_topic if set in the params file). params_file defaults to the installed
config/policy_node.example.yaml, whose policy_file is empty: set yours in your copy (a
parameter may also be set with `ros2 param set` while the node is unconfigured, then
`ros2 lifecycle set /policy_node configure`, with activate:=false).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.conditions import IfCondition
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import LifecycleNode
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from launch_ros.substitutions import FindPackageShare
from lifecycle_msgs.msg import Transition

ARGS = {
    "namespace": ("/", "ROS namespace of the node"),
    "params_file": (PathJoinSubstitution([FindPackageShare("espo_ros"), "config",
                                          "policy_node.example.yaml"]),
                    "policy_node parameters (YAML, ros__parameters)"),
    "activate": ("true", "configure and activate at launch"),
    "observation": ("observation", "topic the observations come on (remapping)"),
    "action": ("action", "topic the actions go to (remapping)"),
    "cost": ("cost", "per-step cost topic, cost_source topic (remapping)"),
    "episode_cost": ("episode_cost", "running episodic cost topic (remapping)"),
}


def generate_launch_description() -> LaunchDescription:
    args = [DeclareLaunchArgument(name, default_value=default, description=doc)
            for name, (default, doc) in ARGS.items()]
    cfg = {name: LaunchConfiguration(name) for name in ARGS}
    node = LifecycleNode(package="espo_ros", executable="policy_node", name="policy_node",
                         namespace=cfg["namespace"], output="screen",
                         parameters=[cfg["params_file"]],
                         remappings=[(topic, cfg[topic]) for topic in
                                     ("observation", "action", "cost", "episode_cost")])
    configure = EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                            transition_id=Transition.TRANSITION_CONFIGURE),
                          condition=IfCondition(cfg["activate"]))
    activate = RegisterEventHandler(OnStateTransition(
        target_lifecycle_node=node, goal_state="inactive",
        entities=[EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                              transition_id=Transition.TRANSITION_ACTIVATE))]),
        condition=IfCondition(cfg["activate"]))
    return LaunchDescription([*args, node, activate, configure])
