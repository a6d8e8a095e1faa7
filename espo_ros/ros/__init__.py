"""ROS 2 adapters of the library: message conversion, QoS, the remote vector env, replay.

With the node packages, the only code that imports rclpy and espo_msgs.
"""
