"""joint_states and robot_state written straight into their serialized bytes, for 1 kHz.

Filling an rclpy message and serializing it costs about 25 µs for a JointState and 55 µs for an
rci_msgs/RobotState (warm; more at 1 kHz with cold caches); the node published each at 1 kHz
and serialized each again for the recording. Their layout is fixed for one arm (the joint count
and the names do not change), so each is serialized once with its real strings and lengths,
`cdrsize.data_offsets` says where each field's data is, and per state the changing bytes are
copied in from the state record (its floats are little-endian doubles, as CDR's are) or packed.
The bytes go to the publisher (rclpy publishes bytes as the serialized message) and to the
recording unchanged. The test compares them with rclpy's serialization of the filled message.
"""

from __future__ import annotations

import struct

import numpy as np
from sensor_msgs.msg import JointState

from rci_driver import protocol as wire
from rci_driver.node.convert import (
    _ERR_AT,
    _FIELD_AT,
    _FIXED_AT,
    _PSI_AT,
    _RATE_AT,
    _RS_JOINT,
    RobotStateFiller,
    quaternion,
)
from rci_driver.node.convert import _U64 as _U64_BE
from rci_driver.recording.cdrsize import data_offsets, serialize

_STAMP = struct.Struct("<iI")
_U64 = struct.Struct("<Q")
_POSE = struct.Struct("<7d")
_BYTE_FIELDS = ("motion_generator_mode", "controller_mode", "robot_mode")


def _joint_copies(packing: wire.JointPacking, names, at: dict[str, int]):
    """(dst, src, length) byte copies of n-joint fields when the arm's joints sit in the first n
    wire slots; None when they do not (then each is unpacked)."""
    if not packing.contiguous:
        return None
    return [(at[ros], _FIELD_AT[rec], 8 * packing.n) for ros, rec in names]


def _write_joints(buf: bytearray, rec: np.ndarray, raw: bytes, copies, unpack,
                  packing: wire.JointPacking) -> None:
    """The n-joint fields into buf: byte copies from the record, or unpacked from its slots."""
    if copies is not None:
        for dst, src, k in copies:
            buf[dst:dst + k] = raw[src:src + k]
    else:
        for dst, name in unpack:
            v = packing.unpack(rec[name]).astype("<f8").tobytes()
            buf[dst:dst + len(v)] = v


class JointStateWriter:
    """sensor_msgs/JointState: stamp, position (q), velocity (dq_m), effort (tau_m)."""

    def __init__(self, packing: wire.JointPacking, names, frame_id: str) -> None:
        self.packing = packing
        msg = JointState()
        msg.header.frame_id = frame_id
        msg.name = list(names)
        msg.position = msg.velocity = msg.effort = [0.0] * packing.n
        self._buf = bytearray(serialize(msg))
        at = data_offsets(msg)
        self._stamp = at["header.stamp.sec"]
        fields = (("position", "q"), ("velocity", "dq_m"), ("effort", "tau_m"))
        self._copies = _joint_copies(packing, fields, at)
        self._unpack = [(at[ros], rec) for ros, rec in fields]

    def write(self, rec: np.ndarray, sec: int, nanosec: int) -> bytes:
        buf = self._buf
        _STAMP.pack_into(buf, self._stamp, sec, nanosec)
        _write_joints(buf, rec, rec.tobytes(), self._copies, self._unpack, self.packing)
        return bytes(buf)


class RobotStateWriter:
    """rci_msgs/RobotState with no error bit set (its error_names, a list of strings, change the
    layout: `write` returns None then, and the caller fills the message instead)."""

    def __init__(self, packing: wire.JointPacking, model: str, frame_id: str) -> None:
        from rci_msgs.msg import RobotState as Msg

        self.packing = packing
        msg = Msg()
        msg.header.frame_id = frame_id
        RobotStateFiller(packing, model).fill(msg, wire.new_state(), False, 0, False)
        self._buf = bytearray(serialize(msg))
        at = self._at = data_offsets(msg)
        joint = [(name, name) for name in _RS_JOINT]
        self._copies = _joint_copies(packing, joint, at)
        self._unpack = [(at[name], name) for name in _RS_JOINT]
        # fixed-size fields and the elbow angles (four doubles in a row on both sides)
        fixed = [(at[ros], src, 8 * count) for ros, src, count in _FIXED_AT]
        fixed.append((at["psi_m"], _PSI_AT, 32))
        fixed.append((at["errors"], _ERR_AT, wire.N_ERRORS))
        fixed.append((at["control_command_success_rate"], _RATE_AT, 8))
        fixed += [(at[name], _FIELD_AT[name], 1) for name in _BYTE_FIELDS]
        assert [at[f] - at["psi_m"] for f in ("psi_c", "psi_vel_c", "psi_acc_c")] == [8, 16, 24]
        self._fixed = fixed
        self._errors = slice(_ERR_AT, _ERR_AT + wire.N_ERRORS)
        self._no_errors = bytes(wire.N_ERRORS)

    def write(self, rec: np.ndarray, sec: int, nanosec: int, motor_power: bool,
              safety_stop: int, connected: bool) -> bytes | None:
        raw = rec.tobytes()
        if raw[self._errors] != self._no_errors:
            return None
        buf, at = self._buf, self._at
        _STAMP.pack_into(buf, at["header.stamp.sec"], sec, nanosec)
        _U64.pack_into(buf, at["message_id"], _U64_BE.unpack_from(raw, _FIELD_AT["message_id"])[0])
        _write_joints(buf, rec, raw, self._copies, self._unpack, self.packing)
        for dst, src, k in self._fixed:
            buf[dst:dst + k] = raw[src:src + k]
        T = np.frombuffer(raw, "<f8", 16, _FIELD_AT["toolTobase_pos_m"])
        _POSE.pack_into(buf, at["tcp_pose.position.x"], float(T[3]), float(T[7]), float(T[11]),
                        *quaternion(T))
        buf[at["motor_power"]] = 1 if motor_power else 0
        buf[at["safety_stop"]] = int(safety_stop)
        buf[at["connected"]] = 1 if connected else 0
        return bytes(buf)
