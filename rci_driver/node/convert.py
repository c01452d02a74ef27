"""RobotState snapshot -> ROS messages, built cheaply enough for 1 kHz (array.array, no lists).

Joint arrays arrive n long (wire.RobotState unpacks the 7-wide slots); poses are 4x4 row-major.
"""

from __future__ import annotations

import array
import math
import struct

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose

from rci_driver import protocol as wire


def doubles(a) -> array.array:
    """A float64 array as the array.array rclpy takes without per-element checks."""
    return array.array("d", np.ascontiguousarray(a, dtype=np.float64).tobytes())


def stamp(t: float) -> Time:
    sec = int(t)
    return Time(sec=sec, nanosec=int((t - sec) * 1e9))


def quaternion(T) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the rotation block of a 4x4 (or 16 row-major values)."""
    return quaternion_of_rows(np.ravel(T).tolist())


def quaternion_of_rows(m) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the rotation block of a 4x4 given as 16 row-major floats (a tuple that
    struct unpacked from a state's bytes); Shepperd's method in plain floats (pinocchio's
    binding costs ~10x more per call at 1 kHz)."""
    r00, r01, r02, _, r10, r11, r12, _, r20, r21, r22 = m[:11]
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        x, y, z, w = (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s, 0.25 * s
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2.0
        x, y, z, w = 0.25 * s, (r01 + r10) / s, (r02 + r20) / s, (r21 - r12) / s
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2.0
        x, y, z, w = (r01 + r10) / s, 0.25 * s, (r12 + r21) / s, (r02 - r20) / s
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2.0
        x, y, z, w = (r02 + r20) / s, (r12 + r21) / s, 0.25 * s, (r10 - r01) / s
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return x / n, y / n, z / n, w / n


def fill_pose(pose: Pose, T) -> Pose:
    T = np.reshape(T, (4, 4))
    p, o = pose.position, pose.orientation
    p.x, p.y, p.z = float(T[0, 3]), float(T[1, 3]), float(T[2, 3])
    o.x, o.y, o.z, o.w = quaternion(T)
    return pose


def fill_wrench(msg, w) -> None:
    f, t = msg.wrench.force, msg.wrench.torque
    f.x, f.y, f.z = float(w[0]), float(w[1]), float(w[2])
    t.x, t.y, t.z = float(w[3]), float(w[4]), float(w[5])


def fill_joint_state(msg, state: wire.RobotState) -> None:
    msg.position = doubles(state.q)
    msg.velocity = doubles(state.dq_m)
    msg.effort = doubles(state.tau_m)


_RS_JOINT = ("q", "q_c", "dq_m", "dq_c", "ddq_c", "tau_m", "tau_m_filtered", "tau_c", "tau_vel_c",
             "theta_m", "theta_vel_m", "motor_tau", "motor_tau_filtered")
_RS_FIXED = (("tool_to_base_pos_m", "toolTobase_pos_m"), ("tool_to_base_pos_c", "toolTobase_pos_c"),
             ("tool_to_base_vel_c", "toolTobase_vel_c"), ("tool_to_base_acc_c", "toolTobase_acc_c"),
             ("tau_ext_in_base", "tau_ext_in_base"), ("tau_ext_in_stiff", "tau_ext_in_stiff"))
_FIELD_AT = {name: wire.STATE_DTYPE.fields[name][1] for name in wire.STATE_DTYPE.names}
_NO_ERRORS = [False] * wire.N_ERRORS
_NO_ERROR_BYTES = bytes(wire.N_ERRORS)
_FIXED_AT = tuple((ros, _FIELD_AT[f], wire.STATE_DTYPE[f].shape[0]) for ros, f in _RS_FIXED)
_U64, _F64, _PSI = struct.Struct(">Q"), struct.Struct("<d"), struct.Struct("<4d")
_PSI_AT, _ERR_AT = _FIELD_AT["psi_m"], _FIELD_AT["errors"]
_RATE_AT = _FIELD_AT["control_command_success_rate"]
assert [_FIELD_AT[f] - _PSI_AT for f in ("psi_c", "psi_vel_c", "psi_acc_c")] == [8, 16, 24]


class RobotStateFiller:
    """Fills one reused rci_msgs/RobotState from a state record (about 4x cheaper than going
    through wire.RobotState and numpy per field: joint arrays are cut from the record's bytes)."""

    def __init__(self, packing: wire.JointPacking, model: str) -> None:
        self.packing = packing
        self.model = model
        n = packing.n
        self._joint = [(name, _FIELD_AT[name], _FIELD_AT[name] + 8 * n) for name in _RS_JOINT]
        # The generated class keeps each field in a slot "_<name>" behind a checking property.
        # Writing the slots of these already-typed arrays skips the checks (the hot path); if a
        # future generator changes that layout, the public names are used instead.
        from rci_msgs.msg import RobotState as Msg

        slots = set(getattr(Msg, "__slots__", ()))
        def slot(name):
            return f"_{name}" if f"_{name}" in slots else name
        self._joint_slots = [(slot(name), a, b) for name, a, b in self._joint]
        self._fixed_slots = [(slot(ros), at, count) for ros, at, count in _FIXED_AT]

    def fill(self, msg, rec: np.ndarray, motor_power: bool, safety_stop: int,
             connected: bool) -> None:
        raw = rec.tobytes()
        if self.packing.contiguous:
            for slot, a, b in self._joint_slots:
                setattr(msg, slot, array.array("d", raw[a:b]))
        else:
            state = wire.RobotState(rec, self.packing)
            for name, _, _ in self._joint:
                setattr(msg, name, doubles(getattr(state, name)))
        msg.model = self.model
        msg.message_id = _U64.unpack_from(raw, _FIELD_AT["message_id"])[0]
        for slot, at, count in self._fixed_slots:
            setattr(msg, slot, np.frombuffer(raw, np.float64, count, at))
        fill_pose(msg.tcp_pose, msg.tool_to_base_pos_m)
        msg.psi_m, msg.psi_c, msg.psi_vel_c, msg.psi_acc_c = _PSI.unpack_from(raw, _PSI_AT)
        errors = raw[_ERR_AT:_ERR_AT + wire.N_ERRORS]
        if errors != _NO_ERROR_BYTES:
            msg.errors = [bool(e) for e in errors]
            msg.error_names = wire.error_names(errors)
        else:
            msg.errors = _NO_ERRORS
            msg.error_names = []
        (msg.control_command_success_rate,) = _F64.unpack_from(raw, _RATE_AT)
        msg.motion_generator_mode = raw[_FIELD_AT["motion_generator_mode"]]
        msg.controller_mode = raw[_FIELD_AT["controller_mode"]]
        msg.robot_mode = raw[_FIELD_AT["robot_mode"]]
        msg.motor_power = bool(motor_power)
        msg.safety_stop = int(safety_stop)
        msg.connected = bool(connected)
