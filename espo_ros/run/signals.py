"""SIGTERM as an exception, so a run stops, checkpoints and exits 143 the way Ctrl-C does."""

from __future__ import annotations


class Terminated(KeyboardInterrupt):
    """Raised by SIGTERM where KeyboardInterrupt would be: everything that handles Ctrl-C
    handles it too, and the command can still tell it apart (exit 143, not 130)."""


def raise_terminated(signum: int, frame: object) -> None:
    raise Terminated()
