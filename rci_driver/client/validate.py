"""Argument checks for the RCI commands, against the model's ranges in rci_driver.spec.

The vendor client silently replaces out-of-range setter arguments by the maxima; we refuse them
with an ArgumentError that names the argument, the element, the value and the allowed range,
before anything is sent. Every checker returns the value converted (float arrays, enum members).
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from rci_driver.errors import ArgumentError
from rci_driver.geometry import UNIT_QUATERNION_TOLERANCE, pose_defect, xyz_quat_to_pose
from rci_driver.spec import RobotSpec

_SYMMETRY_TOLERANCE = 1e-9


def _fmt(x: float) -> str:
    return f"{float(x):g}"


def _numeric(name: str, value) -> np.ndarray:
    if isinstance(value, (str, bytes)):
        raise ArgumentError(name, value, "numbers", problem="is not numeric")
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ArgumentError(name, value, "numbers", problem="is not numeric") from None


def _finite(name: str, a: np.ndarray) -> None:
    bad = np.flatnonzero(~np.isfinite(a.ravel()))
    if bad.size:
        i = int(bad[0])
        raise ArgumentError(name, float(a.ravel()[i]), "finite numbers",
                            index=i if a.ndim else None, problem="is not finite")


def scalar(name: str, value, lo: float, hi: float, unit: str = "") -> float:
    """A finite number in [lo, hi]."""
    if isinstance(value, (bool, np.bool_)):
        raise ArgumentError(name, value, "a number", problem="is a bool, not a number")
    a = _numeric(name, value)
    if a.ndim != 0:
        raise ArgumentError(name, value, "a single number", problem="is not a single number")
    _finite(name, a)
    x = float(a)
    if not lo <= x <= hi:
        raise ArgumentError(name, x, f"{_fmt(lo)}..{_fmt(hi)} {unit}".rstrip())
    return x


def vector(name: str, value, length: int, lo=None, hi=None, unit: str = "",
           what: str = "") -> np.ndarray:
    """A finite float vector of `length` values, each in [lo[i], hi[i]] (scalars broadcast)."""
    a = _numeric(name, value)
    if a.ndim != 1 or a.size != length:
        got = f"has {a.size} values" if a.ndim == 1 else f"has shape {a.shape}"
        raise ArgumentError(name, value, f"{length} values{' ' + what if what else ''}",
                            detail=got)
    _finite(name, a)
    lo_a = np.broadcast_to(-np.inf if lo is None else np.asarray(lo, dtype=float), (length,))
    hi_a = np.broadcast_to(np.inf if hi is None else np.asarray(hi, dtype=float), (length,))
    bad = np.flatnonzero((a < lo_a) | (a > hi_a))
    if bad.size:
        i = int(bad[0])
        allowed = f"{_fmt(lo_a[i])}..{_fmt(hi_a[i])} {unit}".rstrip()
        if unit == "rad":
            allowed += f" ({_fmt(np.degrees(lo_a[i]))}..{_fmt(np.degrees(hi_a[i]))} deg)"
        raise ArgumentError(name, float(a[i]), allowed, index=i)
    return a


def joints(name: str, value, spec: RobotSpec, lo=None, hi=None, unit: str = "") -> np.ndarray:
    """An n-joint vector (n from the model) within per-joint bounds."""
    return vector(name, value, spec.n, lo, hi, unit, what=f"(one per joint of the {spec.model})")


def boolean(name: str, value) -> bool:
    """A bool, or an integer 0/1."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    raise ArgumentError(name, value, "True/False (or 1/0)", problem="is not a bool")


def enum(name: str, cls: type[IntEnum], value, allowed=None) -> IntEnum:
    """A member of `cls`, given as the member or its int value; `allowed` narrows the members."""
    members = list(cls) if allowed is None else list(allowed)
    words = ", ".join(f"{int(m)} {m.name}" for m in members)
    if isinstance(value, IntEnum) and not isinstance(value, cls):
        raise ArgumentError(name, value, f"{cls.__name__}: {words}",
                            problem=f"is a {type(value).__name__}, not a {cls.__name__}")
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ArgumentError(name, value, f"{cls.__name__}: {words}",
                            problem=f"is not a {cls.__name__}")
    for m in members:
        if int(m) == int(value):
            return m
    raise ArgumentError(name, int(value), f"{cls.__name__}: {words}",
                        problem=f"is not an accepted {cls.__name__}")


