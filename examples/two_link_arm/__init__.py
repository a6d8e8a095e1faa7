"""The two-link arm example: an MJCF robot served by sim_node two ways (docs/own-robot.md).

- reach.yaml + two_link_arm.xml: the model and its task YAML (``model:=``), no Python.
- arm_env.py: the same task as a Gymnasium env that registers TwoLinkArmReachPy-v0
  (``env_module:=two_link_arm.arm_env`` with examples/ on PYTHONPATH).
"""
