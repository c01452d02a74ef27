"""rci_msgs/msg/LoopCycle in CDR, a whole batch of the real-time loop's log records at once.

The loop writes 1000 records a second; building and serializing an rclpy message per record
would cost about 20 us each. A session's layout is fixed (n joints, one frame_id), so the CDR
bytes of a batch are one numpy structured array with explicit offsets, filled column by column
(test_recording checks the bytes equal rclpy's serialize_message). `decode` reads such bytes
back into columns (the report's fast path).
"""

from __future__ import annotations

import numpy as np

from rci_driver import protocol as wire

TYPE = "rci_msgs/msg/LoopCycle"
CDR_LE = b"\x00\x01\x00\x00"  # encapsulation: plain CDR, little endian

# (field, kind, size): kind "f8" "i8" "u8" "i4" "u4" "u1" "b1" scalars/arrays; "seq" a float64
# sequence of n; "str" the frame_id. In LoopCycle.msg order (the test compares with rclpy's).
FIELDS = (
    ("sec", "i4", 1), ("nanosec", "u4", 1), ("frame_id", "str", 0),
    ("message_id", "u8", 1), ("command_sent", "b1", 1), ("response_ns", "i8", 1),
    ("q", "seq", 0), ("dq_m", "seq", 0), ("tau_m", "seq", 0),
    ("pose_m", "f8", 16), ("psi_m", "f8", 1), ("tau_ext_in_base", "f8", 6),
    ("errors", "b1", wire.N_ERRORS), ("control_command_success_rate", "f8", 1),
    ("robot_mode", "u1", 1), ("controller_mode", "u1", 1), ("motion_generator_mode", "u1", 1),
    ("q_c", "seq", 0), ("pose_c", "f8", 16), ("psi_valid", "b1", 1), ("psi_c", "f8", 1),
    ("tau_c", "seq", 0), ("motion_generation_finished", "b1", 1),
)
SEQUENCES = tuple(name for name, kind, _ in FIELDS if kind == "seq")
_NUMPY = {"f8": "<f8", "i8": "<i8", "u8": "<u8", "i4": "<i4", "u4": "<u4", "u1": "u1",
          "b1": "u1"}
# LoopCycle field <- (LOG_DTYPE part, wire field) for the plain copies
_FROM_STATE = (("q", "q"), ("dq_m", "dq_m"), ("tau_m", "tau_m"))
_STATE_COPIES = ("pose_m", "toolTobase_pos_m"), ("psi_m", "psi_m"), (
    "tau_ext_in_base", "tau_ext_in_base"), ("errors", "errors"), (
    "control_command_success_rate", "control_command_success_rate"), (
    "robot_mode", "robot_mode"), ("controller_mode", "controller_mode"), (
    "motion_generator_mode", "motion_generator_mode")
_COMMAND_COPIES = ("pose_c", "toolTobase_pos_c"), ("psi_valid", "psi_valid"), (
    "psi_c", "psi_c"), ("motion_generation_finished", "motion_generation_finished")


def _align(pos: int, n: int) -> int:
    return (pos + n - 1) // n * n


def layout(n: int, frame_id: str) -> np.dtype:
    """The structured dtype of one serialized LoopCycle (encapsulation header included).

    CDR aligns each primitive to its size, counted from the end of the 4-byte header."""
    frame = frame_id.encode() + b"\x00"
    names, formats, offsets = ["_encap"], ["V4"], [0]
    pos = 0

    def put(name: str, fmt, align: int, size: int) -> None:
        nonlocal pos
        pos = _align(pos, align)
        names.append(name)
        formats.append(fmt)
        offsets.append(4 + pos)
        pos += size

    for name, kind, size in FIELDS:
        if kind == "str":
            put(name + "_len", "<u4", 4, 4)
            put(name, f"V{len(frame)}", 1, len(frame))
        elif kind == "seq":
            put(name + "_len", "<u4", 4, 4)
            if n:
                put(name, ("<f8", (n,)), 8, 8 * n)
        else:
            item = np.dtype(_NUMPY[kind]).itemsize
            fmt = _NUMPY[kind] if size == 1 else (_NUMPY[kind], (size,))
            put(name, fmt, item, item * size)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets,
                     "itemsize": 4 + pos})


