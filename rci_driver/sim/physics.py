"""The simulated arm: rigid-body dynamics (rci_driver.kinematics, Pinocchio) under the
controller's laws.

One step per 1 ms cycle, semi-implicit Euler (dq += h ddq; q += h dq). The impedance and torque
laws treat their stiffness, damping and the joint friction implicitly ((M + h D + h^2 K) ddq = ...),
so any stiffness the setters allow is stable without substeps; the position servo is a
critically damped computed-torque PD (w = 2 pi 35 Hz, w h = 0.22: stable explicitly) under which
the measured joints follow the command as a second-order low-pass (ramp lag 2 / w = 9 ms) unless
SimOptions.velocity_feedforward adds the commanded velocity.

Plant: M(q) ddq + C(q, dq) dq + g(q) + b dq = tau_motor + J(q)^T f_ext, with b the viscous joint
friction the controllers do not model (the position servo compensates it, as an integrator
would). The joint torque sensors read tau_link = tau_motor - b dq. Motors off: brakes hold q.
"""

from __future__ import annotations

import math
from enum import IntEnum

import numpy as np
import pinocchio as pin

from rci_driver.kinematics import RobotModel
from rci_driver.numeric import lag_gain  # a continuous lag, sampled
from rci_driver.protocol import DragSpace, DragType, FcFrameType
from rci_driver.sim.options import SimOptions
from rci_driver.spec import RobotSpec

_DRAG_CORRECTION = 10.0  # 1/s: how fast guiding pulls the locked directions back to the hold pose
_DLS_DAMPING = 1e-4  # damped least squares for guiding's Cartesian admittance
_LAMBDA_REG = 1e-6  # regularises the Cartesian inertia near singular poses


class Mode(IntEnum):
    OFF = 0  # motors off, brakes on
    HOLD = 1  # powered, servo holds q_t
    SERVO = 2  # joint / Cartesian position: servo tracks q_t, dq_t
    JOINT_IMPEDANCE = 3
    CARTESIAN_IMPEDANCE = 4
    TORQUE = 5
    DRAG = 6  # hand guiding: admittance on the external wrench, servo underneath


