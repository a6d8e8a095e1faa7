"""The one entry of every node executable: start rclpy, serve, map errors to exit codes, stop.

A node's ``main`` is ``return node_main(NodeEntry(...), serve, args)``. ``serve(run)`` builds
the node (``run.node = ...``), serves until it is done and may return an exit code; the rest
is here, the same for every node: the float kernels pinned, ``--help``, ``rclpy.init``, the
one-line ``NAME: error: ...`` messages and their exit codes (espo_ros.contract), a stop
signal as a clean stop (exit 0), and the teardown (``NodeEntry.tear_down``). Where a node
differs (the learner's own signal handling, the recorder finishing its file), its NodeEntry
says so.
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import rclpy
import rclpy.signals
from rclpy.exceptions import ParameterException
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from espo_ros.contract import EXIT_OK, EXIT_USAGE
from espo_ros.float_kernels import pin_float_kernels
from espo_ros.ros.node_help import parameter_error, print_help_if_asked
from espo_ros.ros.spinning import BackgroundSpinner, join_signal_handling
from espo_ros.run.signals import ignore_stop_signals, stop_noted, take_sigint

ErrorTypes = type[Exception] | tuple[type[Exception], ...]


class NodeRun:
    """One run of a node executable: what ``serve`` built, for the stop check and teardown."""

    def __init__(self) -> None:
        self.node: Node | None = None
        self.executor: Executor | None = None
        self.spinner: BackgroundSpinner | None = None


def destroy_and_shut_down(run: NodeRun, code: int) -> int:
    """The plain teardown: the node destroyed, then the context shut down."""
    if run.node is not None:
        run.node.destroy_node()
    rclpy.try_shutdown()
    return code


def join_then_destroy(run: NodeRun, code: int) -> int:
    """rclpy's signal thread joined first (spinning.join_signal_handling), then the plain
    teardown: for a node that leaves the stop signals to rclpy's handlers."""
    join_signal_handling()
    return destroy_and_shut_down(run, code)


@dataclass(frozen=True)
class NodeEntry:
    """How one node executable starts, reports an error and stops."""

    name: str
    """The executable's (and node's) name: --help's program, its error lines' prefix."""
    doc: str | None
    """--help's text: the node module's docstring."""
    parameters: Sequence[str]
    """The parameter names --help lists."""
    errors: Sequence[tuple[ErrorTypes, int]] = ()
    """Exceptions printed as one ``NAME: error: ...`` line with this exit code, unless they
    are the stop. ValueError and rclpy's ParameterException (a bad parameter) are EXIT_USAGE
    for every node, even after a stop signal."""
    stop_errors: ErrorTypes = Exception
    """What a stop signal that shut the context down makes the node's code raise once the
    node exists, or while it is built: a stop (exit 0), not a crash. rclpy's executor checks
    ``context.ok()``, then builds its wait set, which raises RCLError "the given context is
    not valid" when a stop signal came in between (tests/test_stop_races.py); a node built
    on a context shut down meanwhile raises RCLError "context is invalid"."""
    own_signals: bool = False
    """SIGINT and SIGTERM raise KeyboardInterrupt where the node's code runs, with the
    context still valid (rclpy's handlers are off), so the node can still publish its last
    messages; SIGINT also where it was inherited as ignored (run/signals.take_sigint)."""
    tear_down: Callable[[NodeRun, int], int] = join_then_destroy
    """Frees what ``serve`` built, on every path; returns the exit code (it may change it)."""


def node_main(entry: NodeEntry, serve: Callable[[NodeRun], int | None],
              args: list[str] | None = None) -> int:
    """A node executable's main: ``--help``, or the node served until it stops; its exit code."""
    pin_float_kernels()  # before torch runs its first operation
    argv = sys.argv if args is None else args
    if print_help_if_asked(argv, entry.name, entry.doc, entry.parameters):
        return EXIT_OK
    return serve_node(entry, serve, argv)


def serve_node(entry: NodeEntry, serve: Callable[[NodeRun], int | None],
               argv: list[str]) -> int:
    """rclpy started with ``argv``, ``serve`` run, its errors mapped to exit codes, then the
    teardown; for an executable that parses its own arguments first (sim_bridge)."""
    run = NodeRun()
    code = EXIT_OK
    try:
        start_rclpy(argv, entry.own_signals)
        if stop_noted() is None:  # else a stop came during start-up: stop, do not serve
            code = serve(run) or EXIT_OK
    except (KeyboardInterrupt, ExternalShutdownException):
        code = EXIT_OK
    except SystemExit as exc:  # the node's own stop (the sim's idle_timeout)
        if exc.code is not None and not isinstance(exc.code, int):
            raise
        code = exc.code or EXIT_OK
    except Exception as err:
        code = error_code(entry, run, err)
    finally:
        if entry.own_signals:  # a second Ctrl-C must not cut the teardown short
            ignore_stop_signals()
        code = entry.tear_down(run, code)
        ignore_stop_signals()  # also where rclpy's teardown put this node's first handler back
    return code


def start_rclpy(argv: list[str], own_signals: bool) -> None:
    """rclpy.init with rclpy's stop-signal handlers, or with the node's own (see
    NodeEntry.own_signals)."""
    if not own_signals:
        rclpy.init(args=argv)
        return
    rclpy.init(args=argv, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    take_sigint()  # also when inherited as ignored (a launch started in a script's background)


def error_code(entry: NodeEntry, run: NodeRun, err: Exception) -> int:
    """The exit code of an exception out of ``serve``, its one line printed; raises ``err``
    again where it is a crash (a traceback is what finds its cause)."""
    if isinstance(err, ValueError):  # a bad parameter (autostart: configure failed)
        return print_error(entry, str(err), EXIT_USAGE)
    if isinstance(err, ParameterException):  # a -p value rclpy refuses (type, range)
        return print_error(entry, parameter_error(err), EXIT_USAGE)
    # A stop signal shut the context down under the node's code: inside serve, or while the
    # node was being built (rclpy's handlers chain to the hold, so the stop is noted).
    stopped = run.node is not None or stop_noted() is not None
    if stopped and not rclpy.ok() and isinstance(err, entry.stop_errors):
        return EXIT_OK
    for types, code in entry.errors:
        if isinstance(err, types):
            # rcl spreads its messages over several lines: the error is one.
            text = " ".join(str(err).split()) if isinstance(err, _rclpy.RCLError) else str(err)
            return print_error(entry, text, code)
    raise err


def print_error(entry: NodeEntry, text: str, code: int) -> int:
    print(f"{entry.name}: error: {text}", file=sys.stderr, flush=True)
    return code
