"""The run session protocol, ROS-free: session ids, the run key, and message MACs.

A learner opens a session with its sims at reset (a random 64-bit id); every command and
every answer carries it, and a sim leased to one session executes no other session's command.
With a run key (a 0600 file only the run's processes can read) every command, answer and
reset is signed with HMAC-SHA256 over its content, so a participant without the key cannot
steer a run, and an old message replayed is refused by session and step index. The MAC
authenticates; it does not hide anything (DDS carries the content in the clear).

What is signed is a canonical encoding of a message's fields (every field but ``mac`` and
the header's ``frame_id``), in the order of the ``*_SIGNED`` tuples: each scalar as a typed
fixed-size value, each array or string length-prefixed. The same bytes come out of a dict
of :mod:`espo_ros.record.fields` values (the sender) and of a received rclpy message (the
receiver), so no message is serialised twice. The tuples are read from the interface
definitions (:func:`signed_fields`), so a field added to a .msg file is signed.
"""

from __future__ import annotations

import array
import hashlib
import hmac
import math
import os
import secrets
import stat
import struct
from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from espo_ros.contract import (
    COMMAND_BATCH_TYPE,
    ENV_SPEC_TYPE,
    POLICY_CHECKPOINT_TYPE,
    RESET_TYPE,
    RUN_INFO_TYPE,
    STEP_BATCH_TYPE,
    UPDATE_STATS_TYPE,
)
from espo_ros.wire.schema import field_names

KEY_BYTES = 32
MAC_BYTES = 32  # HMAC-SHA256
NO_SESSION = 0
LEASED = "leased to session"
"""How a sim's refusal of a reset begins while another session holds its lease."""
"""The session id of a message from outside any session (in-process records, old tools)."""

_STAMP = ("header.stamp.sec", "header.stamp.nanosec")


def signed_fields(type_name: str, lead: tuple[str, ...],
                  share_dirs: Sequence[str] = ()) -> tuple[str, ...]:
    """What a MAC of ``type_name`` covers, in order: the ``lead`` fields, the header's stamp
    (if it has a header), then every other field of its definition in definition order but
    ``mac``.

    The lead is each kind's own order, fixed so that the MAC bytes stay those of the peers
    already deployed; every field after it follows the .msg file.

    Raises:
        ValueError: a lead field the definition does not have.
    """
    names = field_names(type_name, share_dirs)
    missing = [name for name in lead if name not in names]
    if missing:
        raise ValueError(f"{type_name} has no field(s) {', '.join(missing)} to sign; its "
                         f"fields: {', '.join(names)}")
    rest = tuple(n for n in names if n not in lead and n not in ("header", "mac"))
    return (*lead, *(_STAMP if "header" in names else ()), *rest)


SIGNED_LEAD: dict[str, tuple[str, ...]] = {
    COMMAND_BATCH_TYPE: ("session_id",),
    STEP_BATCH_TYPE: ("session_id", "sim_id"),
    RESET_TYPE + "_Request": ("session_id", "learner_id"),
    RESET_TYPE + "_Response": ("session_id",),
    RUN_INFO_TYPE: ("session_id", "learner_id", "authenticated", "metadata_json"),
    UPDATE_STATS_TYPE: ("session_id",),
    POLICY_CHECKPOINT_TYPE: ("session_id",),
    ENV_SPEC_TYPE: ("sim_id",),
}
"""Per signed type, the fields its MAC covers first (:func:`signed_fields`)."""
COMMAND_SIGNED = signed_fields(COMMAND_BATCH_TYPE, SIGNED_LEAD[COMMAND_BATCH_TYPE])
STEP_SIGNED = signed_fields(STEP_BATCH_TYPE, SIGNED_LEAD[STEP_BATCH_TYPE])
RESET_REQUEST_SIGNED = signed_fields(RESET_TYPE + "_Request", SIGNED_LEAD[RESET_TYPE + "_Request"])
RESET_RESPONSE_SIGNED = signed_fields(RESET_TYPE + "_Response",
                                      SIGNED_LEAD[RESET_TYPE + "_Response"])
