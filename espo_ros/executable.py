"""The ``espo`` executable: stop signals held before its imports (torch, mujoco) take their
seconds, so a Ctrl-C or SIGTERM sent during start-up is kept, not lost or fatal: ``espo``
then stops before doing anything (espo_ros/cli.py)."""

from espo_ros.run.signals import hold_stop_signals


def main() -> int:
    hold_stop_signals()
    from espo_ros.cli import main as cli_main  # after the hold: its imports take seconds

    return cli_main()
