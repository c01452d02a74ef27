"""What goes into the recorder's queue, from any thread to the writer thread: one small type per
kind of item, told apart by type. `pending` is how much of the queue limit an item takes (the
messages and loop records that may be dropped; declarations and metadata are never dropped).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np


@dataclass(frozen=True, slots=True)
class AddTopic:
    """A channel to register before the first message on it."""

    name: str
    type_name: str
    qos: str
    pending: ClassVar[int] = 0


@dataclass(frozen=True, slots=True)
class Message:
    """One serialized (CDR) message on `topic` at `t_ns`."""

    topic: str
    t_ns: int
    data: bytes
    pending: ClassVar[int] = 1


@dataclass(frozen=True, slots=True)
class LoopBatch:
    """A batch of the real-time loop's log records (a copy), one LoopCycle message each."""

    records: np.ndarray

    @property
    def pending(self) -> int:
        return len(self.records)


@dataclass(frozen=True, slots=True)
class Metadata:
    """An MCAP metadata record: `name` -> text values."""

    name: str
    values: dict[str, str]
    pending: ClassVar[int] = 0


@dataclass(frozen=True, slots=True)
class JointSlots:
    """The arm's joint slots in the wire records, for the loop records that follow."""

    slots: list[int]
    pending: ClassVar[int] = 0


Item = AddTopic | Message | LoopBatch | Metadata | JointSlots
