"""Deploying a trained policy, with no ROS: load it, act, watch the cost and the inputs.

``policy``: a policy from a checkpoint or a record's PolicyCheckpoint (safetensors, never
unpickled) with its run's normaliser and action bounds. ``safety``: the episodic-cost
monitor, the observation cost of a task, the watchdog and the fallback commands. The
policy node (``policy_node/``) is a thin rclpy adapter over these.
"""
