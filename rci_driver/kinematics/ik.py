"""Inverse kinematics of one RobotModel: `solve` (a pose, nearest to a seed, with restarts) and
`track` (a pose streamed at 1 kHz, continuous from the previous joints), both damped least
squares on the model's Pinocchio data, with the elbow angle (kinematics.elbow) as a null-space
task on the 7-joint arms and the closed-form branches of the 6-joint arms as seeds.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from rci_driver.geometry import pose_problem
from rci_driver.kinematics.elbow import arm_angle

if TYPE_CHECKING:
    from rci_driver.kinematics.model import RobotModel

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_NEAREST_TOL = 1e-4  # rad: null-space step left when IK stops pulling towards the seed
_STALL_ITERS = 15  # IK iterations without a 1 % better residual before a run gives up
# track: damping floor (lambda^2, m^2 / rad^2): below a singular value of ~1e-3 a component
# is damped rather than amplified; above ~3e-2 the step is within 0.1 % of the undamped one
_TRACK_DAMPING = 1e-6
_TRACK_ACCEPT = 1e-5  # track: residual (m, rad) accepted when the damped run stalls


class IKError(ValueError):
    """Inverse kinematics failed; the message says why and gives the residual."""


def wrap(angle: float) -> float:
    """angle in [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class IKSolver:
    """The IK of one RobotModel, on its Pinocchio model and data (so not thread-safe either);
    reads the model's present TCP (`flange_T_tcp`) at each call."""

    def __init__(self, robot: RobotModel, shoulder: np.ndarray) -> None:
        spec = robot.spec
        self.robot = robot
        self.n = n = spec.n
        self.q_min, self.q_max = robot.q_min, robot.q_max
        self._m, self._d, self._tcp = robot.pin_model, robot.pin_data, robot.tcp_id
        self._name = spec.model
        self._theta = spec.dh_theta
        self._shoulder = shoulder  # origin of DH frame 1
        # max distance from the shoulder to the flange, stretched arm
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

    def track(self, pose: np.ndarray, q_prev: np.ndarray, psi: float | None = None,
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
            cur, grad = self.robot.elbow_gradient(q_prev)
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
        raise IKError(f"IK for {self._name}: no solution near the previous joints reaches "
                      f"the pose within the joint limits; best residual: position "
                      f"{res[1]:.3g} m, rotation {res[2]:.3g} rad"
                      + (f", elbow {res[3]:.3g} rad" if psi is not None else ""))

    def solve(self, pose: np.ndarray, q_seed, psi: float | None = None, tol: float = 1e-6,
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
                                 f"{self._name}")
            psi = float(psi)
            if not math.isfinite(psi):
                raise ValueError(f"psi must be finite, got {psi!r}")
        if tol <= 0.0 or max_iter < 1:
            raise ValueError(f"tol ({tol!r}) must be > 0 and max_iter ({max_iter!r}) >= 1")
        T = np.array(pose, dtype=float)
        seed = np.clip(seed, self.q_min, self.q_max)
        dist = self._shoulder_distance(T)
        if dist > self._reach_flange + 1e-9:
            raise IKError(f"IK for {self._name} failed: target unreachable, flange would be "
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
            exact, blocked = self.analytic_6(T @ np.linalg.inv(self.robot.flange_T_tcp), seed)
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
        raise IKError(self._failure(q, res, psi, len(starts) + 1, max_iter, blocked))

    def analytic_6(self, T_flange: np.ndarray, seed: np.ndarray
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
        th = self._theta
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
                pin.forwardKinematics(self._m, self._d, q_arm)
                # DH frame 3 = joint-4 frame with phi4 = 0: R3 = oMi[4].rotation
                W = self._d.oMi[4].rotation.T @ R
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
                        qq[5] = wrap(q[5]) + k6
                        bad = (qq < self.q_min) | (qq > self.q_max)
                        if not bad.any():
                            out.append(qq)
                        elif k6 == 0.0 or not bad[:5].any():
                            blocked.update(int(j) + 1 for j in np.flatnonzero(bad))
        out.sort(key=lambda c: float(np.sum((c - seed) ** 2)))
        return out, blocked

    def _solve(self, T, q, psi, tol, max_iter, anchor=None, floor: float = 0.0):
        """One damped least squares run; returns (q, converged, (cost, |ep|, |er|, |epsi|)).
        `floor` is added to the damping (track: no large steps near a singularity).

        anchor (7-joint, no psi): the self-motion is spent pulling q towards it, so the result
        is the solution nearest to the anchor (to _NEAREST_TOL), not just any nearby one.
        """
        m, d, tcp = self._m, self._d, self._tcp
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
                cur, g = arm_angle(m, d, True)
                epsi = wrap(psi - cur)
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
        p_flange = (T @ np.linalg.inv(self.robot.flange_T_tcp))[:3, 3]
        return float(np.linalg.norm(p_flange - self._shoulder))

    def _failure(self, q, res, psi, attempts, max_iter, blocked: set[int]) -> str:
        _, ep, er, epsi = res
        where = f"IK for {self._name} failed"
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
