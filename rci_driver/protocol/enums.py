"""The protocol's enumerations in the wire's 0-based numbering, and its one exception.

The vendor's prose numbers some of them from 1 (drag space and type, force-control frame, safety
stop); `from_manual_numbering` is the one place that converts, so no caller adds or subtracts one.
"""

from __future__ import annotations

from enum import IntEnum


class WireError(ValueError):
    """Bytes that do not form a valid RCI message; the text says what was wrong."""


class ControllerMode(IntEnum):
    """StartMove's and the state's controller mode."""

    JOINT_POSITION = 0
    CARTESIAN_POSITION = 1
    JOINT_IMPEDANCE = 2
    CARTESIAN_IMPEDANCE = 3
    TORQUE = 4
    OTHER = 5


class StartMotionMode(IntEnum):
    """The motion generator mode as StartMove numbers it."""

    IDLE = 0
    JOINT_POSITION = 1
    CARTESIAN_POSITION = 2


class MotionGeneratorMode(IntEnum):
    """The motion generator mode as the RobotState numbers it (Cartesian position is 3 here)."""

    IDLE = 0
    JOINT_POSITION = 1
    JOINT_VELOCITY = 2
    CARTESIAN_POSITION = 3
    CARTESIAN_VELOCITY = 4


START_TO_STATE_MOTION = {
    StartMotionMode.IDLE: MotionGeneratorMode.IDLE,
    StartMotionMode.JOINT_POSITION: MotionGeneratorMode.JOINT_POSITION,
    StartMotionMode.CARTESIAN_POSITION: MotionGeneratorMode.CARTESIAN_POSITION,
}


class RobotMode(IntEnum):
    OTHER = 0
    IDLE = 1
    MOVE = 2
    GUIDING = 3
    REFLEX = 4
    USER_STOPPED = 5
    AUTOMATIC_ERROR_RECOVERY = 6


class DigitalOutput(IntEnum):
    DO0_0 = 0
    DO0_1 = 1
    DO0_2 = 2
    DO0_3 = 3
    DO1_0 = 4
    DO1_1 = 5


class DigitalInput(IntEnum):
    DI0_0 = 0
    DI0_1 = 1
    DI0_2 = 2
    DI0_3 = 3
    DI1_0 = 4
    DI1_1 = 5


class DragSpace(IntEnum):
    """Wire numbering (the vendor's prose adds one)."""

    JOINT = 0
    CARTESIAN = 1


class DragType(IntEnum):
    """Wire numbering (the vendor's prose adds one)."""

    TRANSLATION = 0
    ROTATION = 1
    FREE = 2


class FcFrameType(IntEnum):
    """Force-control frame type, wire numbering (the vendor's prose adds one)."""

    WORLD = 0
    TOOL = 1
    PATH = 2


class SafetyStopState(IntEnum):
    """Wire numbering (the vendor's prose adds one)."""

    NONE = 0
    ESTOP = 1
    GSTOP = 2


def from_manual_numbering(enum: type[IntEnum], value: int) -> IntEnum:
    """Convert the vendor's 1-based prose numbering (drag, fc frame, safety stop) to the wire's."""
    return enum(value - 1)
