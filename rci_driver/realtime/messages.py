"""The messages on the pipe between the node and the real-time child, both directions.

Each is a small frozen dataclass (they pickle across the multiprocessing pipe) and is told
apart by its type (`match` / isinstance), never by position or by the wording of a text: a
refusal carries a `RefusalReason` beside its human text. Requests go node -> child, events
child -> node; all are rare (a few per motion), never per cycle.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import ClassVar

import numpy as np

# -- requests: node -> child ------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Run:
    """Build the controller `factory` ("module:Class") with `params` and run it."""

    factory: str
    params: dict = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Switch:
    """Hand the running motion over to `factory` (same output kind) without stopping."""

    factory: str
    params: dict = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Stop:
    """Bring the running controller to rest and end its motion."""


@dataclass(frozen=True, slots=True)
class Quit:
    """End the child (after the parent has read what it needs out of the ring)."""


@dataclass(frozen=True, slots=True)
class SoftLimits:
    """Joint limits the shaper clamps to from the next motion on; None: the model's."""

    lower: np.ndarray | None
    upper: np.ndarray | None


Request = Run | Switch | Stop | Quit | SoftLimits

# -- events: child -> node --------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Ready:
    """The child runs; `realtime`: its scheduling (scheduling.RealtimeStatus.as_dict())."""

    realtime: dict


@dataclass(frozen=True, slots=True)
class Finished:
    """The controller ended its motion and the arm is at rest (or a Stop brought it there)."""

    controller: str
    text: str = ""
    outcome: ClassVar[str] = "finished"


@dataclass(frozen=True, slots=True)
class Failed:
    """The motion ended on an error. `robot_side`: the robot or the link to it ended it (error
    bits, motors off, no states), not the controller: error_recovery may restart it."""

    controller: str
    text: str
    error_bits: list[str] = field(default_factory=list)
    robot_side: bool = False
    outcome: ClassVar[str] = "failed"


Ended = Finished | Failed  # the terminal events of a run


@dataclass(frozen=True, slots=True)
class Switched:
    """A hand-over took place: `controller` runs now."""

    controller: str


class RefusalReason(Enum):
    ENDED = "ended"  # nothing to hand over to: the running controller had just ended by itself
    INVALID = "invalid"  # the new controller could not be built or does not fit the running one


@dataclass(frozen=True, slots=True)
class SwitchRefused:
    """A hand-over that did not take place, why (`reason`) and in words (`text`)."""

    factory: str
    reason: RefusalReason
    text: str


Event = Ready | Finished | Failed | Switched | SwitchRefused
