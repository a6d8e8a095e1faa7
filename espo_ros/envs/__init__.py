"""Environments: the safe tasks (Gymnasium) and the vector env the trainer steps.

No ROS, no torch.
"""

from espo_ros.envs.tasks import register_tasks

__all__ = ["register_tasks"]