RUN_INFO_SIGNED = signed_fields(RUN_INFO_TYPE, SIGNED_LEAD[RUN_INFO_TYPE])
"""RunInfo's signed fields (the run key's MAC, as commands are signed)."""
STATS_SIGNED = signed_fields(UPDATE_STATS_TYPE, SIGNED_LEAD[UPDATE_STATS_TYPE])
POLICY_SIGNED = signed_fields(POLICY_CHECKPOINT_TYPE, SIGNED_LEAD[POLICY_CHECKPOINT_TYPE])
"""The learner's outputs that the record, ``espo eval``, ``espo report`` and policy_node
trust: signed in the run's session as its commands are."""
SPEC_SIGNED = signed_fields(ENV_SPEC_TYPE, SIGNED_LEAD[ENV_SPEC_TYPE])
"""EnvSpec's signed fields: it has no session (it comes before one), and its MAC tells a
learner which of the sims that share a namespace was started with its run's key."""


class KeyFileError(ValueError):
    """A run key file is missing, unreadable, too short or readable by others."""


def new_session_id() -> int:
    """A random non-zero 64-bit session id (zero means no session)."""
    while True:
        session = secrets.randbits(64)
        if session != NO_SESSION:
            return session


def write_key_file(path: str | Path) -> Path:
    """Creates ``path`` (which must not exist) holding a fresh random key, mode 0600."""
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(secrets.token_bytes(KEY_BYTES))
    return path