def pose(name: str, value) -> np.ndarray:
    """A homogeneous 4x4 transform (4x4 or 16 row-major values): finite, and a rigid transform
    by geometry's check (bottom row 0 0 0 1, orthonormal rotation, within POSE_TOLERANCE)."""
    a = _numeric(name, value)
    if a.shape == (16,):
        a = a.reshape(4, 4)
    if a.shape != (4, 4):
        raise ArgumentError(name, value, "a 4x4 matrix or 16 row-major values",
                            detail=f"has shape {a.shape}")
    _finite(name, a)
    defect = pose_defect(a)
    if defect is not None:
        raise ArgumentError(name, a, defect.allowed, detail=defect.detail)
    return a


def xyz_quat_pose(name: str, position, orientation) -> np.ndarray:
    """A pose given as position (3 values, m) and quaternion (x y z w), as a 4x4. The quaternion
    must be unit within UNIT_QUATERNION_TOLERANCE: a non-unit one is refused, not normalised."""
    xyz = vector(f"{name}.position", position, 3, unit="m")
    quat = vector(f"{name}.orientation", orientation, 4)
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > UNIT_QUATERNION_TOLERANCE:
        raise ArgumentError(f"{name}.orientation", quat.tolist(), "a unit quaternion (x y z w)",
                            detail=f"has norm {norm:.6g}")
    return xyz_quat_to_pose(xyz, quat)


# ---------------------------------------------------------------------------------------------
# The commands' arguments


def collision_thresholds(spec: RobotSpec, value) -> np.ndarray:
    return joints("thresholds", value, spec, 0.0, spec.collision_max, "Nm")


def joint_impedance(spec: RobotSpec, value) -> np.ndarray:
    return joints("stiffness", value, spec, 0.0, spec.joint_impedance_max, "Nm/rad")


def cartesian_impedance(spec: RobotSpec, value, name: str = "stiffness") -> np.ndarray:
    return vector(name, value, 6, 0.0, spec.cartesian_impedance_max, "(N/m x3, Nm/rad x3)")


def wrench(spec: RobotSpec, value) -> np.ndarray:
    m = spec.wrench_max
    return vector("wrench", value, 6, -m, m, "(N x3, Nm x3)")


def joint_limits(spec: RobotSpec, upper, lower) -> tuple[np.ndarray, np.ndarray]:
    """Soft joint limits (rad) within the model's q_min..q_max, lower < upper per joint."""
    up = joints("upper", upper, spec, spec.q_min, spec.q_max, "rad")
    lo = joints("lower", lower, spec, spec.q_min, spec.q_max, "rad")
    bad = np.flatnonzero(lo >= up)
    if bad.size:
        i = int(bad[0])
        raise ArgumentError("lower", float(lo[i]), "lower < upper, both within q_min..q_max",
                            index=i, problem=f"is not below upper[{i}] = {_fmt(up[i])} rad")
    return up, lo


def box_size(value) -> np.ndarray:
    a = vector("size", value, 3, unit="m")
    bad = np.flatnonzero(a <= 0.0)
    if bad.size:
        i = int(bad[0])
        raise ArgumentError("size", float(a[i]), "greater than 0 m", index=i,
                            problem="is not a positive size")
    return a


def load(spec: RobotSpec, mass, center, inertia) -> tuple[float, np.ndarray, np.ndarray]:
    """Payload: mass in 0..payload_max kg, centre (3, m), inertia (3 diagonal or 9/3x3 values)
    symmetric with a non-negative diagonal; returns the inertia as 9 row-major values."""
    m = scalar("mass", mass, 0.0, spec.payload_max, "kg")
    c = vector("center", center, 3, unit="m")
    a = _numeric("inertia", inertia)
    if a.shape == (3,):
        a = np.diag(a)
    elif a.shape == (9,):
        a = a.reshape(3, 3)
    if a.shape != (3, 3):
        raise ArgumentError("inertia", inertia,
                            "3 diagonal values, or 9 row-major values / a 3x3 matrix",
                            detail=f"has shape {a.shape}")
    _finite("inertia", a)
    for i in range(3):
        if a[i, i] < 0:
            raise ArgumentError("inertia", float(a[i, i]), "0 or more kg m^2", index=4 * i,
                                problem="has a negative diagonal element")
    asym = np.abs(a - a.T)
    if asym.max() > _SYMMETRY_TOLERANCE * max(1.0, np.abs(a).max()):
        i, j = np.unravel_index(int(np.argmax(asym)), a.shape)
        raise ArgumentError("inertia", float(a[i, j]), f"equal to inertia[{3 * j + i}]",
                            index=int(3 * i + j), problem="is not symmetric")
    return m, c, a.ravel().copy()


def frequency(spec: RobotSpec, name: str, value) -> float:
    lo, hi = spec.filter_range
    return scalar(name, value, lo, hi, "Hz")
