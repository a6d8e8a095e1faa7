"""`--help` for the node executables (rclpy itself has none before the node exists)."""

from __future__ import annotations

import argparse


def print_help_if_asked(argv: list[str], prog: str, doc: str | None,
                        parameters: list[str]) -> bool:
    """Prints the node's doc and its parameter names when -h/--help is among ``argv``."""
    if not any(a in ("-h", "--help") for a in argv[1:]):
        return False
    argparse.ArgumentParser(
        prog=prog, description=doc, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="parameters (--ros-args -p NAME:=VALUE or --params-file FILE): "
               + ", ".join(parameters)).print_help()
    return True
