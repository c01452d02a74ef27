"""The 1 kHz UDP packets: RobotState (controller -> client, 1247 bytes) and RobotCommand
(client -> controller, 290 bytes).

Packets are numpy structured dtypes: a packet is decoded by viewing its bytes (no parsing, no
per-field allocation) and encoded by filling a preallocated record and sending its memory. The
message id is big-endian, every double little-endian, fields packed without padding.
"""

from __future__ import annotations

import struct

import numpy as np

from rci_driver.protocol.enums import ControllerMode, MotionGeneratorMode, RobotMode, WireError
from rci_driver.protocol.error_bits import N_ERRORS, error_names

# --------------------------------------------------------------------------------------------
# RobotState (controller -> client)

_J = ("<f8", (7,))
STATE_DTYPE = np.dtype(
    [
        ("message_id", ">u8"),
        ("q", *_J),
        ("q_c", *_J),
        ("dq_m", *_J),
        ("dq_c", *_J),
        ("ddq_c", *_J),
        ("toolTobase_pos_m", "<f8", (16,)),
        ("toolTobase_pos_c", "<f8", (16,)),
        ("toolTobase_vel_c", "<f8", (6,)),
        ("toolTobase_acc_c", "<f8", (6,)),
        ("psi_m", "<f8"),
        ("psi_c", "<f8"),
        ("psi_vel_c", "<f8"),
        ("psi_acc_c", "<f8"),
        ("tau_m", *_J),
        ("tau_m_filtered", *_J),
        ("tau_c", *_J),
        ("tau_vel_c", *_J),
        ("tau_ext_in_base", "<f8", (6,)),
        ("tau_ext_in_stiff", "<f8", (6,)),
        ("theta_m", *_J),
        ("theta_vel_m", *_J),
        ("motor_tau", *_J),
        ("motor_tau_filtered", *_J),
        ("errors", "u1", (N_ERRORS,)),
        ("control_command_success_rate", "<f8"),
        ("motion_generator_mode", "u1"),
        ("controller_mode", "u1"),
        ("robot_mode", "u1"),
    ]
)
STATE_SIZE = 1247
assert STATE_DTYPE.itemsize == STATE_SIZE

# Fields that hold one value per joint (7 wide on the wire).
JOINT_FIELDS = frozenset(n for n in STATE_DTYPE.names if STATE_DTYPE[n].shape == (7,))
POSE_FIELDS = frozenset(("toolTobase_pos_m", "toolTobase_pos_c"))

# --------------------------------------------------------------------------------------------
# RobotCommand (client -> controller)

COMMAND_DTYPE = np.dtype(
    [
        ("message_id", ">u8"),
        ("q_c", "<f8", (7,)),
        ("toolTobase_pos_c", "<f8", (16,)),
        ("psi_valid", "u1"),
        ("psi_c", "<f8"),
        ("motion_generation_finished", "u1"),
        ("dynamic_wall", "<f8", (4,)),
        ("tau_c", "<f8", (7,)),
    ]
)
COMMAND_SIZE = 290
assert COMMAND_DTYPE.itemsize == COMMAND_SIZE

# --------------------------------------------------------------------------------------------
# Codecs

_MODE_LIMITS = (
    ("motion_generator_mode", len(MotionGeneratorMode)),
    ("controller_mode", len(ControllerMode)),
    ("robot_mode", len(RobotMode)),
)


def new_state() -> np.ndarray:
    """A zeroed RobotState record (shape ()), e.g. as a receive buffer or for the simulator."""
    return np.zeros((), dtype=STATE_DTYPE)


def new_command() -> np.ndarray:
    """A zeroed RobotCommand record (shape ())."""
    return np.zeros((), dtype=COMMAND_DTYPE)


def _check_size(data, size: int, what: str) -> None:
    if len(data) != size:
        raise WireError(f"{what}: expected {size} bytes, got {len(data)}")


_ERRORS_AT = STATE_DTYPE.fields["errors"][1]
_MODES_AT = tuple((name, STATE_DTYPE.fields[name][1], count) for name, count in _MODE_LIMITS)
_COMMAND_FLAGS_AT = tuple(
    (name, COMMAND_DTYPE.fields[name][1]) for name in ("psi_valid", "motion_generation_finished")
)


def _raw(rec: np.ndarray) -> np.ndarray:
    """The bytes of a 0-d record as a writable uint8 array (for copying packets in place)."""
    return rec.reshape(1).view(np.uint8)


