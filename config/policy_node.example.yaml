# policy_node parameters: a Hopper policy driving a robot (or sim_bridge) that publishes
# sensor_msgs/JointState. Every parameter is listed with its default unless noted;
# `ros2 param describe /policy_node <name>` prints its description and range.
#   ros2 run espo_ros policy_node --ros-args --params-file policy_node.example.yaml \
#       -p policy_file:=runs/hopper.mcap
#   ros2 launch espo_ros policy.launch.py params_file:=policy_node.example.yaml
/**/policy_node:
  ros__parameters:
    # What to load at configure: a record (.mcap: its last PolicyCheckpoint, or the one of
    # policy_epoch), a checkpoint (.safetensors) or a run folder. Safetensors only.
    policy_file: ""
    policy_epoch: -1
    obs_dim: 11                    # declared sizes: configure fails if the policy's differ
    act_dim: 3                     # (0: take the policy's)
    # Observations: std_msgs/Float64MultiArray ("array") or sensor_msgs/JointState.
    input_type: joint_state
    # The Hopper's observation: positions of all joints but rootx, then every velocity
    # (python -m policy_node.sim_bridge prints this list for a task). For the common case use
    # joint_names plus joint_fields (all positions, then all velocities) instead.
    joint_layout: [rootz/position, rooty/position, thigh_joint/position, leg_joint/position,
                   foot_joint/position, rootx/velocity, rootz/velocity, rooty/velocity,
                   thigh_joint/velocity, leg_joint/velocity, foot_joint/velocity]
    joint_fields: [position, velocity]
    observation_topic: observation   # or remap: -r observation:=/joint_states
    observation_reliability: reliable  # best_effort for sensor-data drivers
    action_topic: action             # std_msgs/Float64MultiArray
    trajectory_topic: ""             # e.g. joint_trajectory: also a JointTrajectory
    trajectory_field: effort         # positions, velocities, accelerations or effort
    trajectory_time_from_start: 0.02
    action_joint_names: [thigh_joint, leg_joint, foot_joint]
    deterministic: true              # mean action; false: sampled with seed
    seed: 0
    # Watchdog: no valid observation for this long -> hold_mode command once (0: off).
    observation_timeout: 0.5
    hold_mode: hold                  # hold (last command) or zero; also sent on deactivate
    # Safety monitor: the per-step cost from cost_topic (std_msgs/Float64) or the task's
    # own cost of each observation; WARN on /diagnostics from warn_fraction of the limit,
    # ERROR above it; then cost_fallback for the rest of the episode.
    cost_source: observation         # none, topic or observation
    cost_topic: cost
    episode_cost_topic: episode_cost
    cost_limit: -1.0                 # -1: the run's own limit (25 for the Hopper)
    warn_fraction: 0.8
    episode_steps: 1000
    cost_fallback: none              # none, hold, zero or safe_policy
    safe_policy_file: ""             # with cost_fallback safe_policy
    autostart: false                 # true: configure and activate at start (unmanaged)
