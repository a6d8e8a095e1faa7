"""The lockstep messages' CDR bytes, read and written in Python: cheaper than rclpy's way.

rclpy's deserialize_message decodes the bytes in C, then builds the message through its
Python constructor and property setters (a Header, a Time, an array.array per field), and
publishing a message converts it all back to C first. Here the bytes are read straight into
a message's slots (struct, array.array.frombytes), and written from the field values of
espo_ros.record.fields for a raw publish, on a plan made once per type from its rosidl field
types, so a change of the .msg files is followed. Measured (thread CPU, bench/results/
round_trip.md): CommandBatch decode 24 -> 11 us, StepBatch decode 68 -> 51 us, StepBatch
built and serialised 69 -> 36 us (N = 1). The result of ``deserialize`` is the genuine
message class, equal to rclpy's; ``serialize`` writes what the record's CdrEncoder writes
(tests/test_fast_cdr.py). Types with fields the plan does not cover (fixed arrays, wide
strings, sequences of messages) go to rclpy.
"""

from __future__ import annotations

import array
import math
import struct
from typing import Any

import numpy as np
from rclpy.serialization import deserialize_message

# rosidl primitive -> (struct code, size); CDR aligns each to its size (at most 8).
_PRIMITIVES = {
    "boolean": ("?", 1), "octet": ("B", 1), "char": ("B", 1), "int8": ("b", 1),
    "uint8": ("B", 1), "int16": ("h", 2), "uint16": ("H", 2), "int32": ("i", 4),
    "uint32": ("I", 4), "int64": ("q", 8), "uint64": ("Q", 8), "float": ("f", 4),
    "double": ("d", 8),
}
# The array.array type codes the generated classes keep sequences of these in (the rest,
# boolean and char, are lists).
_ARRAY_CODES = {"int8": "b", "uint8": "B", "octet": "B", "int16": "h", "uint16": "H",
                "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q", "float": "f",
                "double": "d"}
_U32 = struct.Struct("<I")
_PLANS: dict[type, list | None] = {}


class _Unsupported(Exception):
    pass


def _plan(cls: type) -> list | None:
    if cls in _PLANS:
        return _PLANS[cls]
    try:
        names = ["_" + name for name in cls.get_fields_and_field_types()]
        if len(names) != len(cls.SLOT_TYPES) or not set(names) <= set(cls.__slots__):
            raise _Unsupported(cls.__name__)
        plan = [(name,) + _field(kind) for name, kind in zip(names, cls.SLOT_TYPES)]
        if "_check_fields" in cls.__slots__:
            plan.insert(0, ("_check_fields", "const", False))
    except _Unsupported:
        plan = None
    _PLANS[cls] = plan
    return plan


def _field(kind: Any) -> tuple:
    tname = type(kind).__name__
    if tname == "BasicType":
        code, size = _PRIMITIVES[kind.typename]
        return ("prim", struct.Struct("<" + code), size)
    if tname == "UnboundedString":
        return ("str",)
    if tname == "UnboundedSequence" and type(kind.value_type).__name__ == "BasicType":
        prim = kind.value_type.typename
        size = _PRIMITIVES[prim][1]
        return ("seq", _ARRAY_CODES.get(prim), size)
    if tname == "NamespacedType":
        module = __import__(".".join(kind.namespaces), fromlist=[kind.name])
        nested = getattr(module, kind.name)
        if _plan(nested) is None:
            raise _Unsupported(kind.name)
        return ("msg", nested)
    raise _Unsupported(tname)


