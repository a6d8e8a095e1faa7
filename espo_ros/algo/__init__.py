"""The learning algorithms: one trainer, its parts, and the registry that picks them. No ROS."""
