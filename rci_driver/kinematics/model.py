"""RobotModel: the kinematics and rigid-body dynamics of one xMate arm, on Pinocchio.

The Pinocchio model is built in code from `RobotSpec` (config/robots/<model>.yaml), no URDF, so
the DH table and the inertias live in one data file:

* standard DH, T_i = Rz(theta_i + q_i) Tz(d_i) Tx(a_i) Rx(alpha_i);
* joint 1 sits at the base origin; joint k (k > 1) is placed at the static DH transform of link
  k-1, Rz(theta) Tz(d) Tx(a) Rx(alpha); each joint is a revolute joint about its local z;
* the body of joint i is the joint frame after its rotation q_i; link i's mass, centre of mass
  and inertia about the centre of mass are expressed in that frame (as the yaml says);
* "flange" is an operational frame on the last body, at the static DH transform of link n;
  "tcp" is a frame at flange * flange_T_tcp (identity until `set_tcp`);
* a payload set with `set_load` is rigidly attached at the flange and added to the last body;
* gravity is -9.81 m/s^2 along base z; no friction.

The elbow angle is defined in kinematics.elbow, the inverse kinematics live in kinematics.ik;
the methods here are their entry points.

Not thread-safe: each RobotModel owns one pinocchio.Data that every call reuses (no per-call
allocation beyond the returned arrays); give each thread its own RobotModel.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from rci_driver.geometry import pose_problem
from rci_driver.kinematics.elbow import arm_angle
from rci_driver.kinematics.ik import IKSolver
from rci_driver.spec import RobotSpec

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def dh_placement(a: float, alpha: float, d: float, theta: float) -> pin.SE3:
    """Static DH transform Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    R = np.array([[ct, -st * ca, st * sa], [st, ct * ca, -ct * sa], [0.0, sa, ca]])
    return pin.SE3(R, np.array([a * ct, a * st, d]))


