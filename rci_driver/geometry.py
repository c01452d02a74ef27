"""Poses: the one check of a 4x4 homogeneous transform, its tolerances, and the conversions
between a pose and (position, quaternion).

Every layer that accepts a pose (the client's argument checks, the motion generators and
shapers, the kinematics, the simulator's command checks, the node's messages) asks
`pose_defect` here, so one tolerance decides everywhere. `pose_defect` is cheap enough for the
1 kHz path (plain floats, no numpy temporaries while the pose is valid); the words are built
only for a pose that fails. A bottom module: imports numpy and pinocchio, nothing of rci_driver.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pinocchio as pin

# Bottom row (0, 0, 0, 1), unit rotation columns and |dot| of two columns: each within this
# (the tolerance the vendor's client applies to the bottom row and the column lengths).
POSE_TOLERANCE = 1e-5
# |norm - 1| of a quaternion in a message: a non-unit one is refused, not silently normalised.
UNIT_QUATERNION_TOLERANCE = 1e-3
_DIRECTIONLESS = 1e-9  # quaternion norm below this: no rotation to normalise to


class PoseDefect(NamedTuple):
    """Why a 4x4 is not a pose, in words, for the error types of the different layers.

    `part`: "bottom row", "rotation" or "translation"; `summary` follows the word "pose"
    ("pose bottom row is ..."); `detail` continues the value's name and `allowed` says what is
    accepted (the two halves of an ArgumentError).
    """

    part: str
    summary: str
    detail: str
    allowed: str


def pose_defect(T: np.ndarray, tol: float = POSE_TOLERANCE) -> PoseDefect | None:
    """None when the 4x4 float array T is a rigid transform, else what is wrong: bottom row
    (0, 0, 0, 1), unit and pairwise orthogonal rotation columns, each within `tol`; a rotation,
    not a reflection; a finite translation. NaN anywhere fails. The caller checks the shape."""
    (r0, r1, r2, x), (r3, r4, r5, y), (r6, r7, r8, z), (b0, b1, b2, b3) = T.tolist()
    if (abs(b0) <= tol and abs(b1) <= tol and abs(b2) <= tol and abs(b3 - 1.0) <= tol
            and abs(math.sqrt(r0 * r0 + r3 * r3 + r6 * r6) - 1.0) <= tol
            and abs(math.sqrt(r1 * r1 + r4 * r4 + r7 * r7) - 1.0) <= tol
            and abs(math.sqrt(r2 * r2 + r5 * r5 + r8 * r8) - 1.0) <= tol
            and abs(r0 * r1 + r3 * r4 + r6 * r7) <= tol
            and abs(r0 * r2 + r3 * r5 + r6 * r8) <= tol
            and abs(r1 * r2 + r4 * r5 + r7 * r8) <= tol
            and r0 * (r4 * r8 - r5 * r7) - r1 * (r3 * r8 - r5 * r6) + r2 * (r3 * r7 - r4 * r6)
            >= 0.0
            and math.isfinite(x + y + z)):
        return None
    return _describe(T, tol)


def _describe(T: np.ndarray, tol: float) -> PoseDefect:
    """The first thing `pose_defect` found wrong with T, in words (only for a failing pose);
    the same expressions as `pose_defect`, so both agree at the edge of the tolerance."""
    (r0, r1, r2, x), (r3, r4, r5, y), (r6, r7, r8, z), bottom = T.tolist()
    b0, b1, b2, b3 = bottom
    if not (abs(b0) <= tol and abs(b1) <= tol and abs(b2) <= tol and abs(b3 - 1.0) <= tol):
        return PoseDefect("bottom row",
                          f"bottom row is {bottom}, must be (0, 0, 0, 1) within {tol:g}",
                          f"has bottom row {bottom}", f"0 0 0 1 (tolerance {tol:g})")
    norms = [math.sqrt(r0 * r0 + r3 * r3 + r6 * r6), math.sqrt(r1 * r1 + r4 * r4 + r7 * r7),
             math.sqrt(r2 * r2 + r5 * r5 + r8 * r8)]
    for i, norm in enumerate(norms):
        if not abs(norm - 1.0) <= tol:
            return PoseDefect(
                "rotation", f"rotation column norms are {norms}, must be 1 within {tol:g}",
                f"has rotation column {i} of length {norm:.9g}",
                f"unit columns (tolerance {tol:g})")
    dots = ((0, 1, r0 * r1 + r3 * r4 + r6 * r7), (0, 2, r0 * r2 + r3 * r5 + r6 * r8),
            (1, 2, r1 * r2 + r4 * r5 + r7 * r8))
    for i, j, dot in dots:
        if not abs(dot) <= tol:
            return PoseDefect(
                "rotation", f"rotation columns are not orthogonal (columns {i} and {j} have dot "
                            f"{dot:.3g}, allowed |dot| <= {tol:g})",
                f"has rotation columns {i} and {j} with dot {dot:.3g}",
                f"orthogonal columns (|dot| <= {tol:g})")
    det = r0 * (r4 * r8 - r5 * r7) - r1 * (r3 * r8 - r5 * r6) + r2 * (r3 * r7 - r4 * r6)
    if not det >= 0.0:
        return PoseDefect("rotation", f"rotation is a reflection (det = {det:.6g})",
                          f"is a reflection (det = {det:.6g})", "a rotation (determinant +1)")
    return PoseDefect("translation", f"translation {[x, y, z]} is not finite",
                      f"has translation {[x, y, z]}", "finite numbers")


def pose_problem(T, tol: float = POSE_TOLERANCE) -> str | None:
    """Why T (anything array-like) is not a 4x4 rigid transform, or None if it is."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        return f"pose must be 4x4, got shape {T.shape}"
    if not np.all(np.isfinite(T)):
        return "pose contains NaN or infinity"
    defect = pose_defect(T, tol)
    return None if defect is None else f"pose {defect.summary}"


def is_valid_pose(T, tol: float = POSE_TOLERANCE) -> bool:
    """True when T is a 4x4 rigid transform (see `pose_problem`)."""
    return pose_problem(T, tol) is None


def pose_to_xyz_quat(T) -> tuple[np.ndarray, np.ndarray]:
    """4x4 pose -> (xyz (3,), quaternion (x, y, z, w)) in ROS order."""
    T = np.asarray(T, dtype=float)
    quat = pin.Quaternion(T[:3, :3].copy())
    quat.normalize()
    return T[:3, 3].copy(), np.array([quat.x, quat.y, quat.z, quat.w])


def xyz_quat_to_pose(xyz, quat_xyzw) -> np.ndarray:
    """(xyz, quaternion (x, y, z, w)) -> 4x4 pose; the quaternion is normalised (callers that
    must refuse a non-unit one check it against UNIT_QUATERNION_TOLERANCE first)."""
    q = np.asarray(quat_xyzw, dtype=float).reshape(4)
    norm = float(np.linalg.norm(q))
    if not math.isfinite(norm) or norm < _DIRECTIONLESS:
        raise ValueError(f"quaternion {q.tolist()} has no direction (norm {norm:g})")
    x, y, z, w = q / norm
    T = np.eye(4)
    T[:3, :3] = pin.Quaternion(w, x, y, z).toRotationMatrix()
    T[:3, 3] = np.asarray(xyz, dtype=float).reshape(3)
    return T
