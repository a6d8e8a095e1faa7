"""Orchestration: run folders, in-process runs, the ROS process launcher, evaluation."""