class RobotModel:
    """Kinematics and rigid-body dynamics of one xMate arm, with its TCP and payload."""

    def __init__(self, spec: RobotSpec) -> None:
        self.spec = spec
        self.n = n = spec.n
        m = pin.Model()
        m.name = spec.model
        m.gravity = pin.Motion(np.array([0.0, 0.0, -9.81]), np.zeros(3))
        self._dh = [
            dh_placement(spec.dh_a[i], spec.dh_alpha[i], spec.dh_d[i], spec.dh_theta[i])
            for i in range(n)
        ]
        parent = 0
        for i in range(n):
            placement = pin.SE3.Identity() if i == 0 else self._dh[i - 1]
            parent = m.addJoint(
                parent, pin.JointModelRZ(), placement, f"joint{i + 1}",
                np.array([spec.tau_max[i]]), np.array([spec.dq_max[i]]),
                np.array([spec.q_min[i]]), np.array([spec.q_max[i]]),
            )
            link = spec.links[i]
            m.appendBodyToJoint(parent, pin.Inertia(link.mass, link.com, link.inertia),
                                pin.SE3.Identity())
            m.addFrame(pin.Frame(f"link{i + 1}", parent, pin.SE3.Identity(), pin.FrameType.BODY),
                       False)
        self._jn = parent  # index of the last joint
        self._flange_placement = self._dh[n - 1]
        self._flange_id = m.addFrame(
            pin.Frame("flange", parent, self._flange_placement, pin.FrameType.OP_FRAME), False)
        self.tcp_id = m.addFrame(  # public: kinematics.ik solves for this frame
            pin.Frame("tcp", parent, self._flange_placement, pin.FrameType.OP_FRAME), False)
        self._last_inertia = pin.Inertia(m.inertias[parent])
        self.pin_model = m
        self.pin_data = m.createData()
        self.q_min = np.array(spec.q_min)
        self.q_max = np.array(spec.q_max)
        self.flange_T_tcp = np.eye(4)
        self.load = (0.0, np.zeros(3), np.zeros((3, 3)))
        # called (in the setter's thread) after set_tcp / set_load changed the tool or payload:
        # what derives from them (the node's robot_description) hears of it, never polls
        self.on_change: list[Callable[[], None]] = []
        self._ik = IKSolver(self, self._dh[0].translation.copy())

    # -- configuration -----------------------------------------------------------------------

    def set_tcp(self, flange_T_tcp: np.ndarray) -> None:
        """Set the tool: the TCP pose in the flange frame (4x4)."""
        problem = pose_problem(flange_T_tcp)
        if problem:
            raise ValueError(f"flange_T_tcp: {problem}")
        T = np.array(flange_T_tcp, dtype=float)
        self.flange_T_tcp = T
        self.pin_model.frames[self.tcp_id].placement = self._flange_placement * pin.SE3(T)
        self._changed()

    def set_load(self, mass: float, com: np.ndarray, inertia: np.ndarray) -> None:
        """Attach a payload rigidly at the flange: mass (kg), com (3,) in the flange frame,
        inertia (3x3 or 9) about the com in flange axes. mass 0 removes it."""
        mass = float(mass)
        com = np.asarray(com, dtype=float).reshape(-1)
        inertia = np.asarray(inertia, dtype=float)
        if not math.isfinite(mass) or mass < 0.0:
            raise ValueError(f"load mass {mass!r} kg must be finite and >= 0")
        if com.shape != (3,) or not np.all(np.isfinite(com)):
            raise ValueError(f"load com must be 3 finite values (m), got {com.tolist()}")
        if inertia.size != 9 or not np.all(np.isfinite(inertia)):
            raise ValueError(
                f"load inertia must be 3x3 or 9 finite values, got shape {inertia.shape}")
        inertia = inertia.reshape(3, 3)
        if np.max(np.abs(inertia - inertia.T)) > 1e-9:
            raise ValueError(f"load inertia must be symmetric, got {inertia.tolist()}")
        if np.min(np.linalg.eigvalsh(inertia)) < -1e-12:
            raise ValueError(f"load inertia must be positive semi-definite, got {inertia.tolist()}")
        total = pin.Inertia(self._last_inertia)
        if mass > 0.0:
            total += self._flange_placement.act(pin.Inertia(mass, com, inertia))
        self.pin_model.inertias[self._jn] = total
        self.load = (mass, com.copy(), inertia.copy()) if mass > 0.0 else (
            0.0, np.zeros(3), np.zeros((3, 3)))
        self._changed()

    def _changed(self) -> None:
        for listener in self.on_change:
            listener()

    # -- kinematics --------------------------------------------------------------------------

    def _q(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.n,):
            raise ValueError(
                f"q must have {self.n} values for {self.spec.model}, got shape {q.shape}")
        return q

    def fk(self, q) -> np.ndarray:
        """TCP pose in base, 4x4."""
        m, d = self.pin_model, self.pin_data
        pin.forwardKinematics(m, d, self._q(q))
        return pin.updateFramePlacement(m, d, self.tcp_id).homogeneous

    def flange_pose(self, q) -> np.ndarray:
        """Flange pose in base, 4x4."""
        m, d = self.pin_model, self.pin_data
        pin.forwardKinematics(m, d, self._q(q))
        return pin.updateFramePlacement(m, d, self._flange_id).homogeneous

    def jacobian(self, q) -> np.ndarray:
        """6xn geometric Jacobian of the TCP, base axes (rows v, w; LOCAL_WORLD_ALIGNED)."""
        return pin.computeFrameJacobian(self.pin_model, self.pin_data, self._q(q), self.tcp_id,
                                        _LWA)

    def fk_and_jacobian(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(TCP pose 4x4, 6xn Jacobian) in one kinematics pass."""
        m, d = self.pin_model, self.pin_data
        pin.computeJointJacobians(m, d, self._q(q))
        T = pin.updateFramePlacement(m, d, self.tcp_id).homogeneous
        return T, pin.getFrameJacobian(m, d, self.tcp_id, _LWA)

    def elbow_angle(self, q) -> float:
        """Arm angle psi of a 7-joint arm (kinematics.elbow); 0.0 for 6-joint arms."""
        if self.n != 7:
            return 0.0
        pin.forwardKinematics(self.pin_model, self.pin_data, self._q(q))
        return self.elbow_angle_placed()

    def fk_and_elbow(self, q) -> tuple[np.ndarray, float]:
        """(TCP pose 4x4, elbow angle psi) in one kinematics pass."""
        m, d = self.pin_model, self.pin_data
        pin.forwardKinematics(m, d, self._q(q))
        return pin.updateFramePlacement(m, d, self.tcp_id).homogeneous, self.elbow_angle_placed()

    def elbow_angle_placed(self) -> float:
        """psi of the joint placements the last kinematics pass (fk, fk_and_jacobian, ...) left
        in pin_data: the elbow angle of that q without a second pass; 0.0 for 6-joint arms."""
        if self.n != 7:
            return 0.0
        return arm_angle(self.pin_model, self.pin_data, with_gradient=False)[0]

    def elbow_gradient(self, q) -> tuple[float, np.ndarray]:
        """(psi, d psi / d q) for a 7-joint arm; used by IK and tests."""
        if self.n != 7:
            return 0.0, np.zeros(self.n)
        pin.computeJointJacobians(self.pin_model, self.pin_data, self._q(q))
        return arm_angle(self.pin_model, self.pin_data, with_gradient=True)

    @staticmethod
    def pose_error(T_target, T_current) -> np.ndarray:
        """6-vector (p_target - p_current, log3(R_target R_current^T)), base axes."""
        T_target = np.asarray(T_target, dtype=float)
        T_current = np.asarray(T_current, dtype=float)
        e = np.empty(6)
        e[:3] = T_target[:3, 3] - T_current[:3, 3]
        e[3:] = pin.log3(T_target[:3, :3] @ T_current[:3, :3].T)
        return e

    # -- inverse kinematics (kinematics.ik) --------------------------------------------------

    def ik_track(self, pose: np.ndarray, q_prev: np.ndarray, psi: float | None = None,
                 tol: float = 1e-6, max_iter: int = 100,
                 max_step: np.ndarray | None = None) -> np.ndarray:
        """IK for a pose streamed at 1 kHz: the solution on the branch of q_prev, continuous;
        the elbow angle psi is held (the given one, else q_prev's). See IKSolver.track."""
        return self._ik.track(pose, q_prev, psi, tol, max_iter, max_step)

    def ik(self, pose: np.ndarray, q_seed, psi: float | None = None, tol: float = 1e-6,
           max_iter: int = 100) -> np.ndarray:
        """Joint angles for a TCP pose, nearest to q_seed, inside the joint limits; with psi
        (rad, 7-joint arms) at that elbow angle. IKError when none is found. See
        IKSolver.solve."""
        return self._ik.solve(pose, q_seed, psi, tol, max_iter)

    # -- dynamics ----------------------------------------------------------------------------

    def inverse_dynamics(self, q, dq, ddq):
        """(total, inertial, coriolis, gravity) joint torques without friction, load included:
        total = M ddq + C dq + g."""
        m, d = self.pin_model, self.pin_data
        q, dq, ddq = self._q(q), self._q(dq), self._q(ddq)
        total = pin.rnea(m, d, q, dq, ddq)
        nle = pin.nonLinearEffects(m, d, q, dq)
        g = pin.computeGeneralizedGravity(m, d, q)
        return total, total - nle, nle - g, g

    def torque_and_gravity(self, q, dq, ddq) -> tuple[np.ndarray, np.ndarray]:
        """(M ddq + C dq + g, g): inverse_dynamics' total and gravity in two passes, not three
        (the simulator's servo, every cycle)."""
        m, d = self.pin_model, self.pin_data
        q = self._q(q)
        return (pin.rnea(m, d, q, self._q(dq), self._q(ddq)),
                pin.computeGeneralizedGravity(m, d, q))

    def gravity(self, q) -> np.ndarray:
        return pin.computeGeneralizedGravity(self.pin_model, self.pin_data, self._q(q))

    def mass_matrix(self, q) -> np.ndarray:
        M = pin.crba(self.pin_model, self.pin_data, self._q(q))  # upper triangle filled
        return np.triu(M) + np.triu(M, 1).T

    def nonlinear_effects(self, q, dq) -> np.ndarray:
        """C(q, dq) dq + g(q)."""
        return pin.nonLinearEffects(self.pin_model, self.pin_data, self._q(q), self._q(dq))

    def forward_dynamics(self, q, dq, tau, f_ext_base: np.ndarray | None = None) -> np.ndarray:
        """ddq (ABA). f_ext_base: wrench (force, torque) applied at the TCP, base axes."""
        m, d = self.pin_model, self.pin_data
        q, dq, tau = self._q(q), self._q(dq), self._q(tau)
        if f_ext_base is not None:
            f = np.asarray(f_ext_base, dtype=float)
            if f.shape != (6,):
                raise ValueError(f"f_ext_base must be a 6-vector (force, torque), got {f.shape}")
            J = pin.computeFrameJacobian(m, d, q, self.tcp_id, _LWA)
            tau = tau + J.T @ f  # generalised force of a wrench at the TCP (power f.v + t.w)
        return pin.aba(m, d, q, dq, tau)
