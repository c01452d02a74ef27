"""The RobotState the simulated controller sends: filled in place once per cycle.

Every field is written through a view made once, most computed straight into it; what costs (FK
and elbow angle of the commanded joints) is recomputed only when its input changed, the measured
elbow angle comes with the physics' kinematics.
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
        self.commanded = robot.executor
        self.h = robot.options.cycle_time
        n = self.n = robot.n
        self.state = rec = wire.new_state()
        self._v = {name: rec[name] for name in wire.STATE_DTYPE.names}
        # The joint fields are computed into n-arrays: the record's own n-joint views when the
        # arm's joints are its first wire slots (every model so far; the unused slot of a 6-joint
        # arm stays 0), else arrays packed into the record at the end of each fill.
        self._packing = robot.packing
        if robot.packing.contiguous:
            self._j = {name: rec[name][:n] for name in wire.JOINT_FIELDS}
            self._scatter: tuple[tuple[np.ndarray, np.ndarray], ...] = ()
        else:
            self._j = {name: np.zeros(n) for name in wire.JOINT_FIELDS}
            self._scatter = tuple((rec[name], self._j[name]) for name in wire.JOINT_FIELDS)
        self._T_m = rec["toolTobase_pos_m"].reshape(4, 4)  # row-major, as on the wire
        self._T_c_out = rec["toolTobase_pos_c"].reshape(4, 4)
        self._stiff = rec["tau_ext_in_stiff"]
        self._psi_prev = 0.0
        self._psi_vel = 0.0
        self._psi_acc = 0.0
        self._tau_c_prev = np.zeros(n)
        self._tau_link_prev = np.zeros(n)
        self._work = np.zeros(n)
        self._hk = self.h * self.physics.k_elastic
        self._q_c = b""  # the commanded joints _T_c and _psi_c are of (their bytes)
        self._T_c = np.eye(4)
        self._psi_c = 0.0

    def fill(self, robot: SimRobot) -> None:
        """Every field from the physics and the executed command: in place, no temporaries
        where an `out=` does (the simulator's cycle runs at real-time priority)."""
        ph, h, v, j, w = self.physics, self.h, self._v, self._j, self._work
        cmd = self.commanded
        v["message_id"][...] = robot.message_id
        j["q"][:] = ph.q
        j["dq_m"][:] = ph.dq
        j["q_c"][:] = cmd.q_c
        j["dq_c"][:] = cmd.dq_c
        j["ddq_c"][:] = cmd.ddq_c
        self._T_m[:] = ph.T
        key = cmd.q_c.tobytes()
        if key != self._q_c:  # FK and elbow angle of the commanded joints, one pass
            self._q_c = key
            self._T_c, self._psi_c = self.model.fk_and_elbow(cmd.q_c)
        if robot.moving and robot.ctrl in CARTESIAN_MODES:
            self._T_c_out[:] = cmd.T_c
            v["toolTobase_vel_c"][:] = cmd.vel_c
            v["toolTobase_acc_c"][:] = cmd.acc_c
        else:
            self._T_c_out[:] = self._T_c
            np.dot(ph.J, cmd.dq_c, out=v["toolTobase_vel_c"])
            np.dot(ph.J, cmd.ddq_c, out=v["toolTobase_acc_c"])
        if self.n == 7:
            v["psi_m"][...] = ph.psi
            psi_c = self._psi_c if cmd.psi_cmd is None else cmd.psi_cmd
            vel = math.remainder(psi_c - self._psi_prev, 2 * math.pi) / h
            self._psi_acc = (vel - self._psi_vel) / h
            self._psi_vel = vel
            self._psi_prev = psi_c
            v["psi_c"][...] = psi_c
            v["psi_vel_c"][...] = vel
            v["psi_acc_c"][...] = self._psi_acc
        tau = ph.tau_link
        a = ph.sensor_alpha
        j["tau_m"][:] = tau
        _low_pass(j["tau_m_filtered"], tau, a, w)
        tau_c = cmd.tau_c if robot.ctrl == ControllerMode.TORQUE else ph.tau_ctrl
        j["tau_c"][:] = tau_c
        out = j["tau_vel_c"]
        np.subtract(tau_c, self._tau_c_prev, out=out)
        out /= h
        self._tau_c_prev[:] = tau_c
        f = ph.f_est
        v["tau_ext_in_base"][:] = f
        R = ph.fc_rotation()
        np.dot(R.T, f[:3], out=self._stiff[:3])
        np.dot(R.T, f[3:], out=self._stiff[3:])
        ratio = self.options.gear_ratio
        out = j["theta_m"]  # ratio * (q + tau / k)
        np.divide(tau, ph.k_elastic, out=out)
        out += ph.q
        out *= ratio
        out = j["theta_vel_m"]  # ratio * (dq + (tau - tau_prev) / (h k))
        np.subtract(tau, self._tau_link_prev, out=out)
        out /= self._hk
        out += ph.dq
        out *= ratio
        self._tau_link_prev[:] = tau
        motor = j["motor_tau"]
        np.divide(ph.tau_motor, ratio, out=motor)
        _low_pass(j["motor_tau_filtered"], motor, a, w)
        for wide, values in self._scatter:
            self._packing.pack(wide, values)
        v["errors"][:] = robot.errors
        v["control_command_success_rate"][...] = robot.loss.success_rate
        mg, cm = robot.modes
        v["motion_generator_mode"][...] = mg
        v["controller_mode"][...] = cm
        v["robot_mode"][...] = int(robot.robot_mode)


def _low_pass(y: np.ndarray, x: np.ndarray, a: float, work: np.ndarray) -> None:
    """y += a (x - y), in place (the torque sensors' first-order lag)."""
    np.subtract(x, y, out=work)
    work *= a
    y += work
