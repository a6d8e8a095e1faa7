"""A record's PolicyCheckpoint messages of its own run, ROS-free and torch-free.

What ``espo eval``, ``espo report``'s filmstrip and policy_node deploy from a record: never
a message on a foreign topic (where a recorder writes a rogue's or a replayed policy) and
never one of another session than the record's ``espo_run`` names.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader

from espo_ros.contract import POLICY_CHECKPOINT_TYPE, RUN_METADATA, is_foreign_topic
from espo_ros.record.metadata import of_the_run, run_session
from espo_ros.record.reader import QuietDecoderFactory, RecordError, require_complete

LAST = -1
"""``epoch`` for the last PolicyCheckpoint of a record."""


@dataclass
class RecordPolicies:
    """The chosen policy of a record's run, and what else the record held."""

    path: Path
    session: int | None
    """The run's session (espo_run session_id); None: the record names none."""
    chosen: tuple[bytes, str, int] | None = None
    """(payload, topic, epoch) of the chosen policy, None when no message matched."""
    epochs: list[int] = field(default_factory=list)
    """The epochs of the run's own policies, in log-time order."""
    others: int = 0
    """Policies on the run's topics of another session (not the run's)."""

    def missing(self, epoch: int) -> str:
        """Why no policy was chosen, as the end of a one-line error."""
        if not self.epochs:
            whose = (f" of the run's session {self.session:016x} ({self.others} of other "
                     "sessions)" if self.others else "")
            return f"{self.path} holds no {POLICY_CHECKPOINT_TYPE} message{whose}"
        return (f"{self.path} has no policy of epoch {epoch}; it holds epochs "
                f"{self.epochs[0]}..{self.epochs[-1]} (policy_epoch -1: the last)")


def run_policies(path: str | os.PathLike[str], epoch: int = LAST) -> RecordPolicies:
    """The run's PolicyCheckpoint of ``epoch`` (LAST: the last one) of a finished record.

    Raises:
        RecordError: the file is not a finished record, or it is damaged.
    """
    path = Path(path)
    info = require_complete(path)
    topics = [t for t in info.topics_of_type(POLICY_CHECKPOINT_TYPE) if not is_foreign_topic(t)]
    found = RecordPolicies(path, run_session(dict(info.metadata.get(RUN_METADATA, {}))))
    try:
        with open(path, "rb") as f:
            # CRCs checked: a damaged chunk is an error, never a policy decoded from garbage.
            reader = make_reader(f, validate_crcs=True,
                                 decoder_factories=[QuietDecoderFactory()])
            for _, channel, _, msg in reader.iter_decoded_messages(topics=topics,
                                                                   log_time_order=True):
                if not of_the_run(msg, found.session):
                    found.others += 1
                    continue
                found.epochs.append(int(msg.epoch))
                if epoch == LAST or int(msg.epoch) == epoch:
                    found.chosen = (bytes(msg.data), channel.topic, int(msg.epoch))
    except Exception as exc:  # noqa: BLE001 - CRC, decompression or CDR errors: a damaged file
        raise RecordError(f"{path} is damaged ({type(exc).__name__}: {exc}); `espo recover "
                          f"{path} -o FIXED.mcap` keeps what is readable") from None
    return found
