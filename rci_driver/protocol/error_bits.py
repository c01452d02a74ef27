"""The RobotState's 20 error bits: one table gives each bit its number, our name and the vendor's.

`ErrorBit.COLLISION` is what code tests and sets; `ERROR_NAMES[bit]` (the same as
`bit.vendor_name`) is what users see, spelled as the vendor's client spells it, so a log line can
be searched for in the vendor's documentation. Both come from the members below, so they cannot
disagree on a bit.
"""

from __future__ import annotations

from collections.abc import Iterable
from enum import IntEnum


class ErrorBit(IntEnum):
    """Index of an error byte in RobotState.errors, with the vendor's name of that error."""

    vendor_name: str

    def __new__(cls, bit: int, vendor_name: str) -> ErrorBit:
        member = int.__new__(cls, bit)
        member._value_ = bit
        member.vendor_name = vendor_name
        return member

    ACTUAL_JOINT_POSITION = 0, "kActualJointPositionLimitsViolation"
    ACTUAL_CARTESIAN_POSITION = 1, "kActualCartesianPositionLimitsViolation"
    ACTUAL_ELBOW = 2, "kActualCartesianMotionGeneratorElbowLimitViolation"
    ACTUAL_JOINT_VELOCITY = 3, "kActualJointVelocityLimitsViolation"
    ACTUAL_CARTESIAN_VELOCITY = 4, "kActualCartesianVelocityLimitsViolation"
    ACTUAL_JOINT_ACCELERATION = 5, "kActualJointAccelerationLimitsViolation"
    ACTUAL_CARTESIAN_ACCELERATION = 6, "kActualCartesianAccelerationLimitsViolation"
    COMMAND_JOINT_POSITION = 7, "kCommandJointPositionLimitsViolation"
    COMMAND_CARTESIAN_POSITION = 8, "kCommandCartesianPositionLimitsViolation"
    COMMAND_ELBOW = 9, "kCommandCartesianMotionGeneratorElbowLimitViolation"
    COMMAND_JOINT_VELOCITY = 10, "kCommandJointVelocityLimitsViolation"
    COMMAND_CARTESIAN_VELOCITY = 11, "kCommandCartesianVelocityLimitsViolation"
    COMMAND_JOINT_ACCELERATION = 12, "kCommandJointAccelerationLimitsViolation"
    COMMAND_CARTESIAN_ACCELERATION = 13, "kCommandCartesianAccelerationLimitsViolation"
    COMMAND_JOINT_JERK = 14, "kCommandJointAccelerationDiscontinuity"
    COLLISION = 15, "kCollision"
    INVALID_FRAME = 16, "kCartesianPositionMotionGeneratorInvalidFrame"
    COMMAND_TORQUE_RATE = 17, "kCommandTorqueDiscontinuity"
    COMMAND_TORQUE_RANGE = 18, "kCommandTorqueRangeViolation"
    INSTABILITY = 19, "kInstabilityDetection"


# The members are the bytes 0..19 in order, so a position in ERROR_NAMES is a bit number.
assert [int(b) for b in ErrorBit] == list(range(len(ErrorBit)))
ERROR_NAMES: tuple[str, ...] = tuple(b.vendor_name for b in ErrorBit)
N_ERRORS = len(ERROR_NAMES)


def error_names(errors: Iterable) -> list[str]:
    """Names of the set bits of a 20-long error array (or any iterable of 0/1)."""
    return [ERROR_NAMES[i] for i, e in enumerate(errors) if e]
