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


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_stops_noted: list[int] = []


def _note_stop(signum: int, frame: object) -> None:
    _stops_noted.append(signum)


def hold_stop_signals() -> None:
    """SIGINT and SIGTERM only noted (:func:`stop_noted`) from here on, never acted on.

    A node executable calls this on its first line, before its imports: until then a stop
    signal would kill it by default (SIGTERM) or raise KeyboardInterrupt wherever it lands
    (SIGINT). rclpy's handlers, installed later, chain to this one, and restore it when they
    are uninstalled, so a signal in between neither kills the process nor raises. A handler
    that only notes, rather than SIG_IGN, keeps a stop sent during start-up: the node sees it
    (:func:`stop_noted`) and stops instead of serving.
    """
    if threading.current_thread() is threading.main_thread():
        for sig in STOP_SIGNALS:
            signal.signal(sig, _note_stop)


def stop_noted() -> int | None:
    """The first stop signal that arrived while held, or None."""
    return _stops_noted[0] if _stops_noted else None


def ignore_stop_signals() -> None:
    """SIGINT and SIGTERM ignored for the rest of the process: for an executable on its way
    out. Python's finalisation puts SIG_DFL back where a Python handler was set (even
    :func:`hold_stop_signals`'), so a storm that outlasts ``main`` would kill the process
    between its last line and its exit; it leaves SIG_IGN as it is."""
    if threading.current_thread() is threading.main_thread():
        for sig in STOP_SIGNALS:
            signal.signal(sig, signal.SIG_IGN)


def release_stop_signals() -> int | None:
    """Ends :func:`hold_stop_signals` for a command that handles stops itself: SIGINT raises
    KeyboardInterrupt again (:func:`take_sigint`) and SIGTERM has its default action back;
    returns the stop noted while held (the command then stops before doing anything)."""
    if threading.current_thread() is threading.main_thread():
        if signal.getsignal(signal.SIGTERM) is _note_stop:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
        take_sigint()
    return stop_noted()
