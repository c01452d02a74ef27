"""Limit checks the way the controller makes them (finite differences of sampled positions or
poses), shared by the motion and shaping tests.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

H = 0.001


TOL = 1 + 1e-9  # finite differences of exact samples may touch a limit up to rounding


def fd(samples) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Finite-difference velocity, acceleration and jerk of a (k, n) sequence."""
    y = np.asarray(samples, dtype=float)
    v = np.diff(y, axis=0) / H
    a = np.diff(v, axis=0) / H
    return v, a, np.diff(a, axis=0) / H


def fd_ratios(samples, v_max, a_max, j_max) -> np.ndarray:
    """max |finite difference| / limit for (velocity, acceleration, jerk), per coordinate."""
    v, a, j = fd(samples)
    return np.array([(np.abs(v) / v_max).max(), (np.abs(a) / a_max).max(),
                     (np.abs(j) / j_max).max()])


def pose_fd_ratios(poses, v_max, a_max, j_max, frame: str = "body") -> np.ndarray:
    """(translation, rotation) x (v, a, j): max norm of the finite differences / limit."""
    t = np.asarray(poses)
    p, r = t[:, :3, 3], t[:, :3, :3]
    if frame == "body":
        w = np.array([pin.log3(r[k - 1].T @ r[k]) for k in range(1, len(r))]) / H
    else:
        w = np.array([pin.log3(r[k] @ r[k - 1].T) for k in range(1, len(r))]) / H
    out = []
    for i, x in enumerate((np.diff(p, axis=0) / H, w)):
        a = np.diff(x, axis=0) / H
        j = np.diff(a, axis=0) / H
        out.append([np.linalg.norm(d, axis=1).max() / lim[i]
                    for d, lim in ((x, v_max), (a, a_max), (j, j_max))])
    return np.array(out)


def make_pose(p, rotvec) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = pin.exp3(np.asarray(rotvec, dtype=float))
    t[:3, 3] = p
    return t

