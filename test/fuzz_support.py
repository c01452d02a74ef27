"""Mutators and oracles for fuzzing the RCI parsers (test_fuzz.py and bench/fuzz.py).

A mutation is data, `(kind, position, value)`, so hypothesis (tests) and random.Random (the
bench's long campaign) drive the same code. Each oracle says, from the wire spec alone, why bytes
must be rejected (a class name, for counting) or None when they are a valid message: a parser is
then checked against it, not merely for not crashing. No tests live here.
"""

from __future__ import annotations

import random
import socket
import struct

import numpy as np

from rci_driver import protocol as wire

KINDS = ("flip", "set", "truncate", "extend", "insert", "delete", "length", "command")
Mutation = tuple[str, int, int]

_STATE_MODES = {1244: 5, 1245: 6, 1246: 7}  # offset: number of defined values (spec section 4)
_STATE_ERRORS = range(1216, 1236)
_COMMAND_FLAGS = (192, 201)  # psi_valid, motion_generation_finished (spec section 5)
_TCP_SIZES = {int(c): (s.request_size, s.reply_size) for c, s in wire.COMMANDS.items()}
MAX_FRAME = max(max(v) for v in _TCP_SIZES.values())


def mutate(data: bytes, ops: list[Mutation]) -> bytes:
    """Apply each mutation in turn (positions wrap around the current length)."""
    b = bytearray(data)
    for kind, pos, value in ops:
        at = pos % (len(b) + 1)
        if kind == "flip" and b:
            b[at % len(b)] ^= 1 << (value % 8)
        elif kind == "set" and b:
            b[at % len(b)] = value & 0xFF
        elif kind == "truncate":
            del b[at:]
        elif kind == "extend":
            b += bytes([value & 0xFF]) * (1 + value % 16)
        elif kind == "insert":
            b[at:at] = bytes([value & 0xFF])
        elif kind == "delete" and b:
            del b[at % len(b)]
        elif kind == "length" and len(b) >= 2:  # the TCP len field: small offsets or any value
            old = struct.unpack_from(">H", b)[0]
            new = old + (value % 9) - 4 if value < 128 else value * 257
            struct.pack_into(">H", b, 0, new & 0xFFFF)
        elif kind == "command" and len(b) >= 10:  # the TCP command field: known or unknown id
            cmd = value % 40 if value < 200 else value * 16777259 & 0xFFFFFFFF
            struct.pack_into(">I", b, 6, cmd)
    return bytes(b)


def random_ops(rng: random.Random, max_ops: int = 4) -> list[Mutation]:
    return [(rng.choice(KINDS), rng.randrange(2048), rng.randrange(256))
            for _ in range(rng.randint(1, max_ops))]


# ---------------------------------------------------------------------------------------------
# Valid messages to start from


def sample_state(rng: random.Random) -> bytes:
    s = wire.new_state()
    s["message_id"] = rng.randrange(2**64)
    s["q"] = [rng.uniform(-3, 3) for _ in range(7)]
    s["errors"] = [rng.random() < 0.1 for _ in range(wire.N_ERRORS)]
    s["motion_generator_mode"] = rng.randrange(5)
    s["controller_mode"] = rng.randrange(6)
    s["robot_mode"] = rng.randrange(7)
    return wire.encode(s)


def sample_command(rng: random.Random) -> bytes:
    c = wire.new_command()
    c["message_id"] = rng.randrange(2**64)
    c["q_c"] = [rng.uniform(-3, 3) for _ in range(7)]
    c["psi_valid"] = rng.randrange(2)
    return wire.encode(c)


def sample_fields(layout: wire.Layout, rng: random.Random) -> dict:
    """Random values for every field: doubles in -5..5, integers over their whole range."""
    out = {}
    for f in layout.fields:
        if f.code == "d":
            out[f.name] = np.array([rng.uniform(-5, 5) for _ in range(f.count)])
        else:
            out[f.name] = rng.randrange(2 ** (8 * struct.calcsize(f.code)))
    return out


def sample_request(rng: random.Random, commands=tuple(wire.Command)) -> bytes:
    cmd = rng.choice(list(commands))
    return wire.encode_request(cmd, rng.randrange(2**32),
                               **sample_fields(wire.COMMANDS[cmd].request, rng))


