"""Robot model library (the SDK's `Model`, rci-manual.md section 3.4) on Pinocchio.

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

Elbow (arm) angle of the 7-joint arms. The manual gives none, so this is the project's definition:
S = shoulder point (joint 1/2 axes intersection, height d1 on the base z axis), E = elbow point
(origin of the joint-4 frame, where the joint 3/4 axes meet), W = wrist point (joint 5/6/7 axes
intersection; fixed by the flange pose: W = p_flange - d7 z_flange). With u = (W - S)/|W - S|,
psi is the angle about u, right-hand positive, from the reference half-plane (spanned by u and the
base z axis, on the +z side) to the half-plane of the elbow (spanned by u and E - S, on E's side).
When u is parallel to base z the base x axis is the reference instead. psi lies in (-pi, pi];
psi = 0 means "elbow up" in the vertical plane through S and W. When E lies on the line S-W (arm
stretched) psi is undefined; we return 0.0 there. For 6-joint arms `elbow_angle` returns 0.0.
How it behaves (test/test_model.py checks each): joint 1 turns the whole arm about base z and
never changes psi; the planar family (q3 = q5 = 0) has psi = 0 when q2 and q4 bend the same way
and psi = pi when they bend opposite ways; with q2 != 0, joint 3 turns the elbow plane and psi
grows with q3 (d psi / d q3 ~ 1 near that family); with q2 = 0 the elbow sits on base z, i.e. in
the reference plane, so joint 3 only spins the arm about z and psi stays 0. Near q4 = 0 the elbow
is close to the line S-W and psi is ill-conditioned (it jumps by ~pi as q4 changes sign).

Not thread-safe: each RobotModel owns one pinocchio.Data that every call reuses (no per-call
allocation beyond the returned arrays); give each thread its own RobotModel.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from rci_driver.spec import RobotSpec

__all__ = [
    "IKError",
    "RobotModel",
    "dh_placement",
    "is_valid_pose",
    "pose_problem",
    "pose_to_xyz_quat",
    "xyz_quat_to_pose",
]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_PARALLEL_EPS = 1e-9  # |u x z| below this: S->W is vertical, use base x as the reference
_STRETCHED_EPS = 1e-9  # distance of E from line S-W below this (m): psi undefined
_NEAREST_TOL = 1e-4  # rad: null-space step left when IK stops pulling towards the seed
_STALL_ITERS = 15  # IK iterations without a 1 % better residual before a run gives up
# ik_track: damping floor (lambda^2, m^2 / rad^2): below a singular value of ~1e-3 a component
# is damped rather than amplified; above ~3e-2 the step is within 0.1 % of the undamped one
_TRACK_DAMPING = 1e-6
_TRACK_ACCEPT = 1e-5  # ik_track: residual (m, rad) accepted when the damped run stalls


class IKError(ValueError):
    """Inverse kinematics failed; the message says why and gives the residual."""


# ---------------------------------------------------------------------------------------------
# pose helpers


def pose_problem(T, tol: float = 1e-5) -> str | None:
    """Why T is not a valid homogeneous pose, or None if it is.

    Checks what the vendor client checks (bottom row (0, 0, 0, 1), unit rotation columns, tol
    1e-5; rci-wire.md section 2) and, stricter, orthogonal columns and a right-handed frame.
    """
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        return f"pose must be 4x4, got shape {T.shape}"
    if not np.all(np.isfinite(T)):
        return "pose contains NaN or infinity"
    bottom = T[3]
    if np.max(np.abs(bottom - (0.0, 0.0, 0.0, 1.0))) > tol:
        return f"pose bottom row is {bottom.tolist()}, must be (0, 0, 0, 1) within {tol:g}"
    R = T[:3, :3]
    norms = np.linalg.norm(R, axis=0)
    if np.max(np.abs(norms - 1.0)) > tol:
        return f"pose rotation column norms are {norms.tolist()}, must be 1 within {tol:g}"
    off = R.T @ R - np.eye(3)
    if np.max(np.abs(off)) > tol:
        return ("pose rotation columns are not orthogonal "
                f"(max |R^T R - I| = {np.max(np.abs(off)):.3g})")
    if np.linalg.det(R) < 0.0:
        return "pose rotation is a reflection (det < 0)"
    return None


def is_valid_pose(T, tol: float = 1e-5) -> bool:
    """True when T is a 4x4 rigid transform (see `pose_problem`)."""
    return pose_problem(T, tol) is None


def pose_to_xyz_quat(T) -> tuple[np.ndarray, np.ndarray]:
    """4x4 pose -> (xyz (3,), quaternion (x, y, z, w)) in ROS order."""
    T = np.asarray(T, dtype=float)
    quat = pin.Quaternion(T[:3, :3].copy())
    quat.normalize()
    return T[:3, 3].copy(), np.array([quat.x, quat.y, quat.z, quat.w])


def xyz_quat_to_pose(xyz, quat_xyzw) -> np.ndarray:
    """(xyz, quaternion (x, y, z, w)) -> 4x4 pose; the quaternion is normalised."""
    q = np.asarray(quat_xyzw, dtype=float).reshape(4)
    norm = float(np.linalg.norm(q))
    if not math.isfinite(norm) or norm < 1e-9:
        raise ValueError(f"quaternion {q.tolist()} has no direction (norm {norm:g})")
    x, y, z, w = q / norm
    T = np.eye(4)
    T[:3, :3] = pin.Quaternion(w, x, y, z).toRotationMatrix()
    T[:3, 3] = np.asarray(xyz, dtype=float).reshape(3)
    return T


def dh_placement(a: float, alpha: float, d: float, theta: float) -> pin.SE3:
    """Static DH transform Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    R = np.array([[ct, -st * ca, st * sa], [st, ct * ca, -ct * sa], [0.0, sa, ca]])
    return pin.SE3(R, np.array([a * ct, a * st, d]))


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


