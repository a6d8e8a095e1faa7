"""The recorder_node executable: stop signals held before the node's imports (torch, rclpy)
take their seconds, so a stop sent during start-up neither kills it nor raises."""

from espo_ros.run.signals import hold_stop_signals


def main() -> int:
    hold_stop_signals()
    # After the hold: the node's imports take seconds.
    from recorder_node.recorder_node import main as node_main

    return node_main()
