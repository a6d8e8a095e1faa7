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

With sim:=true a sim_node plays the robot (docs/policy-node.md, section 2): started managed
in sim_namespace with one env of sim_task, configured and activated the same way; then run
`python -m policy_node.sim_bridge`. Only a configure triggers an activation, so a node
deactivated by hand (`ros2 lifecycle set ... deactivate`) stays inactive.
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
    "sim": ("false", "also start a sim_node that plays the robot (managed, like the policy)"),
    "sim_namespace": ("/espo", "ROS namespace of that sim_node"),
    "sim_task": ("SafetyHopperVelocity-v1", "the task that sim_node runs"),
    "observation": ("observation", "topic the observations come on (remapping)"),
    "action": ("action", "topic the actions go to (remapping)"),
    "cost": ("cost", "per-step cost topic, cost_source topic (remapping)"),
    "episode_cost": ("episode_cost", "running episodic cost topic (remapping)"),
}


def managed(node: LifecycleNode, condition: IfCondition) -> list:
    """Configure ``node`` now and activate it once configured (lifecycle events)."""
    def change(transition_id: int, **kwargs) -> EmitEvent:
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                           transition_id=transition_id), **kwargs)

    return [RegisterEventHandler(OnStateTransition(
                target_lifecycle_node=node, start_state="configuring", goal_state="inactive",
                entities=[change(Transition.TRANSITION_ACTIVATE)]), condition=condition),
            change(Transition.TRANSITION_CONFIGURE, condition=condition)]


def generate_launch_description() -> LaunchDescription:
    args = [DeclareLaunchArgument(name, default_value=default, description=doc)
            for name, (default, doc) in ARGS.items()]
    cfg = {name: LaunchConfiguration(name) for name in ARGS}
    node = LifecycleNode(package="espo_ros", executable="policy_node", name="policy_node",
                         namespace=cfg["namespace"], output="screen",
                         parameters=[cfg["params_file"]],
                         remappings=[(topic, cfg[topic]) for topic in
                                     ("observation", "action", "cost", "episode_cost")])
    sim = LifecycleNode(package="espo_ros", executable="sim_node", name="sim_node",
                        namespace=cfg["sim_namespace"], output="screen",
                        condition=IfCondition(cfg["sim"]),
                        parameters=[{"task": cfg["sim_task"], "num_envs": 1,
                                     "autostart": False}])
    # With sim:=false the sim's events reach no node (its action never ran): they are no-ops.
    activate = IfCondition(cfg["activate"])
    return LaunchDescription([*args, node, *managed(node, activate), sim,
                              *managed(sim, activate)])
