"""ROS 2 adapters of the library: message conversion, QoS, the remote vector env.

Everything under here imports rclpy and espo_msgs; the rest of espo_ros does not.
"""

import os
import sys

# The wheels' ament_index_python raises unless AMENT_PREFIX_PATH is set; the venv's own
# prefix holds every package (espo_msgs included), so nothing has to be sourced.
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
