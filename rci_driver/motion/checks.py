"""Input checks shared by the generators and the shapers: vectors, poses and joint goals.

as_vector and as_pose raise the caller's exception type (ValueError by default; the shapers pass
ShapingError) with a message naming the field and the index, so a wrong command says where it
is wrong; check_joint_goal also names the joint and its limits.
"""

from __future__ import annotations

import math

import numpy as np

from rci_driver.geometry import pose_defect
from rci_driver.spec import RobotSpec

DEFAULT_SOFT_LIMIT_MARGIN = math.radians(1.0)


def as_vector(x, n: int, name: str, exc: type[Exception] = ValueError) -> np.ndarray:
    """x as a float (n,) array; exc naming the field (and index) if it is not n finite numbers."""
    a = np.asarray(x, dtype=float)
    if a.shape != (n,):
        raise exc(f"{name} has shape {a.shape}, expected ({n},)")
    if not math.isfinite(a.dot(a)):  # cheap; overflow of huge values lands here too
        _check_finite(a, name, exc)
    return a


def _check_finite(a: np.ndarray, name: str, exc: type[Exception]) -> None:
    bad = np.argwhere(~np.isfinite(a))
    if bad.size:
        idx = ", ".join(str(int(i)) for i in bad[0])
        raise exc(f"{name}[{idx}] is {a[tuple(bad[0])]}; commands must be finite (no NaN or inf)")


def as_pose(x, name: str, exc: type[Exception] = ValueError) -> np.ndarray:
    """x as a float 4x4 rigid transform (geometry's pose check)."""
    a = np.asarray(x, dtype=float)
    if a.shape != (4, 4):
        raise exc(f"{name} has shape {a.shape}, expected (4, 4)")
    if not math.isfinite(np.vdot(a, a)):
        _check_finite(a, name, exc)
    defect = pose_defect(a)
    if defect is not None:
        what = "[:3, :3] is not a rotation" if defect.part == "rotation" else " is not a pose"
        raise exc(f"{name}{what} ({defect.summary})")
    return a


def soft_limits(spec: RobotSpec, margin_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """[q_min + m, q_max - m]: the range commands are kept to, as the vendor's auto_limit."""
    return spec.q_min + margin_rad, spec.q_max - margin_rad


def check_joint_goal(spec: RobotSpec, q, name: str, margin_rad: float) -> np.ndarray:
    """q as n finite values inside the model's joint limits (ValueError naming the joint and
    the limit otherwise), clamped into the soft limits the command shaping keeps to."""
    a = as_vector(q, spec.n, name).copy()
    bad = np.flatnonzero((a < spec.q_min) | (a > spec.q_max))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"{name}[{i}] = {a[i]:.6f} rad is outside joint {i + 1}'s limits "
            f"[{spec.q_min[i]:.6f}, {spec.q_max[i]:.6f}] rad ({spec.model})")
    lo, hi = soft_limits(spec, margin_rad)
    return np.minimum(np.maximum(a, lo, out=a), hi, out=a)
