"""The elbow (arm) angle psi of the 7-joint arms, and its gradient for the IK's elbow task.

The vendor documents none, so this is the project's definition: S = shoulder point (joint 1/2
axes intersection, height d1 on the base z axis), E = elbow point (origin of the joint-4 frame,
where the joint 3/4 axes meet), W = wrist point (joint 5/6/7 axes intersection; fixed by the
flange pose: W = p_flange - d7 z_flange). With u = (W - S)/|W - S|, psi is the angle about u,
right-hand positive, from the reference half-plane (spanned by u and the base z axis, on the +z
side) to the half-plane of the elbow (spanned by u and E - S, on E's side). When u is parallel
to base z the base x axis is the reference instead. psi lies in (-pi, pi]; psi = 0 means "elbow
up" in the vertical plane through S and W. When E lies on the line S-W (arm stretched) psi is
undefined; we return 0.0 there (and a zero gradient, which tells the IK to leave it free).

How it behaves (test/unit/test_model.py checks each): joint 1 turns the whole arm about base z
and never changes psi; the planar family (q3 = q5 = 0) has psi = 0 when q2 and q4 bend the same
way and psi = pi when they bend opposite ways; with q2 != 0, joint 3 turns the elbow plane and
psi grows with q3 (d psi / d q3 ~ 1 near that family); with q2 = 0 the elbow sits on base z,
i.e. in the reference plane, so joint 3 only spins the arm about z and psi stays 0. Near q4 = 0
the elbow is close to the line S-W and psi is ill-conditioned (it jumps by ~pi as q4 changes
sign).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_PARALLEL_EPS = 1e-9  # |u x z| below this: S->W is vertical, use base x as the reference
_STRETCHED_EPS = 1e-9  # distance of E from line S-W below this (m): psi undefined


def arm_angle(m: pin.Model, d: pin.Data, with_gradient: bool
              ) -> tuple[float, np.ndarray | None]:
    """psi (and d psi / d q) from the joint placements (and joint Jacobians) already in d.

    psi = atan2(Y, X) with Y = u.(r x a), X = r.a - (r.u)(a.u), a = E - S, w = W - S,
    u = w/|w|, r the reference axis; the components of r and a along u drop out of the
    triple product, so Y needs no projection. Plain floats: numpy is slow on 3-vectors.
    """
    oMi = d.oMi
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
        return 0.0, (np.zeros(m.nv) if with_gradient else None)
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
    JS = pin.getJointJacobian(m, d, 2, _LWA)[:3]
    JE = pin.getJointJacobian(m, d, 4, _LWA)[:3]
    JW = pin.getJointJacobian(m, d, 6, _LWA)[:3]
    grad = g[:3] @ (JE - JS) + g[3:] @ (JW - JS)
    return psi, grad