def read_key_file(path: str | Path) -> bytes:
    """The key in ``path``; refuses a key that others may read or that is too short."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
        key = path.read_bytes()
    except OSError as err:
        raise KeyFileError(f"cannot read the key file {path}: {err.strerror}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(f"the key file {path} is open to other users (mode "
                           f"{stat.S_IMODE(mode):04o}): expected mode 0600")
    if len(key) < KEY_BYTES:
        raise KeyFileError(f"the key file {path} holds {len(key)} bytes: expected at least "
                           f"{KEY_BYTES}")
    if (bits := key_entropy_bits(key)) < MIN_KEY_BITS:
        raise KeyFileError(f"the key file {path} holds a key of too little entropy (about "
                           f"{bits:.0f} bits, e.g. a repeated byte or a short word repeated): "
                           f"expected at least {MIN_KEY_BITS} bits, such as {KEY_BYTES} random "
                           "bytes (`head -c 32 /dev/urandom`)")
    return key


MIN_KEY_BITS = 128
"""The least entropy a run key may show (its bytes' empirical entropy times its length).
32 random bytes show about 156 bits; of 200,000 draws none showed under 139."""


def key_entropy_bits(key: bytes) -> float:
    """The empirical (Shannon) entropy of ``key``'s byte frequencies times its length: an
    all-zero or repeated-pattern key shows next to nothing, random bytes about 5 bits each
    over 32 bytes (the frequency estimate of so few samples caps it at log2(32) = 5)."""
    counts = Counter(key)
    n = len(key)
    return -n * sum(c / n * math.log2(c / n) for c in counts.values()) if n else 0.0


def _value(message: Any, path: str) -> Any:
    for part in path.split("."):
        message = message[part] if isinstance(message, Mapping) else getattr(message, part)
    return message


_INT = struct.Struct("<cq")
_UINT = struct.Struct("<cQ")
_FLOAT = struct.Struct("<cd")
_LENGTH = struct.Struct("<cQ")


def _encode(value: Any) -> bytes:
    """One field: a tag byte, then a fixed-size scalar or a length-prefixed byte string."""
    if isinstance(value, bool):
        return b"b" + (b"\x01" if value else b"\x00")
    if isinstance(value, int):
        return _INT.pack(b"i", value) if value < 0 else _UINT.pack(b"u", value)
    if isinstance(value, float):
        return _FLOAT.pack(b"f", value)
    if isinstance(value, str):
        data = value.encode()
        return _LENGTH.pack(b"s", len(data)) + data
    if isinstance(value, list):  # bool[] (rclpy and the field builders hold lists)
        data = bytes(bool(v) for v in value)
        return _LENGTH.pack(b"l", len(data)) + data
    if isinstance(value, (array.array, bytes, bytearray, memoryview)):
        data = memoryview(value).cast("B")
        return _LENGTH.pack(b"a", len(data)) + bytes(data)
    # a numpy array (the field builders accept one)
    data = value.tobytes()
    return _LENGTH.pack(b"a", len(data)) + data


class Signer:
    """Signs and verifies messages under one run key; with no key, signs nothing.

    ``tag`` names the message kind, so a valid MAC of one kind is never valid for another.
    """

    def __init__(self, key: bytes | None):
        self.key = key

    @property
    def enabled(self) -> bool:
        return self.key is not None

    @classmethod
    def from_key_file(cls, path: str | Path | None) -> Signer:
        return cls(read_key_file(path) if path else None)

    def mac(self, tag: str, message: Any, names: Sequence[str]) -> bytes:
        """The MAC of ``message`` (a fields dict or an rclpy message); b"" without a key."""
        if self.key is None:
            return b""
        digest = hmac.new(self.key, tag.encode() + b"\x00", hashlib.sha256)
        for name in names:
            digest.update(_encode(_value(message, name)))
        return digest.digest()

    def sign(self, tag: str, fields: dict[str, Any], names: Sequence[str]) -> dict[str, Any]:
        """``fields`` with their ``mac`` set (uint8[] as array.array('B'))."""
        fields["mac"] = array.array("B", self.mac(tag, fields, names))
        return fields

    def verify(self, tag: str, message: Any, names: Sequence[str]) -> bool:
        """Whether ``message``'s mac is this key's MAC of its content (any mac without key)."""
        if self.key is None:
            return True
        got = bytes(memoryview(_value(message, "mac")).cast("B"))
        return hmac.compare_digest(got, self.mac(tag, message, names))


class Lease:
    """A sim's lease to one learner session: who may step it, and until when.

    A reset opens (or renews) a session. While the lease is alive, that is while its
    session's last valid message is under ``timeout_ns`` old, a reset for another session is
    refused, so a second learner cannot take a running sim over; a session once replaced
    or released never comes back (an old reset replayed opens nothing).
    """

    def __init__(self, timeout_ns: int):
        self.timeout_ns = timeout_ns
        self.session = NO_SESSION
        self.learner_id = ""
        self.last_ns = 0
        self.ended: set[int] = set()

    def alive(self, now_ns: int) -> bool:
        return self.session != NO_SESSION and now_ns - self.last_ns < self.timeout_ns

    def open(self, session: int, learner_id: str, now_ns: int) -> str | None:
        """Leases the sim to ``session``; the reason for a refusal, else None."""
        if session == NO_SESSION:
            return "session_id 0 opens no session: expected a random non-zero 64-bit id"
        if session in self.ended:
            return f"session {session:016x} has ended: open a new session"
        if session != self.session and self.alive(now_ns):
            idle = (now_ns - self.last_ns) / 1e9
            return (f"{LEASED} {self.session:016x} of {self.learner_id or 'a learner'} "
                    f"(last message {idle:.1f} s ago; a lease ends after "
                    f"{self.timeout_ns / 1e9:g} s without one)")
        if session != self.session and self.session != NO_SESSION:
            self.ended.add(self.session)
        self.session, self.learner_id, self.last_ns = session, learner_id, now_ns
        return None

    def release(self, session: int) -> str | None:
        """Ends the lease of ``session`` now (its learner closed): it never comes back, and
        another session may open one at once. The reason for a refusal, else None."""
        if session in self.ended:
            return f"cannot release: session {session:016x} has already ended"
        if session == NO_SESSION or session != self.session:
            return f"cannot release: {self.refusal(session)}"
        self.ended.add(session)
        self.session, self.learner_id, self.last_ns = NO_SESSION, "", 0
        return None

    def refusal(self, session: int) -> str:
        """Why a message of ``session`` is not this lease's (when it is not)."""
        if self.session == NO_SESSION:
            return (f"session {session:016x} is not open: this sim is not leased (a learner "
                    "opens a session with sim/reset)")
        return (f"session {session:016x} is not this sim's: it is leased to session "
                f"{self.session:016x}")

    def renew(self, now_ns: int) -> None:
        """A valid message of the session arrived: the lease goes on."""
        self.last_ns = now_ns


class RateLimit:
    """At most ``per_second`` events pass in any one-second window; the rest are counted."""

    def __init__(self, per_second: int = 10):
        self.per_second = per_second
        self.window_start = -1.0
        self.passed = 0
        self.suppressed = 0

    def allow(self, now_s: float) -> bool:
        if now_s - self.window_start >= 1.0:
            self.window_start, self.passed = now_s, 0
        if self.passed < self.per_second:
            self.passed += 1
            return True
        self.suppressed += 1
        return False
