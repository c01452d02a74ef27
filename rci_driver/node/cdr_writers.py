"""joint_states and robot_state written straight into their serialized bytes, for 1 kHz.

Filling an rclpy message and serializing it costs about 25 µs for a JointState and 55 µs for an
rci_msgs/RobotState (warm; more at 1 kHz with cold caches); the node published each at 1 kHz
and serialized each again for the recording. Their layout is fixed for one arm (the joint count
and the names do not change), so each is serialized once with its real strings and lengths,
`cdrsize.data_offsets` says where each field's data is. Per state, every byte that is one of
the state record's (a field, a joint's slot: its floats are little-endian doubles, as CDR's are;
the big-endian message_id reversed) comes over in one numpy take from [the record's bytes | the
message's template] (_Gather: a robot_state took 34 µs with a slice copy per field, ~10-16 µs
so), and what is computed (stamp, orientation, the TCP status) is packed in after. The bytes go
to the publisher (rclpy publishes bytes as the serialized message) and to the recording
unchanged. The test compares them with rclpy's serialization of the filled message.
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
    quaternion_of_rows,
)
from rci_driver.recording.cdrsize import data_offsets, serialize

_STAMP = struct.Struct("<iI")
_QUAT = struct.Struct("<4d")
_M16 = struct.Struct("<16d")  # a 4x4 pose of the state, row-major
_BYTE_FIELDS = ("motion_generator_mode", "controller_mode", "robot_mode")
_POSE_AT = _FIELD_AT["toolTobase_pos_m"]


class _Gather:
    """A message's bytes as one take from [a state's bytes | the message's template]: each
    copy (dst, src, length, reversed) puts state bytes at dst; every other byte is the
    template's. `out` is the message's buffer, for what the caller packs in after."""

    def __init__(self, template: bytes, copies) -> None:
        n = wire.STATE_DTYPE.itemsize
        self._ext = np.empty(n + len(template), np.uint8)
        self._ext[n:] = np.frombuffer(template, np.uint8)
        self._state = memoryview(self._ext)[:n]
        idx = np.arange(n, n + len(template), dtype=np.intp)
        for dst, src, k, rev in copies:
            assert dst + k <= len(template) and src + k <= n, (dst, src, k)
            at = np.arange(src, src + k)
            idx[dst:dst + k] = at[::-1] if rev else at
        self._idx = idx
        self.out = np.empty(len(template), np.uint8)

    def gather(self, raw: bytes) -> np.ndarray:
        self._state[:] = raw
        np.take(self._ext, self._idx, out=self.out)
        return self.out


def _joint_copies(packing: wire.JointPacking, fields, at: dict[str, int]) -> list:
    """(dst, src, 8, False) per joint of each (ros field, record field): the joint's wire slot."""
    return [(at[ros] + 8 * j, _FIELD_AT[rec] + 8 * int(slot), 8, False)
            for ros, rec in fields for j, slot in enumerate(packing.slots)]


class JointStateWriter:
    """sensor_msgs/JointState: stamp, position (q), velocity (dq_m), effort (tau_m)."""

    def __init__(self, packing: wire.JointPacking, names, frame_id: str) -> None:
        msg = JointState()
        msg.header.frame_id = frame_id
        msg.name = list(names)
        msg.position = msg.velocity = msg.effort = [0.0] * packing.n
        at = data_offsets(msg)
        self._stamp = at["header.stamp.sec"]
        fields = (("position", "q"), ("velocity", "dq_m"), ("effort", "tau_m"))
        self._g = _Gather(serialize(msg), _joint_copies(packing, fields, at))

    def write(self, rec: np.ndarray, sec: int, nanosec: int) -> bytes:
        out = self._g.gather(rec.tobytes())
        _STAMP.pack_into(out, self._stamp, sec, nanosec)
        return out.tobytes()


class RobotStateWriter:
    """rci_msgs/RobotState with no error bit set (its error_names, a list of strings, change the
    layout: `write` returns None then, and the caller fills the message instead)."""

    def __init__(self, packing: wire.JointPacking, model: str, frame_id: str) -> None:
        from rci_msgs.msg import RobotState as Msg

        msg = Msg()
        msg.header.frame_id = frame_id
        RobotStateFiller(packing, model).fill(msg, wire.new_state(), False, 0, False)
        at = data_offsets(msg)
        copies = _joint_copies(packing, [(name, name) for name in _RS_JOINT], at)
        # fixed-size fields and the elbow angles (four doubles in a row on both sides)
        copies += [(at[ros], src, 8 * count, False) for ros, src, count in _FIXED_AT]
        copies.append((at["psi_m"], _PSI_AT, 32, False))
        copies.append((at["errors"], _ERR_AT, wire.N_ERRORS, False))
        copies.append((at["control_command_success_rate"], _RATE_AT, 8, False))
        copies += [(at[name], _FIELD_AT[name], 1, False) for name in _BYTE_FIELDS]
        copies.append((at["message_id"], _FIELD_AT["message_id"], 8, True))  # big-endian there
        for axis, k in (("x", 3), ("y", 7), ("z", 11)):  # the pose's translation column
            copies.append((at[f"tcp_pose.position.{axis}"], _POSE_AT + 8 * k, 8, False))
        assert [at[f] - at["psi_m"] for f in ("psi_c", "psi_vel_c", "psi_acc_c")] == [8, 16, 24]
        self._g = _Gather(serialize(msg), copies)
        self._stamp = at["header.stamp.sec"]
        self._orientation = at["tcp_pose.orientation.x"]
        self._flags = (at["motor_power"], at["safety_stop"], at["connected"])
        self._errors = slice(_ERR_AT, _ERR_AT + wire.N_ERRORS)
        self._no_errors = bytes(wire.N_ERRORS)

    def write(self, rec: np.ndarray, sec: int, nanosec: int, motor_power: bool,
              safety_stop: int, connected: bool) -> bytes | None:
        raw = rec.tobytes()
        if raw[self._errors] != self._no_errors:
            return None
        out = self._g.gather(raw)
        _STAMP.pack_into(out, self._stamp, sec, nanosec)
        _QUAT.pack_into(out, self._orientation,
                        *quaternion_of_rows(_M16.unpack_from(raw, _POSE_AT)))
        power, stop, up = self._flags
        out[power] = 1 if motor_power else 0
        out[stop] = int(safety_stop)
        out[up] = 1 if connected else 0
        return out.tobytes()
