"""The RobotState the simulated controller sends: filled in place once per cycle.

Every field is written through a view made once (filling one is a copy, no lookup); what costs
(FK of the commanded joints, the elbow angles) is recomputed only when its input changed.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from rci_driver import protocol as wire
from rci_driver.protocol import ControllerMode
from rci_driver.sim.execute import CARTESIAN_MODES

if TYPE_CHECKING:
    from rci_driver.sim.robot import SimRobot


class StateReport:
    def __init__(self, robot: SimRobot) -> None:
        self.options = robot.options
        self.model = robot.model
        self.physics = robot.physics
        self.packing = robot.packing
        self.commanded = robot.executor
        self.h = robot.options.cycle_time
        n = self.n = robot.n
        self.state = rec = wire.new_state()
        contiguous = np.array_equal(robot.spec.wire_slots, np.arange(n))
        self._v = {name: rec[name] for name in wire.STATE_DTYPE.names}
        # n-joint views of the 7-wide fields (the unused slot of a 6-joint arm stays 0)
        self._jv = {name: (rec[name][:n] if contiguous else None) for name in wire.JOINT_FIELDS}
        self._psi_prev = 0.0
        self._psi_vel = 0.0
        self._psi_acc = 0.0
        self._tau_c_prev = np.zeros(n)
        self._tau_filtered = np.zeros(n)
        self._motor_filtered = np.zeros(n)
        self._tau_link_prev = np.zeros(n)
        self._stiff = np.zeros(6)
        self._psi_m_q = self._psi_c_q = self._fk_c_q = b""  # caches, keyed by their input bytes
        self._psi_m = self._psi_c = 0.0
        self._fk_c_T = np.eye(4)

    def _put(self, name: str, values) -> None:
        view = self._jv[name]
        if view is None:
            self.packing.pack(self._v[name], values)
        else:
            view[:] = values

    def fill(self, robot: SimRobot) -> None:
        ph, model, h, put, v = self.physics, self.model, self.h, self._put, self._v
        cmd = self.commanded
        v["message_id"][...] = robot.message_id
        put("q", ph.q)
        put("dq_m", ph.dq)
        put("q_c", cmd.q_c)
        put("dq_c", cmd.dq_c)
        put("ddq_c", cmd.ddq_c)
        v["toolTobase_pos_m"][:] = ph.T.ravel()
        if robot.moving and robot.ctrl in CARTESIAN_MODES:
            v["toolTobase_pos_c"][:] = cmd.T_c.ravel()
            v["toolTobase_vel_c"][:] = cmd.vel_c
            v["toolTobase_acc_c"][:] = cmd.acc_c
        else:
            v["toolTobase_pos_c"][:] = self._fk_c().ravel()
            np.dot(ph.J, cmd.dq_c, out=v["toolTobase_vel_c"])
            np.dot(ph.J, cmd.ddq_c, out=v["toolTobase_acc_c"])
        if self.n == 7:
            key = ph.q.tobytes()
            if key != self._psi_m_q:
                self._psi_m_q = key
                self._psi_m = model.elbow_angle(ph.q)
            v["psi_m"][...] = self._psi_m
            if cmd.psi_cmd is not None:
                psi_c = cmd.psi_cmd
            else:
                key = cmd.q_c.tobytes()
                if key != self._psi_c_q:
                    self._psi_c_q = key
                    self._psi_c = model.elbow_angle(cmd.q_c)
                psi_c = self._psi_c
            vel = math.remainder(psi_c - self._psi_prev, 2 * math.pi) / h
            self._psi_acc = (vel - self._psi_vel) / h
            self._psi_vel = vel
            self._psi_prev = psi_c
            v["psi_c"][...] = psi_c
            v["psi_vel_c"][...] = vel
            v["psi_acc_c"][...] = self._psi_acc
        tau = ph.tau_link
        a = ph.sensor_alpha
        self._tau_filtered += a * (tau - self._tau_filtered)
        put("tau_m", tau)
        put("tau_m_filtered", self._tau_filtered)
        tau_c = cmd.tau_c if robot.ctrl == ControllerMode.TORQUE else ph.tau_ctrl
        put("tau_c", tau_c)
        put("tau_vel_c", (tau_c - self._tau_c_prev) / h)
        self._tau_c_prev[:] = tau_c
        f = ph.f_est
        v["tau_ext_in_base"][:] = f
        R = ph.fc_rotation()
        np.dot(R.T, f[:3], out=self._stiff[:3])
        np.dot(R.T, f[3:], out=self._stiff[3:])
        v["tau_ext_in_stiff"][:] = self._stiff
        ratio, k = self.options.gear_ratio, ph.k_elastic
        put("theta_m", ratio * (ph.q + tau / k))
        put("theta_vel_m", ratio * (ph.dq + (tau - self._tau_link_prev) / (h * k)))
        self._tau_link_prev[:] = tau
        motor = ph.tau_motor / ratio
        self._motor_filtered += a * (motor - self._motor_filtered)
        put("motor_tau", motor)
        put("motor_tau_filtered", self._motor_filtered)
        v["errors"][:] = robot.errors
        v["control_command_success_rate"][...] = robot.loss.success_rate
        mg, cm = robot.modes
        v["motion_generator_mode"][...] = mg
        v["controller_mode"][...] = cm
        v["robot_mode"][...] = int(robot.robot_mode)

    def _fk_c(self) -> np.ndarray:
        """FK of the commanded joints, recomputed only when they change."""
        key = self.commanded.q_c.tobytes()
        if key != self._fk_c_q:
            self._fk_c_q = key
            self._fk_c_T = self.model.fk(self.commanded.q_c)
        return self._fk_c_T
