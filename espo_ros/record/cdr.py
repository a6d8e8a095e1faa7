"""CDR bytes of ROS 2 messages without ROS: the record's own encoder (rosbags).

A :class:`CdrEncoder` holds a rosbags Typestore of ROS 2 Jazzy's standard types plus every
other type it is asked for, registered from the same ``ros2msg`` schema text the record stores
(:func:`espo_ros.record.definitions.ros2_definition_text`, the installed .msg files), so the
encoder and the file's schemas cannot disagree. Messages come in as plain field values
(:mod:`espo_ros.record.fields`); the bytes are what a ROS 2 (Fast DDS) publisher puts on the
wire and the recorder node writes: little-endian plain CDR with its 4-byte encapsulation
header, alignment padding zeroed.

    encoder = CdrEncoder()
    data = encoder.encode("espo_msgs/msg/CommandBatch", command_fields(actions, 0))
"""

from __future__ import annotations

import array
import functools
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from espo_ros.record.definitions import ros2_definition_text, schema_type_name

# rosbags' primitive names -> numpy dtypes of their sequences (rosbags packs them as bytes).
_DTYPES = {
    "bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8,
    "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
    "int64": np.int64, "uint64": np.uint64, "float32": np.float32, "float64": np.float64,
}
_SCALAR_DEFAULTS: dict[str, Any] = {"bool": False, "float32": 0.0, "float64": 0.0,
                                    "string": "", "wstring": ""}

_Convert = Callable[[Any], Any]
"""A given field value -> what rosbags serialises; called with None for the default."""


class CdrEncoder:
    """Plain field values -> CDR bytes, for any message type whose .msg file is installed.

    Args:
        share_dirs: extra ``<prefix>/share`` dirs searched for .msg files before the ament
            index (as :class:`espo_ros.record.writer.RunRecorder` takes them).
    """

    def __init__(self, share_dirs: list[str] | None = None) -> None:
        self._store = get_typestore(Stores.ROS2_JAZZY)
        self._share_dirs = list(share_dirs or [])
        self._plans: dict[str, tuple[type, dict[str, _Convert]]] = {}

    def _type(self, type_name: str) -> str:
        """``pkg/msg/Type`` of ``type_name``, registered from its .msg text if new."""
        name = schema_type_name(type_name)
        if name not in self._store.fielddefs:
            text = ros2_definition_text(name, self._share_dirs)
            # Dependencies come along; rosbags refuses one that differs from Jazzy's own.
            self._store.register(get_types_from_msg(text, name))
        return name

    def type_hash(self, type_name: str) -> str:
        """The REP-2011 type hash (``RIHS01_...``), as rclpy reports ``topic_type_hash``."""
        return self._store.hash_rihs01(self._type(type_name))

    def message(self, type_name: str, fields: Mapping[str, Any] | None = None) -> Any:
        """The rosbags message object of ``fields`` (left-out fields get their defaults).

        Raises:
            ValueError: a field name the type does not have (the valid ones are listed).
        """
        return self._message(self._type(type_name), fields or {})

    def _message(self, name: str, fields: Mapping[str, Any]) -> Any:
        cls, plan = self._plan(name)
        if not plan.keys() >= fields.keys():
            unknown = sorted(set(fields) - set(plan))
            raise ValueError(f"{name} has no field(s) {', '.join(unknown)}; "
                             f"its fields: {', '.join(plan)}")
        return cls(**{field: convert(fields.get(field)) for field, convert in plan.items()})

    def encode(self, type_name: str, fields: Mapping[str, Any] | None = None) -> bytes:
        """CDR bytes (encapsulation header included) of a ``type_name`` with ``fields``."""
        name = self._type(type_name)
        return bytes(self._store.serialize_cdr(self._message(name, fields or {}), name,
                                               little_endian=True))

    def _nested(self, name: str, value: Any) -> Any:
        """A nested message from its fields (a dict, or None for the default) or as given."""
        if value is None or isinstance(value, Mapping):
            return self._message(name, value or {})
        return value  # already a rosbags message

    # -- how each field is built, once per type --------------------------------------------
    def _plan(self, name: str) -> tuple[type, dict[str, _Convert]]:
        if name not in self._plans:
            _, fielddefs = self._store.fielddefs[name]
            plan = {field: self._converter(desc) for field, desc in fielddefs}
            self._plans[name] = (self._store.types[name], plan)
        return self._plans[name]

    def _converter(self, desc: tuple) -> _Convert:
        kind = desc[0]
        if kind == Nodetype.NAME:
            return functools.partial(self._nested, desc[1])
        if kind == Nodetype.BASE:
            default = _SCALAR_DEFAULTS.get(desc[1][0], 0)
            return lambda v: default if v is None else v
        (subkind, sub), length = desc[1]
        fixed = length if kind == Nodetype.ARRAY else 0
        if subkind == Nodetype.NAME:
            return lambda v: [self._nested(sub, x) for x in ([None] * fixed if v is None else v)]
        if sub[0] in ("string", "wstring"):
            return lambda v: [""] * fixed if v is None else list(v)
        dtype = np.dtype(_DTYPES[sub[0]])

        def convert(v: Any) -> np.ndarray:
            if type(v) is array.array and v.typecode == dtype.char:
                return np.frombuffer(v, dtype=dtype)  # the builders' buffers: no copy
            if v is None:
                return np.zeros(fixed, dtype=dtype)
            return np.ascontiguousarray(v, dtype=dtype).reshape(-1)
        return convert