class LoopCycleEncoder:
    """LOG_DTYPE records -> serialized LoopCycle messages, for one arm (its joint slots)."""

    def __init__(self, wire_slots=range(7), frame_id: str = "base") -> None:
        self.slots = np.asarray(list(wire_slots), dtype=np.intp)
        self.n = len(self.slots)
        self.frame_id = frame_id
        self.dtype = layout(self.n, frame_id)
        t = np.zeros((), self.dtype)
        t["_encap"] = np.void(CDR_LE)
        frame = frame_id.encode() + b"\x00"
        t["frame_id_len"] = len(frame)
        t["frame_id"] = np.void(frame)
        for name in SEQUENCES:
            t[name + "_len"] = self.n
        self._template = t.tobytes()

    @property
    def size(self) -> int:
        """Bytes of each message."""
        return self.dtype.itemsize

    def encode_array(self, records: np.ndarray) -> np.ndarray:
        """A batch of LOG_DTYPE records -> an array of `dtype` (one row per message)."""
        # (filling from bytes: numpy copies records of a nested dtype field by field, slowly)
        out = np.frombuffer(bytearray(self._template * len(records)), self.dtype)
        t_ns = log_times(records)
        out["sec"] = t_ns // 1_000_000_000
        out["nanosec"] = t_ns % 1_000_000_000
        state, cmd = records["state"], records["command"]
        sent = records["response_ns"] >= 0
        out["message_id"] = state["message_id"]
        out["command_sent"] = sent
        out["response_ns"] = records["response_ns"]
        if self.n:
            for dst, src in _FROM_STATE:
                out[dst] = state[src][:, self.slots]
            out["q_c"] = np.where(sent[:, None], cmd["q_c"][:, self.slots], 0.0)
            out["tau_c"] = np.where(sent[:, None], cmd["tau_c"][:, self.slots], 0.0)
        for dst, src in _STATE_COPIES:
            out[dst] = state[src]
        for dst, src in _COMMAND_COPIES:
            v = cmd[src]
            out[dst] = np.where(sent.reshape((-1,) + (1,) * (v.ndim - 1)), v, 0)
        return out

    def encode(self, records: np.ndarray) -> tuple[np.ndarray, list[bytes]]:
        """(log times in ns, one bytes object per message) for a batch of LOG_DTYPE records."""
        data = self.encode_array(records).tobytes()
        k = self.size
        return log_times(records), [data[i:i + k] for i in range(0, len(data), k)]


def log_times(records: np.ndarray) -> np.ndarray:
    """Each record's receive time (time.time() in the real-time child) in integer ns."""
    return np.round(records["t_recv"] * 1e9).astype(np.int64)


def _peek_layout(data: bytes) -> np.dtype | None:
    """The layout a serialized LoopCycle was written with, from its frame_id and q lengths."""
    if len(data) < 16 or data[:4] != CDR_LE:
        return None
    frame_len = int.from_bytes(data[12:16], "little")
    if frame_len < 1 or 16 + frame_len > len(data):
        return None
    frame = data[16:16 + frame_len - 1].decode(errors="replace")
    probe = layout(0, frame)
    at = probe.fields["q_len"][1]
    if at + 4 > len(data):
        return None
    n = int.from_bytes(data[at:at + 4], "little")
    dt = layout(n, frame) if n <= 64 else None
    return dt if dt is not None and dt.itemsize == len(data) else None


def decode(messages: list[bytes]) -> np.ndarray | None:
    """Serialized LoopCycles of one layout -> a structured array; None when they differ."""
    if not messages:
        return None
    dt = _peek_layout(messages[0])
    if dt is None or any(len(m) != dt.itemsize for m in messages):
        return None
    arr = np.frombuffer(b"".join(messages), dtype=dt)
    return arr if bool((arr["q_len"] == arr["q_len"][0]).all()) else None
