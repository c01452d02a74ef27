"""The TCP commands: frames of a 10-byte header (total length, command id, command) and a
fixed payload per command, each with its reply and the meaning of the reply's status byte.

A command's request and reply layouts are one table (COMMANDS), so the encoder, the decoder and
FrameReader's bound on a frame's length all follow it. Doubles and bytes are little-endian;
the header and Connect's UDP port are big-endian.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from rci_driver.protocol.enums import WireError

HEADER = struct.Struct(">HII")  # len (total, incl. these 2 bytes), command_id, command
HEADER_SIZE = HEADER.size  # 10


class Command(IntEnum):
    """The command field of a TCP frame."""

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
                except (TypeError, ValueError, OverflowError):  # int(inf) overflows
                    raise WireError(f"field {f.name!r}: {v!r} is not a single number") from None
            else:
                try:
                    seq = list(np.asarray(v, dtype=float).ravel()) if f.code == "d" else list(v)
                except (TypeError, ValueError, OverflowError):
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
    """What a reply's status byte means, in words (for error messages)."""
    texts = STATUS_TEXT[command]
    return texts[status] if 0 <= status < len(texts) else f"unknown status {status}"


# The vendor's spelling where the plain CamelCase of the enum name differs from it.
_TITLES = {Command.SET_DO: "SetDO", Command.GET_DI_STATE: "GetDIState"}


def command_title(command: Command) -> str:
    """SET_MOTOR_POWER -> 'SetMotorPower': the vendor's name of the command, for messages."""
    command = Command(command)
    return _TITLES.get(command) or "".join(w.capitalize() for w in command.name.split("_"))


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
