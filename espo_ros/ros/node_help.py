"""`--help` for the node executables (rclpy itself has none before the node exists)."""

from __future__ import annotations

import argparse
import re

from rcl_interfaces.msg import ParameterDescriptor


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


_TYPE_WORDS = {
    "BOOL": "a boolean (true or false)", "INTEGER": "an integer",
    "DOUBLE": "a floating-point number", "STRING": "a string",
    "BYTE_ARRAY": "a list of bytes", "BOOL_ARRAY": "a list of booleans",
    "INTEGER_ARRAY": "a list of integers", "DOUBLE_ARRAY": "a list of floating-point numbers",
    "STRING_ARRAY": "a list of strings", "NOT_SET": "no value",
}
_WRONG_TYPE = re.compile(r"Trying to set parameter '(?P<name>[^']*)' to '(?P<value>.*)' of type "
                         r"'(?P<got>\w+)', expecting type '(?:Type\.)?(?P<want>\w+)'", re.S)
_BAD_VALUE = re.compile(r"Invalid parameter value \((?P<value>.*)\) for parameter\. Reason: "
                        r"(?P<reason>.*): (?P<name>[^:]*)$", re.S)
_OUT_OF_RANGE = re.compile(r"out of range\.? Min: (?P<lo>\S+), Max: (?P<hi>\S+), value")


def parameter_error(err: Exception) -> str:
    """One line for an rclpy parameter exception raised by ``declare_parameter``.

    rclpy's InvalidParameterType/ValueException carry only a message, so it is parsed here
    into "parameter NAME:=VALUE is ...; expected ..."; an unknown form is kept, on one line.
    """
    text = str(err)
    if m := _WRONG_TYPE.search(text):
        name, value, got, want = m["name"], m["value"], m["got"], m["want"]
        hint = f" (write {value}.0)" if (got, want) == ("INTEGER", "DOUBLE") else ""
        line = (f"parameter {name}:={value} is {_TYPE_WORDS.get(got, got)}; expected "
                f"{_TYPE_WORDS.get(want, want)}{hint}")
    elif m := _BAD_VALUE.search(text):
        name, value, reason = m["name"], m["value"], m["reason"]
        if r := _OUT_OF_RANGE.search(reason):
            line = (f"parameter {name}:={value} is out of range; expected {r['lo']} <= {name} "
                    f"<= {r['hi']}")
        else:
            line = f"parameter {name}:={value} is invalid: {reason}"
    else:
        line = f"parameter error: {text}"
    return " ".join(line.split())  # values and reasons may hold newlines: keep one line


def declare_seconds(node, name: str, default: float, description: str, low: float,
                    high: float) -> float:
    """A read-only duration parameter that takes an integer too ("step_timeout:=5" is 5.0),
    checked to ``low <= value <= high`` (NaN fails) with a one-line ValueError."""
    return declare_number(node, name, default, description, low, high, "s", "seconds")


def declare_number(node, name: str, default: float, description: str, low: float,
                   high: float, unit: str, what: str) -> float:
    """A read-only float parameter in ``unit`` (``what``: its words in the error) that
    takes an integer too, checked as declare_seconds checks a duration."""
    node.declare_parameter(name, float(default), ParameterDescriptor(
        description=f"{description} ({low:g} to {high:g} {unit})".replace(" )", ")"),
        read_only=True, dynamic_typing=True))
    value = node.get_parameter(name).value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
        raise ValueError(f"parameter {name}:={value} is invalid; expected a number of {what}, "
                         f"{low:g} <= {name} <= {high:g}")
    return float(value)