def sample_reply(rng: random.Random, command: wire.Command, command_id: int) -> bytes:
    fields = sample_fields(wire.COMMANDS[command].reply, rng)
    return wire.encode_reply(command, command_id, **fields)


# ---------------------------------------------------------------------------------------------
# Oracles: the wire format's rules written out again, independently of the protocol package


def state_problem(data: bytes) -> str | None:
    if len(data) != 1247:
        return "size"
    if any(data[at] >= n for at, n in _STATE_MODES.items()):
        return "mode"
    if any(data[i] > 1 for i in _STATE_ERRORS):
        return "error_byte"
    return None


def command_problem(data: bytes) -> str | None:
    if len(data) != 290:
        return "size"
    if any(data[i] > 1 for i in _COMMAND_FLAGS):
        return "flag"
    return None


def frame_problem(data: bytes, reply: bool = False) -> str | None:
    if len(data) < 10:
        return "short"
    length, _, cmd = struct.unpack_from(">HII", data)
    if cmd not in _TCP_SIZES:
        return "unknown_command"
    if length != _TCP_SIZES[cmd][reply]:
        return "length_field"
    if len(data) != length:
        return "size"
    return None


def split_stream(stream: bytes) -> tuple[list[bytes], str | None]:
    """A TCP byte stream -> (the frames its len fields delimit, up to the first problem; the
    problem: "frame_length" (len outside 10..MAX_FRAME), "truncated" or None)."""
    frames, i = [], 0
    while len(stream) - i >= 2:
        (length,) = struct.unpack_from(">H", stream, i)
        if not 10 <= length <= MAX_FRAME:
            return frames, "frame_length"
        if len(stream) - i < length:
            break
        frames.append(stream[i:i + length])
        i += length
    return frames, ("truncated" if i < len(stream) else None)


def check_decode(decode, data: bytes, problem: str | None) -> str:
    """Decode `data` and hold the result to the oracle's verdict; returns the class ("ok" or the
    problem). AssertionError when the parser accepts bad bytes, refuses good ones, changes them,
    or raises anything but WireError."""
    try:
        out = decode(data)
    except wire.WireError:
        assert problem is not None, f"valid bytes refused: {data.hex()}"
        return problem
    assert problem is None, f"accepted bytes that are {problem}: {data.hex()}"
    if isinstance(out, np.ndarray):
        assert out.tobytes() == data, "decoded record differs from the bytes"
    else:
        assert len(data) == _TCP_SIZES[int(out.command)][decode is wire.decode_reply]
        assert struct.unpack_from(">I", data, 2)[0] == out.command_id
    return "ok"


def check_stream(stream: bytes, chunk: int) -> tuple[list[bytes], str | None]:
    """Feed `stream` to a FrameReader in `chunk`-byte pieces; must agree with split_stream."""
    expected, problem = split_stream(stream)
    reader, got, error = wire.FrameReader(), [], None
    for i in range(0, len(stream), max(1, chunk)):
        try:
            got += reader.feed(stream[i:i + max(1, chunk)])
        except wire.WireError:
            error = "frame_length"
            break
    if error is None and reader.pending:
        try:
            reader.close()
        except wire.WireError:
            error = "truncated"
    assert got == expected[:len(got)] and (error is not None or got == expected), "frames differ"
    assert error == problem, f"FrameReader says {error}, the spec {problem}"
    return got, problem


def exchange(address: tuple[str, int], stream: bytes, chunk: int, replies: int,
             end_stream: bool) -> tuple[list[bytes], bool]:
    """Send `stream` in `chunk`-byte pieces on a new TCP connection (then end it, if asked), read
    up to `replies` reply frames; (the frames, whether the peer then closed). A reset counts as
    closed: the peer closing on unread bytes resets the connection."""
    got: list[bytes] = []
    with socket.create_connection(address, timeout=2.0) as tcp:
        try:
            for i in range(0, len(stream), chunk):
                tcp.sendall(stream[i:i + chunk])
            if end_stream:
                tcp.shutdown(socket.SHUT_WR)
        except (ConnectionResetError, BrokenPipeError):
            pass  # closed by the peer while we sent: its replies may still be queued for us
        reader = wire.FrameReader()
        try:
            while len(got) < replies:
                data = tcp.recv(4096)
                if not data:
                    return got, True
                got += reader.feed(data)
            return got, tcp.recv(4096) == b""
        except ConnectionResetError:
            return got, True
