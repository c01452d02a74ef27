"""Every byte layout of RCI (shared/spec/rci-wire.md): UDP RobotState/RobotCommand, TCP frames.

The only module that knows offsets and sizes. Pure: no sockets, no clocks. Both the client and
the simulated controller use it, so they cannot disagree.

UDP packets are numpy structured dtypes: a packet is decoded by viewing its bytes (no parsing,
no per-field allocation) and encoded by filling a preallocated record and sending its memory.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

# --------------------------------------------------------------------------------------------
# Errors


class WireError(ValueError):
    """Bytes that do not form a valid RCI message; the text says what was wrong."""


# --------------------------------------------------------------------------------------------
# Enums (the wire's 0-based numbering; conversions to the manual's 1-based prose live here too)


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
    """Wire numbering (the manual's prose adds one)."""

    JOINT = 0
    CARTESIAN = 1


class DragType(IntEnum):
    """Wire numbering (the manual's prose adds one)."""

    TRANSLATION = 0
    ROTATION = 1
    FREE = 2


class FcFrameType(IntEnum):
    """Force-control frame type, wire numbering (the manual's prose adds one)."""

    WORLD = 0
    TOOL = 1
    PATH = 2


class SafetyStopState(IntEnum):
    """Wire numbering (the manual's prose adds one)."""

    NONE = 0
    ESTOP = 1
    GSTOP = 2


def from_manual_numbering(enum: type[IntEnum], value: int) -> IntEnum:
    """Convert the manual's 1-based numbering (drag, fc frame, safety stop) to the wire's."""
    return enum(value - 1)


ERROR_NAMES: tuple[str, ...] = (
    "kActualJointPositionLimitsViolation",
    "kActualCartesianPositionLimitsViolation",
    "kActualCartesianMotionGeneratorElbowLimitViolation",
    "kActualJointVelocityLimitsViolation",
    "kActualCartesianVelocityLimitsViolation",
    "kActualJointAccelerationLimitsViolation",
    "kActualCartesianAccelerationLimitsViolation",
    "kCommandJointPositionLimitsViolation",
    "kCommandCartesianPositionLimitsViolation",
    "kCommandCartesianMotionGeneratorElbowLimitViolation",
    "kCommandJointVelocityLimitsViolation",
    "kCommandCartesianVelocityLimitsViolation",
    "kCommandJointAccelerationLimitsViolation",
    "kCommandCartesianAccelerationLimitsViolation",
    "kCommandJointAccelerationDiscontinuity",
    "kCollision",
    "kCartesianPositionMotionGeneratorInvalidFrame",
    "kCommandTorqueDiscontinuity",
    "kCommandTorqueRangeViolation",
    "kInstabilityDetection",
)
N_ERRORS = len(ERROR_NAMES)


class ErrorBit(IntEnum):
    ACTUAL_JOINT_POSITION = 0
    ACTUAL_CARTESIAN_POSITION = 1
    ACTUAL_ELBOW = 2
    ACTUAL_JOINT_VELOCITY = 3
    ACTUAL_CARTESIAN_VELOCITY = 4
    ACTUAL_JOINT_ACCELERATION = 5
    ACTUAL_CARTESIAN_ACCELERATION = 6
    COMMAND_JOINT_POSITION = 7
    COMMAND_CARTESIAN_POSITION = 8
    COMMAND_ELBOW = 9
    COMMAND_JOINT_VELOCITY = 10
    COMMAND_CARTESIAN_VELOCITY = 11
    COMMAND_JOINT_ACCELERATION = 12
    COMMAND_CARTESIAN_ACCELERATION = 13
    COMMAND_JOINT_JERK = 14
    COLLISION = 15
    INVALID_FRAME = 16
    COMMAND_TORQUE_RATE = 17
    COMMAND_TORQUE_RANGE = 18
    INSTABILITY = 19


def error_names(errors) -> list[str]:
    """Names of the set bits of a 20-long error array (or any iterable of 0/1)."""
    return [ERROR_NAMES[i] for i, e in enumerate(errors) if e]


# --------------------------------------------------------------------------------------------
# UDP: RobotState (controller -> client), 1247 bytes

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
# UDP: RobotCommand (client -> controller), 290 bytes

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


class JointPacking:
    """Moves n-joint arrays in and out of the 7-wide wire arrays (6-joint arms leave a slot)."""

    def __init__(self, wire_slots) -> None:
        self.slots = np.asarray(wire_slots, dtype=np.intp)
        self.n = len(self.slots)
        self._contiguous = bool(np.array_equal(self.slots, np.arange(self.n)))

    def unpack(self, wide: np.ndarray) -> np.ndarray:
        """7-wide -> n values (a view when the slots are 0..n-1)."""
        return wide[: self.n] if self._contiguous else wide[self.slots]

    def pack(self, wide: np.ndarray, values) -> None:
        """Write n values into a 7-wide array in place; unused slots are zeroed."""
        if self._contiguous:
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


# --------------------------------------------------------------------------------------------
# TCP frames

HEADER = struct.Struct(">HII")  # len (total, incl. these 2 bytes), command_id, command
HEADER_SIZE = HEADER.size  # 10


class Command(IntEnum):
    CONNECT = 0
    SET_MOTOR_POWER = 1
    GET_MOTOR_STATE = 2
    START_MOVE = 3
    STOP_MOVE = 4
    SET_CARTESIAN_LIMIT = 5
    SET_JOINT_LIMIT = 6
    SET_COLLISION_BEHAVIOR = 7
    SET_JOINT_IMPEDANCE = 8
    SET_CARTESIAN_IMPEDANCE = 9
    SET_COOR = 10
    SET_LOAD = 11
    SET_CART_IMP_DESIRED_TAU = 12
    SET_FILTERS = 13
    SET_TORQUE_FILTER_CUT_OFF_FREQUENCY = 14
    AUTOMATIC_ERROR_RECOVERY = 15
    LOAD_ROBOT_MODEL = 16
    SET_FC_COOR = 17
    ENABLE_VIRTUAL_GUIDE = 18
    SET_DO = 19
    GET_DI_STATE = 20
    START_DRAG = 21
    STOP_DRAG = 22
    GET_SAFETY_STOP_STATE = 23
    REBOOT_ROBOT = 24


@dataclass(frozen=True)
class Field:
    name: str
    code: str  # struct code of one element
    count: int = 1


@dataclass(frozen=True)
class Layout:
    """A payload: named fields packed without padding in the given byte order."""

    fields: tuple[Field, ...]
    order: str = "<"  # doubles and bytes are little-endian; only Connect's port is big-endian

    def __post_init__(self) -> None:
        fmt = self.order + "".join(f"{f.count}{f.code}" for f in self.fields)
        object.__setattr__(self, "_struct", struct.Struct(fmt))

    @property
    def size(self) -> int:
        return self._struct.size

    def pack(self, values: dict) -> bytes:
        flat = []
        for f in self.fields:
            if f.name not in values:
                raise WireError(f"missing field {f.name!r}")
            v = values[f.name]
            if f.count == 1:
                try:
                    flat.append(float(np.asarray(v).item()) if f.code == "d" else int(v))
                except (TypeError, ValueError):
                    raise WireError(f"field {f.name!r}: {v!r} is not a single number") from None
            else:
                try:
                    seq = list(np.asarray(v, dtype=float).ravel()) if f.code == "d" else list(v)
                except (TypeError, ValueError):
                    raise WireError(f"field {f.name!r}: {v!r} is not {f.count} numbers") from None
                if len(seq) != f.count:
                    raise WireError(f"field {f.name!r}: expected {f.count} values, got {len(seq)}")
                flat.extend(seq)
        try:
            return self._struct.pack(*flat)
        except struct.error as e:
            raise WireError(f"cannot pack {[f.name for f in self.fields]}: {e}") from None

    def unpack(self, data) -> dict:
        flat = self._struct.unpack(data)
        out, i = {}, 0
        for f in self.fields:
            if f.count == 1:
                out[f.name] = flat[i]
            else:
                out[f.name] = np.array(flat[i : i + f.count], dtype=float if f.code == "d" else int)
            i += f.count
        return out


_EMPTY = Layout(())
_STATUS = Layout((Field("status", "B"),))


def _f(name: str, count: int = 1) -> Field:
    return Field(name, "d", count)


def _b(name: str) -> Field:
    return Field(name, "B")


@dataclass(frozen=True)
class CommandSpec:
    command: Command
    request: Layout
    reply: Layout = _STATUS

    @property
    def request_size(self) -> int:
        return HEADER_SIZE + self.request.size

    @property
    def reply_size(self) -> int:
        return HEADER_SIZE + self.reply.size


COMMANDS: dict[Command, CommandSpec] = {
    s.command: s
    for s in (
        CommandSpec(Command.CONNECT, Layout((Field("udp_port", "H"),), order=">")),
        CommandSpec(Command.SET_MOTOR_POWER, Layout((_b("power"),))),
        CommandSpec(Command.GET_MOTOR_STATE, _EMPTY),
        CommandSpec(Command.START_MOVE, Layout((_b("controller_mode"), _b("motion_mode")))),
        CommandSpec(Command.STOP_MOVE, _EMPTY),
        CommandSpec(
            Command.SET_CARTESIAN_LIMIT,
            Layout((_f("size", 3), _f("frame", 16), _b("activation"))),
        ),
        CommandSpec(Command.SET_JOINT_LIMIT, Layout((_f("upper", 7), _f("lower", 7)))),
        CommandSpec(Command.SET_COLLISION_BEHAVIOR, Layout((_f("thresholds", 7),))),
        CommandSpec(Command.SET_JOINT_IMPEDANCE, Layout((_f("stiffness", 7),))),
        CommandSpec(Command.SET_CARTESIAN_IMPEDANCE, Layout((_f("stiffness", 6),))),
        CommandSpec(Command.SET_COOR, Layout((_f("tcp", 16),))),
        CommandSpec(
            Command.SET_LOAD, Layout((_f("mass"), _f("center", 3), _f("inertia", 9)))
        ),
        CommandSpec(Command.SET_CART_IMP_DESIRED_TAU, Layout((_f("wrench", 6),))),
        CommandSpec(
            Command.SET_FILTERS,
            Layout((_f("joint_position"), _f("cartesian_position"), _f("torque"))),
        ),
        CommandSpec(Command.SET_TORQUE_FILTER_CUT_OFF_FREQUENCY, Layout((_f("frequency"),))),
        CommandSpec(Command.AUTOMATIC_ERROR_RECOVERY, _EMPTY),
        CommandSpec(
            Command.LOAD_ROBOT_MODEL,
            _EMPTY,
            Layout(
                (
                    _b("status"),
                    _f("dh_param", 28),
                    _f("rob_dim", 21),
                    _f("dynamic_with_friction", 66),
                    _f("dynamic_without_friction", 45),
                )
            ),
        ),
        CommandSpec(Command.SET_FC_COOR, Layout((_f("frame", 16), _b("type")))),
        CommandSpec(Command.ENABLE_VIRTUAL_GUIDE, Layout((_b("enable"), _f("stiffness", 6)))),
        CommandSpec(Command.SET_DO, Layout((_b("signal"), _b("state")))),
        CommandSpec(Command.GET_DI_STATE, Layout((_b("signal"),)),
                    Layout((_b("status"), _b("level")))),
        CommandSpec(Command.START_DRAG, Layout((_b("space"), _b("type")))),
        CommandSpec(Command.STOP_DRAG, _EMPTY),
        CommandSpec(Command.GET_SAFETY_STOP_STATE, _EMPTY),
        CommandSpec(Command.REBOOT_ROBOT, _EMPTY),
    )
}
assert len(COMMANDS) == 25

MAX_FRAME = max(max(s.request_size, s.reply_size) for s in COMMANDS.values())

# What byte 10 of each reply means, for error messages.
_SETTER_STATUS = ("success", "command not possible", "invalid argument")
STATUS_TEXT: dict[Command, tuple[str, ...]] = {c: _SETTER_STATUS for c in Command}
STATUS_TEXT.update(
    {
        Command.CONNECT: ("success", "incompatible library version"),
        Command.GET_MOTOR_STATE: ("off", "on"),
        Command.START_MOVE: (
            "success", "motion started", "preempted", "command not possible",
            "start at singular pose rejected", "invalid argument", "reflex aborted",
            "emergency aborted", "input error aborted", "aborted",
        ),
        Command.STOP_MOVE: (
            "success", "command not possible", "emergency aborted", "reflex aborted", "aborted",
        ),
        Command.AUTOMATIC_ERROR_RECOVERY: (
            "success", "command not possible", "manual error recovery required",
            "reflex aborted", "emergency aborted", "aborted",
        ),
        Command.ENABLE_VIRTUAL_GUIDE: ("success", "failed"),
        Command.GET_SAFETY_STOP_STATE: ("no stop", "ESTOP", "GSTOP"),
        Command.LOAD_ROBOT_MODEL: ("success", "failed"),
        Command.GET_DI_STATE: ("success", "failed"),
    }
)
# Replies whose byte 10 is a value, not a success/failure status.
VALUE_REPLIES = frozenset((Command.GET_MOTOR_STATE, Command.GET_SAFETY_STOP_STATE))
# Status codes that mean success (StartMove also accepts "motion started").
SUCCESS_CODES: dict[Command, frozenset[int]] = {c: frozenset((0,)) for c in Command}
SUCCESS_CODES[Command.START_MOVE] = frozenset((0, 1))


def status_text(command: Command, status: int) -> str:
    texts = STATUS_TEXT[command]
    return texts[status] if 0 <= status < len(texts) else f"unknown status {status}"


@dataclass(frozen=True)
class Frame:
    """A decoded TCP request or reply."""

    command_id: int
    command: Command
    fields: dict


def _command_of(value: int) -> Command:
    try:
        return Command(value)
    except ValueError:
        raise WireError(f"unknown command id {value} (known: 0..{len(Command) - 1})") from None


def _header(size: int, command_id: int, command: Command) -> bytes:
    if not isinstance(command_id, (int, np.integer)) or not 0 <= command_id <= 0xFFFFFFFF:
        raise WireError(f"command_id {command_id!r} is not a u32 (0..{0xFFFFFFFF})")
    return HEADER.pack(size, int(command_id), int(command))


def encode_request(command: Command, command_id: int, **fields) -> bytes:
    spec = COMMANDS[_command_of(command)]
    return _header(spec.request_size, command_id, command) + spec.request.pack(fields)


def encode_reply(command: Command, command_id: int, **fields) -> bytes:
    spec = COMMANDS[_command_of(command)]
    return _header(spec.reply_size, command_id, command) + spec.reply.pack(fields)


def _decode(data, reply: bool) -> Frame:
    what = "reply" if reply else "request"
    if len(data) < HEADER_SIZE:
        raise WireError(
            f"TCP {what}: {len(data)} bytes is shorter than the {HEADER_SIZE}-byte header")
    length, command_id, cmd = HEADER.unpack_from(data)
    command = _command_of(cmd)
    spec = COMMANDS[command]
    expected = spec.reply_size if reply else spec.request_size
    if length != expected:
        raise WireError(f"TCP {what} {command.name}: len field {length}, expected {expected}")
    if len(data) != expected:
        raise WireError(f"TCP {what} {command.name}: {len(data)} bytes, expected {expected}")
    layout = spec.reply if reply else spec.request
    return Frame(command_id, command, layout.unpack(memoryview(data)[HEADER_SIZE:]))


def decode_request(data) -> Frame:
    return _decode(data, reply=False)


def decode_reply(data) -> Frame:
    return _decode(data, reply=True)


class FrameError(WireError):
    """A TCP frame length no RCI message has; `frames` are the whole frames before it."""

    def __init__(self, message: str, frames: list[bytes]) -> None:
        super().__init__(message)
        self.frames = frames


class FrameReader:
    """Splits a TCP byte stream into whole frames by their `len` field (robust to split reads).

    `feed()` returns the complete frames now buffered. A `len` shorter than the header or longer
    than any RCI message is a FrameError (a WireError) carrying the frames before it, so what is
    served does not depend on how the stream was split: it cannot be resynchronised after it.
    """

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[bytes]:
        self._buf += data
        frames = []
        while len(self._buf) >= 2:
            (length,) = struct.unpack_from(">H", self._buf)
            if length < HEADER_SIZE or length > MAX_FRAME:
                bad = bytes(self._buf[:HEADER_SIZE])
                self._buf.clear()
                raise FrameError(
                    f"TCP frame length {length} outside {HEADER_SIZE}..{MAX_FRAME} "
                    f"(starts {bad.hex()})", frames)
            if len(self._buf) < length:
                break
            frames.append(bytes(self._buf[:length]))
            del self._buf[:length]
        return frames

    @property
    def pending(self) -> int:
        """Bytes of an unfinished frame; nonzero at end of stream means a truncated frame."""
        return len(self._buf)

    def close(self) -> None:
        """Call at end of stream: raises if a frame was cut off."""
        if self._buf:
            n = len(self._buf)
            self._buf.clear()
            raise WireError(f"TCP stream ended inside a frame ({n} bytes of it received)")