class StateProbe:
    """The three header fields the loop reads every cycle (message_id, robot_mode, whether any
    error bit is set), straight from a state record's bytes. Numpy field access costs several
    microseconds each on the cold cache a 1 kHz loop wakes up to; these cost a fraction."""

    _ID = struct.Struct(">Q")
    _NO_ERRORS = bytes(N_ERRORS)

    def __init__(self, rec: np.ndarray) -> None:
        self._mv = memoryview(_raw(rec))  # the record's own memory: decode_state writes into it
        self._id_at = STATE_DTYPE.fields["message_id"][1]
        self._mode_at = STATE_DTYPE.fields["robot_mode"][1]
        self._errors = self._mv[_ERRORS_AT : _ERRORS_AT + N_ERRORS]

    def message_id(self) -> int:
        return self._ID.unpack_from(self._mv, self._id_at)[0]

    def robot_mode(self) -> int:
        return self._mv[self._mode_at]

    def has_errors(self) -> bool:
        return self._errors != self._NO_ERRORS


def decode_state(data: bytes | bytearray | memoryview, out: np.ndarray | None = None) -> np.ndarray:
    """Bytes -> a RobotState record, into `out` if given (no allocation on the hot path).

    Raises WireError on a wrong size, an undefined mode or a non-boolean error byte; `out` is
    left untouched then.
    """
    _check_size(data, STATE_SIZE, "RobotState")
    for name, at, count in _MODES_AT:
        if data[at] >= count:
            raise WireError(
                f"RobotState: {name} = {data[at]} is not a defined value (0..{count - 1})")
    if max(data[_ERRORS_AT : _ERRORS_AT + N_ERRORS]) > 1:
        raise WireError("RobotState: errors holds a byte that is neither 0 nor 1")
    if out is None:
        out = new_state()
    _raw(out)[:] = np.frombuffer(data, np.uint8)
    return out


def decode_command(data: bytes | bytearray | memoryview,
                   out: np.ndarray | None = None) -> np.ndarray:
    """Bytes -> a RobotCommand record, into `out` if given. WireError on a bad size or flag."""
    _check_size(data, COMMAND_SIZE, "RobotCommand")
    for name, at in _COMMAND_FLAGS_AT:
        if data[at] > 1:
            raise WireError(f"RobotCommand: {name} = {data[at]} must be 0 or 1")
    if out is None:
        out = new_command()
    _raw(out)[:] = np.frombuffer(data, np.uint8)
    return out


def encode(rec: np.ndarray) -> bytes:
    """A RobotState or RobotCommand record -> its bytes."""
    return rec.tobytes()


# --------------------------------------------------------------------------------------------
# Views with the arm's joint count


class JointPacking:
    """Moves n-joint arrays in and out of the 7-wide wire arrays (6-joint arms leave a slot)."""

    def __init__(self, wire_slots) -> None:
        self.slots = np.asarray(wire_slots, dtype=np.intp)
        self.n = len(self.slots)
        # the joints sit in the first n slots (all models do): unpack is a view, and the n
        # values are the first 8 n bytes of a wire array
        self.contiguous = bool(np.array_equal(self.slots, np.arange(self.n)))

    def unpack(self, wide: np.ndarray) -> np.ndarray:
        """7-wide -> n values (a view when the slots are 0..n-1)."""
        return wide[: self.n] if self.contiguous else wide[self.slots]

    def pack(self, wide: np.ndarray, values) -> None:
        """Write n values into a 7-wide array in place; unused slots are zeroed."""
        if self.contiguous:
            wide[: self.n] = values
            if self.n < len(wide):
                wide[self.n :] = 0.0
        else:
            wide[:] = 0.0
            wide[self.slots] = values


class RobotState:
    """Read-only view of a RobotState record with n-joint arrays and 4x4 poses.

    `state.q` is an n-array, `state.toolTobase_pos_m` a 4x4 matrix, `state.errors` a bool array;
    `state.record` is the raw 7-wide record. Views, not copies: copy what you keep beyond a cycle.
    """

    __slots__ = ("record", "_packing")

    def __init__(self, record: np.ndarray, packing: JointPacking) -> None:
        self.record = record
        self._packing = packing

    @property
    def n(self) -> int:
        return self._packing.n

    def __getattr__(self, name: str):
        rec = object.__getattribute__(self, "record")
        if name in JOINT_FIELDS:
            return object.__getattribute__(self, "_packing").unpack(rec[name])
        if name in POSE_FIELDS:
            return rec[name].reshape(4, 4)
        if name == "errors":
            return rec["errors"].astype(bool)
        if name in STATE_DTYPE.names:
            v = rec[name]
            return v if v.shape else v.item()
        raise AttributeError(name)

    @property
    def error_names(self) -> list[str]:
        return error_names(self.record["errors"])

    def copy(self) -> RobotState:
        return RobotState(self.record.copy(), self._packing)