def _read(cls: type, plan: list, data: bytes, o: int, end: int) -> tuple[Any, int]:
    """(message, offset after it); offsets count from the CDR payload (after 4 bytes)."""
    msg = cls.__new__(cls)
    setattr_ = object.__setattr__
    for field in plan:
        name, how = field[0], field[1]
        if how == "const":
            setattr_(msg, name, field[2])
        elif how == "prim":
            size = field[3]
            o = (o + size - 1) & -size if size > 1 else o
            if o + size > end:
                raise ValueError("CDR data ends inside a field")
            setattr_(msg, name, field[2].unpack_from(data, 4 + o)[0])
            o += size
        elif how == "str":
            o = (o + 3) & -4
            if o + 4 > end:
                raise ValueError("CDR data ends inside a string length")
            (n,) = _U32.unpack_from(data, 4 + o)
            o += 4
            if n == 0 or o + n > end:
                raise ValueError("bad CDR string length")
            setattr_(msg, name, data[4 + o:4 + o + n - 1].decode())
            o += n
        elif how == "seq":
            o = (o + 3) & -4
            if o + 4 > end:
                raise ValueError("CDR data ends inside a sequence length")
            (n,) = _U32.unpack_from(data, 4 + o)
            o += 4
            code, size = field[2], field[3]
            if n and size > 1:
                o = (o + size - 1) & -size
            if o + n * size > end:
                raise ValueError("bad CDR sequence length")
            raw = data[4 + o:4 + o + n * size]
            if code is None:  # boolean (and char): a list
                value = [b != 0 for b in raw]
            else:
                value = array.array(code)
                value.frombytes(raw)
            setattr_(msg, name, value)
            o += n * size
        else:
            nested = field[2]
            value, o = _read(nested, _PLANS[nested], data, o, end)
            setattr_(msg, name, value)
    return msg, o


def deserialize(data: bytes, cls: type) -> Any:
    """The message ``cls`` of its CDR bytes (little-endian plain CDR, as Fast DDS sends).

    Raises ValueError (or struct.error) on bytes that are not one, as rclpy raises."""
    plan = _plan(cls)
    if plan is None or data[:2] != b"\x00\x01":  # other types, big-endian: rclpy decides
        return deserialize_message(data, cls)
    msg, _ = _read(cls, plan, data, 0, len(data) - 4)
    return msg


_ZEROS = bytes(8)


def _write(plan: list, fields: Any, out: bytearray) -> None:
    """Appends the CDR of ``fields`` (a field dict, or a message) to ``out``."""
    is_dict = isinstance(fields, dict)
    for field in plan:
        name, how = field[0], field[1]
        if how == "const":
            continue
        value = fields.get(name[1:]) if is_dict else getattr(fields, name[1:], None)
        if how == "prim":
            size = field[3]
            if size > 1:
                out += _ZEROS[:-(len(out) - 4) % size]
            out += field[2].pack(value or 0)
        elif how == "str":
            out += _ZEROS[:-(len(out) - 4) % 4]
            raw = (value or "").encode()
            out += _U32.pack(len(raw) + 1)
            out += raw
            out.append(0)
        elif how == "seq":
            out += _ZEROS[:-(len(out) - 4) % 4]
            code, size = field[2], field[3]
            if value is None:
                value = ()
            out += _U32.pack(len(value))
            if size > 1 and len(value):
                out += _ZEROS[:-(len(out) - 4) % size]
            if code is None:
                out += bytes(map(bool, value))
            elif type(value) is array.array and value.typecode == code:
                out += value
            else:
                out += array.array(code, value)
        else:
            _write(_PLANS[field[2]], {} if value is None else value, out)


def serialize(cls: type, fields: Any) -> bytes:
    """The CDR bytes of message ``cls`` with ``fields`` (espo_ros.record.fields values, a
    nested dict for the header; left-out fields get their defaults), as a publisher puts
    them on the wire (padding zeroed, as the record's CdrEncoder writes them): publishing
    them raw skips building the message in Python and converting it in C.

    Raises TypeError for a type the plan does not cover (build the message instead)."""
    plan = _plan(cls)
    if plan is None:
        raise TypeError(f"{cls.__name__} has fields fast_cdr does not write: build the "
                        "message and publish it instead")
    out = bytearray(b"\x00\x01\x00\x00")
    _write(plan, fields, out)
    return bytes(out)


_SMALL = 2048  # below this many values, Python's sum beats numpy's per-call overhead


def all_finite(values: Any) -> bool:
    """Whether every float64 of ``values`` (an array.array('d') of a message) is finite.

    A NaN or inf makes the sum non-finite, so a finite sum proves them all finite (exactly);
    only a non-finite sum (a bad value, or finite values overflowing) asks numpy. At the
    sizes of one step ~10x cheaper than numpy, whose per-call overhead dominates there."""
    if len(values) <= _SMALL and math.isfinite(sum(values)):
        return True
    return bool(np.all(np.isfinite(np.frombuffer(values, dtype=np.float64))))
