"""RobotState snapshot -> ROS messages, built cheaply enough for 1 kHz (array.array, no lists).

Joint arrays arrive n long (wire.RobotState unpacks the 7-wide slots); poses are 4x4 row-major.
"""

from __future__ import annotations

import array

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose

from rci_driver import wire
from rci_driver.model import pose_to_xyz_quat


def doubles(a) -> array.array:
    """A float64 array as the array.array rclpy takes without per-element checks."""
    return array.array("d", np.ascontiguousarray(a, dtype=np.float64).tobytes())


def stamp(t: float) -> Time:
    sec = int(t)
    return Time(sec=sec, nanosec=int((t - sec) * 1e9))


def fill_pose(pose: Pose, T: np.ndarray) -> Pose:
    xyz, q = pose_to_xyz_quat(T)
    p, o = pose.position, pose.orientation
    p.x, p.y, p.z = float(xyz[0]), float(xyz[1]), float(xyz[2])
    o.x, o.y, o.z, o.w = float(q[0]), float(q[1]), float(q[2]), float(q[3])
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


def fill_robot_state(msg, state: wire.RobotState, model: str, motor_power: bool,
                     safety_stop: int, connected: bool) -> None:
    rec = state.record
    msg.model = model
    msg.message_id = int(rec["message_id"])
    for name in _RS_JOINT:
        setattr(msg, name, doubles(getattr(state, name)))
    msg.tool_to_base_pos_m = rec["toolTobase_pos_m"].astype(np.float64)
    msg.tool_to_base_pos_c = rec["toolTobase_pos_c"].astype(np.float64)
    fill_pose(msg.tcp_pose, rec["toolTobase_pos_m"].reshape(4, 4))
    msg.tool_to_base_vel_c = rec["toolTobase_vel_c"].astype(np.float64)
    msg.tool_to_base_acc_c = rec["toolTobase_acc_c"].astype(np.float64)
    msg.psi_m = float(rec["psi_m"])
    msg.psi_c = float(rec["psi_c"])
    msg.psi_vel_c = float(rec["psi_vel_c"])
    msg.psi_acc_c = float(rec["psi_acc_c"])
    msg.tau_ext_in_base = rec["tau_ext_in_base"].astype(np.float64)
    msg.tau_ext_in_stiff = rec["tau_ext_in_stiff"].astype(np.float64)
    errors = rec["errors"]
    msg.errors = [bool(e) for e in errors]
    msg.error_names = wire.error_names(errors) if errors.any() else []
    msg.control_command_success_rate = float(rec["control_command_success_rate"])
    msg.motion_generator_mode = int(rec["motion_generator_mode"])
    msg.controller_mode = int(rec["controller_mode"])
    msg.robot_mode = int(rec["robot_mode"])
    msg.motor_power = bool(motor_power)
    msg.safety_stop = int(safety_stop)
    msg.connected = bool(connected)
