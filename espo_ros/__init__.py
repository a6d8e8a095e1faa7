"""espo_ros: safe RL (ESPO) on ROS 2 Jazzy. Importing it registers the safe tasks."""

from espo_ros.tasks import register_tasks

register_tasks()

__version__ = "0.1.0"