# ---------------------------------------------------------------------------------------------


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
        self._tcp_id = m.addFrame(
            pin.Frame("tcp", parent, self._flange_placement, pin.FrameType.OP_FRAME), False)
        self._last_inertia = pin.Inertia(m.inertias[parent])
        self.pin_model = m
        self.pin_data = m.createData()
        self.q_min = np.array(spec.q_min)
        self.q_max = np.array(spec.q_max)
        self.flange_T_tcp = np.eye(4)
        self.load = (0.0, np.zeros(3), np.zeros((3, 3)))
        # max distance from the shoulder (origin of DH frame 1) to the flange, stretched arm
        self._reach_flange = float(sum(math.hypot(spec.dh_a[i], spec.dh_d[i]) for i in range(1, n)))
        self._rng = np.random.default_rng(0)
        # closed-form IK seeds when the 6-joint arm has the xMate3/xMate7 structure
        self._wrist6 = None
        half = math.pi / 2
        if (n == 6 and np.allclose(spec.dh_a[[0, 2, 3, 4, 5]], 0.0)
                and np.allclose(spec.dh_d[[1, 2, 4]], 0.0)
                and np.allclose(spec.dh_alpha, [-half, 0.0, half, -half, half, 0.0])
                and spec.dh_a[1] > 0.0 and spec.dh_d[3] > 0.0):
            self._wrist6 = (float(spec.dh_a[1]), float(spec.dh_d[0]), float(spec.dh_d[3]),
                            float(spec.dh_d[5]))

    # -- configuration -----------------------------------------------------------------------

    def set_tcp(self, flange_T_tcp: np.ndarray) -> None:
        """Set the tool: the TCP pose in the flange frame (4x4)."""
        problem = pose_problem(flange_T_tcp)
        if problem:
            raise ValueError(f"flange_T_tcp: {problem}")
        T = np.array(flange_T_tcp, dtype=float)
        self.flange_T_tcp = T
        self.pin_model.frames[self._tcp_id].placement = self._flange_placement * pin.SE3(T)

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
        return pin.updateFramePlacement(m, d, self._tcp_id).homogeneous

    def flange_pose(self, q) -> np.ndarray:
        """Flange pose in base, 4x4."""
        m, d = self.pin_model, self.pin_data
        pin.forwardKinematics(m, d, self._q(q))
        return pin.updateFramePlacement(m, d, self._flange_id).homogeneous

    def jacobian(self, q) -> np.ndarray:
        """6xn geometric Jacobian of the TCP, base axes (rows v, w; LOCAL_WORLD_ALIGNED)."""
        return pin.computeFrameJacobian(self.pin_model, self.pin_data, self._q(q), self._tcp_id,
                                        _LWA)

    def fk_and_jacobian(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(TCP pose 4x4, 6xn Jacobian) in one kinematics pass."""
        m, d = self.pin_model, self.pin_data
        pin.computeJointJacobians(m, d, self._q(q))
        T = pin.updateFramePlacement(m, d, self._tcp_id).homogeneous
        return T, pin.getFrameJacobian(m, d, self._tcp_id, _LWA)

    def elbow_angle(self, q) -> float:
        """Arm angle psi of a 7-joint arm (module docstring); 0.0 for 6-joint arms."""
        if self.n != 7:
            return 0.0
        pin.forwardKinematics(self.pin_model, self.pin_data, self._q(q))
        return self._psi_from_data(with_gradient=False)[0]

    def _psi_from_data(self, with_gradient: bool):
        """psi (and d psi / d q) from the joint placements (and joint Jacobians) in pin_data.

        psi = atan2(Y, X) with Y = u.(r x a), X = r.a - (r.u)(a.u), a = E - S, w = W - S,
        u = w/|w|, r the reference axis; the components of r and a along u drop out of the
        triple product, so Y needs no projection. Plain floats: numpy is slow on 3-vectors.
        """
        oMi = self.pin_data.oMi
        sx, sy, sz = oMi[2].translation.tolist()
        ex, ey, ez = oMi[4].translation.tolist()
        wx, wy, wz = oMi[6].translation.tolist()
        ax, ay, az = ex - sx, ey - sy, ez - sz
        wx, wy, wz = wx - sx, wy - sy, wz - sz
        L = math.sqrt(wx * wx + wy * wy + wz * wz)
        ux, uy, uz = wx / L, wy / L, wz / L
        if ux * ux + uy * uy > _PARALLEL_EPS**2:
            rx, ry, rz = 0.0, 0.0, 1.0
        else:
            rx, ry, rz = 1.0, 0.0, 0.0
        cx, cy, cz = ry * az - rz * ay, rz * ax - rx * az, rx * ay - ry * ax  # r x a
        au = ax * ux + ay * uy + az * uz
        ru = rx * ux + ry * uy + rz * uz
        Y = ux * cx + uy * cy + uz * cz
        X = rx * ax + ry * ay + rz * az - ru * au
        rho2 = X * X + Y * Y  # = |r_perp|^2 |a_perp|^2
        perp2 = ax * ax + ay * ay + az * az - au * au
        if perp2 < _STRETCHED_EPS**2 or rho2 < 1e-30:
            return 0.0, (np.zeros(self.n) if with_gradient else None)
        psi = math.atan2(Y, X)
        if not with_gradient:
            return psi, None
        cu = cx * ux + cy * uy + cz * uz
        # dY/da = u x r, dY/dw = (r x a)_perp / L; dX/da = r_perp, dX/dw below
        dYa = (uy * rz - uz * ry, uz * rx - ux * rz, ux * ry - uy * rx)
        dYw = ((cx - cu * ux) / L, (cy - cu * uy) / L, (cz - cu * uz) / L)
        dXa = (rx - ru * ux, ry - ru * uy, rz - ru * uz)
        k = 2.0 * ru * au
        dXw = ((k * ux - au * rx - ru * ax) / L, (k * uy - au * ry - ru * ay) / L,
               (k * uz - au * rz - ru * az) / L)
        g = np.array([(X * dYa[i] - Y * dXa[i]) / rho2 for i in range(3)]
                     + [(X * dYw[i] - Y * dXw[i]) / rho2 for i in range(3)])
        m, d = self.pin_model, self.pin_data
        JS = pin.getJointJacobian(m, d, 2, _LWA)[:3]
        JE = pin.getJointJacobian(m, d, 4, _LWA)[:3]
        JW = pin.getJointJacobian(m, d, 6, _LWA)[:3]
        grad = g[:3] @ (JE - JS) + g[3:] @ (JW - JS)
        return psi, grad

    def elbow_gradient(self, q) -> tuple[float, np.ndarray]:
        """(psi, d psi / d q) for a 7-joint arm; used by IK and tests."""
        if self.n != 7:
            return 0.0, np.zeros(self.n)
        pin.computeJointJacobians(self.pin_model, self.pin_data, self._q(q))
        return self._psi_from_data(with_gradient=True)

    @staticmethod
    def pose_error(T_target, T_current) -> np.ndarray:
        """6-vector (p_target - p_current, log3(R_target R_current^T)), base axes."""
        T_target = np.asarray(T_target, dtype=float)
        T_current = np.asarray(T_current, dtype=float)
        e = np.empty(6)
        e[:3] = T_target[:3, 3] - T_current[:3, 3]
        e[3:] = pin.log3(T_target[:3, :3] @ T_current[:3, :3].T)
        return e

    # -- inverse kinematics ------------------------------------------------------------------

    def ik_track(self, pose: np.ndarray, q_prev: np.ndarray, psi: float | None = None,
                 tol: float = 1e-6, max_iter: int = 100,
                 max_step: np.ndarray | None = None) -> np.ndarray:
        """IK for a pose streamed at 1 kHz: the solution on the branch of q_prev, continuous.

        Damped least squares from q_prev, with a damping floor so that near a singularity the
        joints that need not move do not move (a plain pseudo-inverse turns rounding noise in the
        singular direction into large steps, e.g. joints 4 and 6 of a 6-joint arm at joint 5 =
        0 trading rotation). On a 7-joint arm the elbow angle psi is held: the commanded one, or
        else the present one of q_prev. If the damped run does not converge, an undamped one
        from where it got. Never a restart elsewhere: a pose with no solution near q_prev raises
        IKError. The caller has validated pose (4x4 float) and psi; near a singularity the
        pose is reached to _TRACK_ACCEPT rather than tol.

        `max_step` (rad per joint): the result is at most this far from q_prev. Through a wrist
        singularity with a fixed orientation the exact solution swings joints 4 and 6 (xMate3,
        joint 5 at 0: by the angle of joint 4); a controller moves them at its speed limit and
        the pose lags meanwhile, the next calls catch up."""
        if psi is None and self.n == 7:
            cur, grad = self.elbow_gradient(q_prev)
            if grad.any():  # psi is undefined with the arm stretched: leave the elbow free
                psi = cur
        q, ok, res = self._solve(pose, q_prev, psi, tol, max_iter, floor=_TRACK_DAMPING)
        if not (ok or max(res[1], res[2], res[3]) < _TRACK_ACCEPT):
            # (near a singularity the damping leaves a residual of a few um / urad)
            q, ok, res = self._solve(pose, q, psi, tol, max_iter)
        if ok or max(res[1], res[2], res[3]) < _TRACK_ACCEPT:
            if max_step is not None:
                np.clip(q, q_prev - max_step, q_prev + max_step, out=q)
            return q
        raise IKError(f"IK for {self.spec.model}: no solution near the previous joints reaches "
                      f"the pose within the joint limits; best residual: position "
                      f"{res[1]:.3g} m, rotation {res[2]:.3g} rad"
                      + (f", elbow {res[3]:.3g} rad" if psi is not None else ""))

    def ik(self, pose: np.ndarray, q_seed, psi: float | None = None, tol: float = 1e-6,
           max_iter: int = 100) -> np.ndarray:
        """Joint angles for a TCP pose, nearest to q_seed, inside the joint limits.

        Damped least squares (Levenberg-Marquardt) from the seed, joints clamped to their limits.
        If that fails: the closed-form branches (6-joint arms; nearest to the seed first), then
        random restarts, ever wider around the seed, then anywhere in the limits. 7-joint arms
        spend the self-motion pulling towards the seed, or, with psi (rad), on the elbow angle
        (a task in the null space of the pose task). Converged when |position error| < tol (m),
        |rotation error| < tol (rad) and, with psi, |elbow error| < tol (rad). A target farther
        from the shoulder than the stretched arm reaches fails at once.
        """
        problem = pose_problem(pose)
        if problem:
            raise ValueError(f"IK target: {problem}")
        seed = np.asarray(q_seed, dtype=float)
        if seed.shape != (self.n,) or not np.all(np.isfinite(seed)):
            raise ValueError(f"q_seed must be {self.n} finite values, got {seed!r}")
        if psi is not None:
            if self.n != 7:
                raise ValueError(f"psi (elbow angle) only applies to 7-joint arms, not "
                                 f"{self.spec.model}")
            psi = float(psi)
            if not math.isfinite(psi):
                raise ValueError(f"psi must be finite, got {psi!r}")
        if tol <= 0.0 or max_iter < 1:
            raise ValueError(f"tol ({tol!r}) must be > 0 and max_iter ({max_iter!r}) >= 1")
        T = np.array(pose, dtype=float)
        seed = np.clip(seed, self.q_min, self.q_max)
        dist = self._shoulder_distance(T)
        if dist > self._reach_flange + 1e-9:
            raise IKError(f"IK for {self.spec.model} failed: target unreachable, flange would be "
                          f"{dist:.4f} m from the shoulder, the arm reaches "
                          f"{self._reach_flange:.4f} m; residual: position at least "
                          f"{dist - self._reach_flange:.3g} m")
        q, ok, res = self._solve(T, seed, psi, tol, max_iter, seed)
        if ok:
            return q
        best = (q, res)
        starts: list = []
        blocked: set[int] = set()
        if self._wrist6 is not None:  # 6-joint arms: the closed-form branches, nearest first
            exact, blocked = self._analytic_6(T @ np.linalg.inv(self.flange_T_tcp), seed)
            starts += exact
            if not exact:
                blocked = blocked or {0}  # {0}: no exact solution at all
            else:
                blocked = set()
        if psi is not None:  # elbow on the other side of the stretched-arm singularity (q4 = 0)
            flip = seed.copy()
            flip[3] = -flip[3]
            starts.append(np.clip(flip, self.q_min, self.q_max))
        n_fixed = len(starts)
        starts += [None] * 9
        for k, start in enumerate(starts):
            if start is None:  # restarts: ever wider around the seed, then anywhere
                k -= n_fixed - 1
                if k <= 3:
                    start = seed + self._rng.normal(0.0, 0.3 * k, self.n)
                else:
                    start = self._rng.uniform(self.q_min, self.q_max)
                start = np.clip(start, self.q_min, self.q_max)
            q, ok, res = self._solve(T, start, psi, tol, max_iter, seed)
            if ok:
                return q
            if res[0] < best[1][0]:
                best = (q, res)
        q, res = best
        raise IKError(self._ik_failure(q, res, psi, len(starts) + 1, max_iter, blocked))

    def _analytic_6(self, T_flange: np.ndarray, seed: np.ndarray
                    ) -> tuple[list[np.ndarray], set[int]]:
        """Closed-form IK of the 6-joint xMate arms (spherical wrist at DH frame 4), as seeds.

        With DH a = (0, a2, 0, 0, 0, 0), alpha = (-pi/2, 0, pi/2, -pi/2, pi/2, 0),
        d = (d1, 0, 0, d4, 0, d6): the wrist centre P = p - d6 z of the flange gives
        phi1 = atan2(Py, Px) (+ pi); in the arm plane u = a2 c2 + d4 sin(phi2 + phi3),
        v = -a2 s2 + d4 cos(phi2 + phi3) (phi = theta + q), so sin phi3 = (u^2 + v^2 - a2^2 -
        d4^2) / (2 a2 d4); the wrist is R3^T R6 = Rz(phi4) Ry(phi5) Rz(phi6). Returns the
        solutions inside the joint limits (joint 6 also +-2 pi), nearest to the seed first, and
        the joints (1-based) that put the other exact solutions outside the limits.
        """
        a2, d1, d4, d6 = self._wrist6
        th = self.spec.dh_theta
        R, p = T_flange[:3, :3], T_flange[:3, 3]
        P = p - d6 * R[:, 2]
        out, blocked = [], set()
        base = math.atan2(P[1], P[0])
        for phi1 in (base, base + math.pi):
            c1, s1 = math.cos(phi1), math.sin(phi1)
            u, v = c1 * P[0] + s1 * P[1], P[2] - d1
            s3 = (u * u + v * v - a2 * a2 - d4 * d4) / (2.0 * a2 * d4)
            if abs(s3) > 1.0 + 1e-12:
                continue
            s3 = max(-1.0, min(1.0, s3))
            for phi3 in (math.asin(s3), math.pi - math.asin(s3)):
                A, B = a2 + d4 * math.sin(phi3), d4 * math.cos(phi3)
                phi2 = math.atan2(B * u - A * v, A * u + B * v)
                q3 = np.array([phi1, phi2, phi3]) - th[:3]
                q_arm = np.concatenate([q3, -th[3:]])
                pin.forwardKinematics(self.pin_model, self.pin_data, q_arm)
                # DH frame 3 = joint-4 frame with phi4 = 0: R3 = oMi[4].rotation
                W = self.pin_data.oMi[4].rotation.T @ R
                c5 = max(-1.0, min(1.0, W[2, 2]))
                for sgn in (1.0, -1.0):
                    phi5 = math.atan2(sgn * math.hypot(W[0, 2], W[1, 2]), c5)
                    if abs(math.sin(phi5)) < 1e-9:  # wrist singular: keep the seed's joint 4
                        phi4 = seed[3] + th[3]
                        if c5 > 0:  # W = Rz(phi4 + phi6)
                            phi6 = math.atan2(W[1, 0], W[0, 0]) - phi4
                        else:  # W = Rz(phi4 - phi6) Ry(pi)
                            phi6 = phi4 - math.atan2(-W[1, 0], -W[0, 0])
                    else:
                        phi4 = math.atan2(sgn * W[1, 2], sgn * W[0, 2])
                        phi6 = math.atan2(sgn * W[2, 1], -sgn * W[2, 0])
                    q = np.concatenate([q3, [phi4 - th[3], phi5 - th[4], phi6 - th[5]]])
                    q[:5] = (q[:5] + math.pi) % (2 * math.pi) - math.pi
                    for k6 in (-2.0 * math.pi, 0.0, 2.0 * math.pi):
                        qq = q.copy()
                        qq[5] = _wrap(q[5]) + k6
                        bad = (qq < self.q_min) | (qq > self.q_max)
                        if not bad.any():
                            out.append(qq)
                        elif k6 == 0.0 or not bad[:5].any():
                            blocked.update(int(j) + 1 for j in np.flatnonzero(bad))
        out.sort(key=lambda c: float(np.sum((c - seed) ** 2)))
        return out, blocked

    def _solve(self, T, q, psi, tol, max_iter, anchor=None, floor: float = 0.0):
        """One damped least squares run; returns (q, converged, (cost, |ep|, |er|, |epsi|)).
        `floor` is added to the damping (ik_track: no large steps near a singularity).

        anchor (7-joint, no psi): the self-motion is spent pulling q towards it, so the result
        is the solution nearest to the anchor (to _NEAREST_TOL), not just any nearby one.
        """
        m, d, tcp = self.pin_model, self.pin_data, self._tcp_id
        qmin, qmax = self.q_min, self.q_max
        p_t, R_t = T[:3, 3], T[:3, :3]
        e = np.empty(6)
        q = q.copy()
        res = (math.inf, math.inf, math.inf, 0.0)
        pull = anchor is not None and psi is None and self.n > 6
        best_cost, best_at = math.inf, 0
        for it in range(max_iter):
            pin.computeJointJacobians(m, d, q)
            M = pin.updateFramePlacement(m, d, tcp)
            e[:3] = p_t - M.translation
            e[3:] = pin.log3(R_t @ M.rotation.T)
            ep = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
            er = math.sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5])
            epsi = 0.0
            if psi is not None:
                cur, g = self._psi_from_data(with_gradient=True)
                epsi = _wrap(psi - cur)
            res = (ep + er + abs(epsi), ep, er, abs(epsi))
            done = ep < tol and er < tol and abs(epsi) < tol
            if res[0] < 0.99 * best_cost:
                best_cost, best_at = res[0], it
            elif it - best_at >= _STALL_ITERS and not done:
                break  # stuck in a local minimum (limits, singularity): let a restart try
            if done and not pull:
                return q, True, res
            J = pin.getFrameJacobian(m, d, tcp, _LWA)
            lam = 1e-2 * (ep * ep + er * er) + 1e-12 + floor
            A = J @ J.T
            A.flat[::7] += lam
            P = J.T @ np.linalg.inv(A)  # damped pseudo-inverse, n x 6
            dq = P @ e
            if pull:
                to = anchor - q
                Nto = to - P @ (J @ to)
                if done and abs(Nto).max() < _NEAREST_TOL:
                    return q, True, res
                dq += Nto
            elif psi is not None:
                # secondary task in the (damped) null space of the pose task
                Ng = g - P @ (J @ g)
                denom = g @ Ng + 1e-6
                dq += Ng * ((epsi - g @ dq) / denom)
            step = abs(dq).max()
            if step > 0.5:
                dq *= 0.5 / step
            qn = q + dq
            out = (qn < qmin) | (qn > qmax)
            if out.any():
                # lock the joints the step pushes through a limit and re-solve with the others
                # (plain clipping stalls LM against a limit)
                J = J.copy()
                J[:, out] = 0.0
                A = J @ J.T
                A.flat[::7] += lam
                dq = J.T @ np.linalg.solve(A, e)
                step = abs(dq).max()
                if step > 0.5:
                    dq *= 0.5 / step
                qn = q + dq
            np.clip(qn, qmin, qmax, out=q)
        if pull and res[1] < tol and res[2] < tol:
            return q, True, res  # the pose is reached; nearest only to the last null-space step
        return q, False, res

    def _shoulder_distance(self, T: np.ndarray) -> float:
        """Distance from the shoulder (DH frame 1 origin) to the flange position T implies."""
        p_flange = (T @ np.linalg.inv(self.flange_T_tcp))[:3, 3]
        return float(np.linalg.norm(p_flange - self._dh[0].translation))

    def _ik_failure(self, q, res, psi, attempts, max_iter, blocked: set[int]) -> str:
        _, ep, er, epsi = res
        where = f"IK for {self.spec.model} failed"
        tail = (f"; best residual: position {ep:.3g} m, rotation {er:.3g} rad"
                + (f", elbow {epsi:.3g} rad" if psi is not None else "")
                + f" ({attempts} starts x {max_iter} iterations)")
        if blocked == {0}:
            return f"{where}: target outside the workspace (no exact solution){tail}"
        if blocked:
            return (f"{where}: joint limits block the solution (every exact solution has "
                    f"joint(s) {sorted(blocked)} outside the limits){tail}")
        at = [i + 1 for i in range(self.n)
              if q[i] <= self.q_min[i] + 1e-9 or q[i] >= self.q_max[i] - 1e-9]
        if at:
            return (f"{where}: joint limits block the solution (joint(s) {at} at a limit){tail}")
        return f"{where}: no convergence (singular or outside the workspace){tail}"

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
            J = pin.computeFrameJacobian(m, d, q, self._tcp_id, _LWA)
            tau = tau + J.T @ f  # generalised force of a wrench at the TCP (power f.v + t.w)
        return pin.aba(m, d, q, dq, tau)
