"""What the simulated controller refuses in a setter's arguments (TCP status 2): values outside
the model's ranges (rci_driver.spec), numbers that name no member of the protocol's enums, and
4x4s that are not poses (rci_driver.geometry's check).

These are the simulator's own checks, written apart from the client's on purpose: were they
shared, a wrong check would pass every test (the client would send exactly what the controller
then accepts). The protocol has already fixed each field's count, so a check sees decoded
floats; only the control interface's joint positions arrive in any shape. Each refusal is an
ArgumentError naming the argument, the element, the value and what is allowed.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from rci_driver.errors import ArgumentError
from rci_driver.geometry import pose_defect
from rci_driver.spec import RobotSpec

_SYMMETRY_TOLERANCE = 1e-9  # relative, on the payload's inertia matrix


def _words(lo: float, hi: float, unit: str) -> str:
    text = f"{lo:g}..{hi:g} {unit}".rstrip()
    if unit == "rad":
        text += f" ({np.degrees(lo):g}..{np.degrees(hi):g} deg)"
    return text


def within(name: str, values, lo=-np.inf, hi=np.inf, unit: str = "") -> np.ndarray:
    """The decoded `values` (a number or an array), each finite and within lo..hi (numbers, or
    one bound per element)."""
    a = np.asarray(values, dtype=float)
    flat = a.ravel()
    for bad, allowed, problem in ((~np.isfinite(flat), None, "is not finite"),
                                  ((flat < lo) | (flat > hi), "range", "is out of range")):
        where = np.flatnonzero(bad)
        if where.size:
            i = int(where[0])
            if allowed is None:
                allowed = "finite numbers"
            else:
                allowed = _words(float(np.broadcast_to(lo, flat.shape)[i]),
                                 float(np.broadcast_to(hi, flat.shape)[i]), unit)
            raise ArgumentError(name, float(flat[i]), allowed, index=i if a.ndim else None,
                                problem=problem)
    return a


def joint_positions(name: str, value, spec: RobotSpec) -> np.ndarray:
    """Joint angles given to the control interface or the command line: one per joint of the
    model, within q_min..q_max."""
    try:
        if isinstance(value, (str, bytes)):
            raise TypeError
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ArgumentError(name, value, "numbers", problem="is not numeric") from None
    if a.shape != (spec.n,):
        raise ArgumentError(name, value, f"{spec.n} values (one per joint of the {spec.model})",
                            detail=f"has {a.size} values" if a.ndim == 1 else
                            f"has shape {a.shape}")
    return within(name, a, spec.q_min, spec.q_max, "rad")


def member(name: str, cls: type[IntEnum], value: int) -> IntEnum:
    """The member of `cls` with this number."""
    try:
        return cls(int(value))
    except ValueError:
        words = ", ".join(f"{int(m)} {m.name}" for m in cls)
        raise ArgumentError(name, int(value), f"{cls.__name__}: {words}",
                            problem=f"is not an accepted {cls.__name__}") from None


def pose(name: str, values) -> np.ndarray:
    """16 row-major values of a rigid transform."""
    T = within(name, values).reshape(4, 4)
    defect = pose_defect(T)
    if defect is not None:
        raise ArgumentError(name, T, defect.allowed, detail=defect.detail)
    return T


def box_size(values) -> np.ndarray:
    """SetCartesianLimit's box: three full sizes, each more than 0 m."""
    a = within("size", values, unit="m")
    if (a > 0.0).all():
        return a
    i = int(np.flatnonzero(a <= 0.0)[0])
    raise ArgumentError("size", float(a[i]), "greater than 0 m", index=i,
                        problem="is not a positive size")


def soft_limits(spec: RobotSpec, upper, lower) -> tuple[np.ndarray, np.ndarray]:
    """SetJointLimit: both within the model's q_min..q_max, lower below upper on every joint."""
    up = within("upper", upper, spec.q_min, spec.q_max, "rad")
    lo = within("lower", lower, spec.q_min, spec.q_max, "rad")
    if (lo < up).all():
        return up, lo
    i = int(np.flatnonzero(lo >= up)[0])
    raise ArgumentError("lower", float(lo[i]), "lower < upper, both within q_min..q_max",
                        index=i, problem=f"is not below upper[{i}] = {up[i]:g} rad")


def payload(spec: RobotSpec, mass, center, inertia) -> tuple[float, np.ndarray, np.ndarray]:
    """SetLoad: a mass up to the model's payload, a centre (m), and an inertia (9 row-major
    values) that is symmetric with no negative diagonal element; the inertia comes back 3x3."""
    m = float(within("mass", mass, 0.0, spec.payload_max, "kg"))
    c = within("center", center, unit="m")
    J = within("inertia", inertia).reshape(3, 3)
    negative = np.flatnonzero(np.diag(J) < 0)
    if negative.size:
        k = int(negative[0])
        raise ArgumentError("inertia", float(J[k, k]), "0 or more kg m^2", index=4 * k,
                            problem="has a negative diagonal element")
    skew = np.abs(J - J.T).ravel()
    if skew.max() > _SYMMETRY_TOLERANCE * max(1.0, np.abs(J).max()):
        k = int(np.argmax(skew))
        row, col = divmod(k, 3)
        raise ArgumentError("inertia", float(J.flat[k]), f"equal to inertia[{3 * col + row}]",
                            index=k, problem="is not symmetric")
    return m, c, J


def cut_off(spec: RobotSpec, name: str, value) -> float:
    """A filter's cut-off frequency, within the model's range."""
    lo, hi = spec.filter_range
    return float(within(name, value, lo, hi, "Hz"))