class Physics:
    def __init__(self, spec: RobotSpec, model: RobotModel, options: SimOptions,
                 q0: np.ndarray) -> None:
        n = spec.n
        self.spec = spec
        self.model = model
        self.n = n
        self.h = options.cycle_time
        wn = 2.0 * math.pi * options.servo_hz
        self.kp = wn * wn
        self.kd = 2.0 * wn
        self.ff = options.velocity_feedforward
        self.zeta = options.impedance_damping
        self.b = options.joint_friction
        self.drag_damping = options.drag_damping
        self.k_elastic = options.elastic_factor * np.array(spec.tau_max)
        self.mode = Mode.OFF
        # measured state
        self.q = np.array(q0, dtype=float)
        self.dq = np.zeros(n)
        self.ddq = np.zeros(n)
        self.tau_link = np.zeros(n)
        self.tau_motor = np.zeros(n)
        self.tau_ctrl = np.zeros(n)  # the controller's joint torque command, gravity excluded
        self.g = np.zeros(n)
        self.T = np.eye(4)
        self.J = np.zeros((6, n))
        self.v_tcp = np.zeros(6)
        self.psi = 0.0  # elbow angle at q (7-joint arms), kept with T and J
        self._psi_q = b""
        # external wrench (at the TCP, base axes): the true one and the controller's estimate
        self.f_ext = np.zeros(6)
        self.f_active = False
        self.f_est = np.zeros(6)
        self.tau_ext = np.zeros(n)  # J^T f_est: estimated external joint torques
        self.sensor_alpha = lag_gain(options.torque_sensor_hz, self.h)
        # targets
        self.q_t = self.q.copy()
        self.dq_t = np.zeros(n)
        self.T_t = np.eye(4)
        self.tau_t = np.zeros(n)
        # controller parameters
        self.K_joint = np.array(spec.joint_impedance_max, dtype=float)
        self.K_cart = np.array(spec.cartesian_impedance_max, dtype=float)
        self.F_desired = np.zeros(6)  # in the force-control frame
        self.fc_frame = np.eye(4)
        self.fc_type = FcFrameType.WORLD
        self.drag_space = DragSpace.CARTESIAN
        self.drag_type = DragType.FREE
        self._p_hold = np.zeros(3)
        self._R_hold = np.eye(3)
        self._R6 = np.zeros((6, 6))
        self._eye6 = np.eye(6)
        self._zeros = np.zeros(n)
        self._friction = np.full(n, self.b)
        self.update_kinematics()

    # -- mode changes ----------------------------------------------------------------------------

    def power_off(self) -> None:
        self.mode = Mode.OFF
        self.dq[:] = 0.0
        self.ddq[:] = 0.0

    def hold(self) -> None:
        """Hold where the arm is now (after a stop, a reflex, power on)."""
        self.mode = Mode.HOLD
        self.q_t[:] = self.q
        self.dq_t[:] = 0.0

    def start(self, mode: Mode) -> None:
        """Enter a motion mode with targets = the present state (nothing moves until commanded)."""
        self.mode = mode
        self.q_t[:] = self.q
        self.dq_t[:] = 0.0
        self.T_t[:] = self.T
        self.tau_t[:] = 0.0

    def start_drag(self, space: DragSpace, kind: DragType) -> None:
        self.start(Mode.DRAG)
        self.drag_space = space
        self.drag_type = kind
        self._p_hold[:] = self.T[:3, 3]
        self._R_hold[:] = self.T[:3, :3]

    def set_external_wrench(self, wrench) -> None:
        self.f_ext[:] = wrench
        self.f_active = bool(np.any(self.f_ext != 0.0))

    def set_sensor_filter(self, cutoff_hz: float) -> None:
        self.sensor_alpha = lag_gain(cutoff_hz, self.h)

    def teleport(self, q: np.ndarray) -> None:
        """Put the arm at q at rest (only while nothing runs; a test and setup aid)."""
        self.q[:] = q
        self.dq[:] = 0.0
        self.ddq[:] = 0.0
        self.q_t[:] = q
        self.dq_t[:] = 0.0
        self.update_kinematics()

    def fc_rotation(self) -> np.ndarray:
        """Axes of the force-control frame in base: world type fixed, tool/path on the flange."""
        R = self.fc_frame[:3, :3]
        if self.fc_type == FcFrameType.WORLD:
            return R
        R_flange = self.T[:3, :3] @ self.model.flange_T_tcp[:3, :3].T
        return R_flange @ R

    # -- one cycle -------------------------------------------------------------------------------

    def step(self) -> None:
        mode = self.mode
        if mode == Mode.OFF:
            self._brakes()
        elif mode in (Mode.HOLD, Mode.SERVO):
            self._servo()
        elif mode == Mode.DRAG:
            self._drag_targets()
            self._servo()
        elif mode == Mode.JOINT_IMPEDANCE:
            self._joint_impedance()
        elif mode == Mode.CARTESIAN_IMPEDANCE:
            self._cartesian_impedance()
        else:
            self._torque()
        if mode != Mode.OFF:
            self.q += self.h * self.dq
        self.f_est += self.sensor_alpha * (self.f_ext - self.f_est)
        self.update_kinematics()

    def update_kinematics(self) -> None:
        """Pose, Jacobian, TCP twist and estimated external joint torques at the present q."""
        self.T, self.J = self.model.fk_and_jacobian(self.q)
        key = self.q.tobytes()
        if key != self._psi_q:  # from the placements of the same pass: no second FK
            self._psi_q = key
            self.psi = self.model.elbow_angle_placed()
        np.dot(self.J, self.dq, out=self.v_tcp)
        np.dot(self.J.T, self.f_est, out=self.tau_ext)

    def _external_joint_torque(self) -> np.ndarray | float:
        return self.J.T @ self.f_ext if self.f_active else 0.0

    def _brakes(self) -> None:
        self.g = self.model.gravity(self.q)
        self.dq[:] = 0.0
        self.ddq[:] = 0.0
        self.tau_link[:] = self.g - self._external_joint_torque()
        self.tau_motor[:] = 0.0
        self.tau_ctrl[:] = 0.0

    def _servo(self) -> None:
        """Computed-torque PD on (q_t, dq_t); the wrench deflects it through the true dynamics."""
        q, dq = self.q, self.dq
        ddq_des = self.kp * (self.q_t - q) + self.kd * (self.ff * self.dq_t - dq)
        tau_id, self.g = self.model.torque_and_gravity(q, dq, ddq_des)
        if self.f_active:
            self.ddq = self.model.forward_dynamics(q, dq, tau_id, self.f_ext)
        else:
            self.ddq = ddq_des
        self.tau_link[:] = tau_id
        np.add(tau_id, self.b * dq, out=self.tau_motor)
        np.subtract(tau_id, self.g, out=self.tau_ctrl)
        dq += self.h * self.ddq

    def _implicit(self, M, K, D, rhs) -> None:
        """(M + h D + h^2 K) ddq = rhs, then dq += h ddq (K, D: n-vectors or n x n)."""
        h = self.h
        A = M.copy()
        diag = A.reshape(-1)[:: self.n + 1]  # a view of A's diagonal
        for X, w in ((D, h), (K, h * h)):
            if X.ndim == 1:
                diag += w * X
            else:
                A += w * X
        self.ddq = np.linalg.solve(A, rhs)
        self.dq += h * self.ddq

    def _joint_impedance(self) -> None:
        q, dq, h, K = self.q, self.dq, self.h, self.K_joint
        M = self.model.mass_matrix(q)
        nle = self.model.nonlinear_effects(q, dq)
        self.g = g = self.model.gravity(q)
        Dc = 2.0 * self.zeta * np.sqrt(K * np.diagonal(M))
        D = Dc + self.b
        rhs = K * (self.q_t - q - h * dq) - D * dq + g - nle + self._external_joint_torque()
        self._implicit(M, K, D, rhs)
        self.tau_motor[:] = K * (self.q_t - q - h * dq) - Dc * dq + g
        self._sensors_after_implicit()

    def _cartesian_impedance(self) -> None:
        q, dq, h, J = self.q, self.dq, self.h, self.J
        M = self.model.mass_matrix(q)
        nle = self.model.nonlinear_effects(q, dq)
        self.g = g = self.model.gravity(q)
        R = self.fc_rotation()
        R6 = self._R6
        R6[:3, :3] = R
        R6[3:, 3:] = R
        # damping ratio zeta on each axis of the force-control frame, with the TCP's inertia there
        lam_inv = J @ np.linalg.solve(M, J.T)
        lam = np.linalg.inv(lam_inv + _LAMBDA_REG * self._eye6)
        lam_fc = np.diagonal(R6.T @ lam @ R6)
        d = 2.0 * self.zeta * np.sqrt(self.K_cart * np.maximum(lam_fc, 0.0))
        Kb = (R6 * self.K_cart) @ R6.T
        Db = (R6 * d) @ R6.T
        e = self.model.pose_error(self.T_t, self.T)
        F_d = R6 @ self.F_desired
        Kq = J.T @ Kb @ J
        Dq = J.T @ Db @ J
        wrench = Kb @ e - Db @ self.v_tcp + F_d
        D = Dq + self.b * np.eye(self.n)
        rhs = J.T @ wrench - h * (Kq @ dq) + g - nle - self.b * dq + self._external_joint_torque()
        self._implicit(M, Kq, D, rhs)
        v_new = J @ dq
        self.tau_motor[:] = J.T @ (Kb @ (e - h * v_new) - Db @ v_new + F_d) + g
        self._sensors_after_implicit()

    def _torque(self) -> None:
        q, dq = self.q, self.dq
        M = self.model.mass_matrix(q)
        nle = self.model.nonlinear_effects(q, dq)
        self.g = g = self.model.gravity(q)
        self.tau_motor[:] = self.tau_t + g
        rhs = self.tau_motor - nle - self.b * dq + self._external_joint_torque()
        self._implicit(M, self._zeros, self._friction, rhs)
        self.tau_link[:] = self.tau_motor - self.b * dq
        self.tau_ctrl[:] = self.tau_t

    def _sensors_after_implicit(self) -> None:
        np.subtract(self.tau_motor, self.b * self.dq, out=self.tau_link)
        np.subtract(self.tau_motor, self.g, out=self.tau_ctrl)

    def _drag_targets(self) -> None:
        """Hand guiding: the servo target moves with the estimated external wrench (admittance)."""
        c_lin, c_rot, c_joint = self.drag_damping
        w, J = self.f_est, self.J
        if self.drag_space == DragSpace.JOINT:
            dq_d = (J.T @ w) / c_joint
        else:
            T = self.T
            v = np.empty(6)
            if self.drag_type in (DragType.TRANSLATION, DragType.FREE):
                v[:3] = w[:3] / c_lin
                self._p_hold[:] = T[:3, 3]
            else:
                v[:3] = _DRAG_CORRECTION * (self._p_hold - T[:3, 3])
            if self.drag_type in (DragType.ROTATION, DragType.FREE):
                v[3:] = w[3:] / c_rot
                self._R_hold[:] = T[:3, :3]
            else:
                v[3:] = _DRAG_CORRECTION * pin.log3(self._R_hold @ T[:3, :3].T)
            A = J @ J.T + _DLS_DAMPING * self._eye6
            dq_d = J.T @ np.linalg.solve(A, v)
        self.q_t += self.h * dq_d
        self.dq_t[:] = dq_d
