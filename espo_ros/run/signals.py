"""Stop signals as exceptions: SIGTERM stops, checkpoints and exits 143 the way Ctrl-C
(SIGINT, 130) does, and SIGINT is taken even where it was inherited as ignored."""

from __future__ import annotations

import signal
import threading


class Terminated(KeyboardInterrupt):
    """Raised by SIGTERM where KeyboardInterrupt would be: everything that handles Ctrl-C
    handles it too, and the command can still tell it apart (exit 143, not 130)."""


def raise_terminated(signum: int, frame: object) -> None:
    raise Terminated()


def take_sigint() -> None:
    """Ctrl-C / SIGINT raises KeyboardInterrupt even where it was inherited as ignored.

    A command started in the background of a non-interactive shell (`cmd &` in a script, a
    CI runner, nohup) inherits SIGINT as SIG_IGN, and Python then leaves it ignored: the
    run would train on through every SIGINT that ros2 launch, a supervisor or `kill -INT`
    sends (rclpy nodes with their own handler stop; this restores the same for ours).
    Only from the main thread, where handlers can be set.
    """
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
