"""rci_driver.geometry: the one pose check (and that every layer uses it), the conversions."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from rci_driver.client import validate
from rci_driver.errors import ArgumentError
from rci_driver.geometry import (
    POSE_TOLERANCE,
    is_valid_pose,
    pose_defect,
    pose_problem,
    pose_to_xyz_quat,
    xyz_quat_to_pose,
)
from rci_driver.kinematics import RobotModel
from rci_driver.motion.checks import as_pose
from rci_driver.sim.limits import pose_problem_fast
from rci_driver.spec import load_spec

pytestmark = pytest.mark.unit


def tool() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = pin.exp3(np.array([0.3, -0.2, 0.4]))
    T[:3, 3] = (0.01, -0.02, 0.12)
    return T


def spoiled(what: str) -> np.ndarray:
    T = tool()
    if what == "bottom row":
        T[3, 2] = 0.1
    elif what == "column norms":
        T[:3, 1] *= 1.001
    elif what == "not orthogonal":
        c = T[:3, 1] + 1e-3 * T[:3, 0]
        T[:3, 1] = c / np.linalg.norm(c)
    elif what == "reflection":
        T[:3, 2] = -T[:3, 2]
    elif what == "NaN":
        T[0, 3] = math.nan
    return T


BAD = ("bottom row", "column norms", "not orthogonal", "reflection", "NaN")


def test_pose_validity_checker():
    good = tool()
    assert is_valid_pose(good) and pose_problem(good) is None
    assert is_valid_pose(np.eye(4))
    for why in BAD:
        T = spoiled(why)
        assert not is_valid_pose(T), why
        assert why in pose_problem(T)
    assert "4x4" in pose_problem(np.eye(3))
    # within the tolerance is still fine
    T = good.copy()
    T[3, 3] = 1.0 + 0.5 * POSE_TOLERANCE
    assert is_valid_pose(T)


def test_defect_names_the_part_for_every_error_type():
    parts = {"bottom row": "bottom row", "column norms": "rotation", "not orthogonal": "rotation",
             "reflection": "rotation", "NaN": "translation"}
    for why, part in parts.items():
        d = pose_defect(spoiled(why))
        assert d is not None and d.part == part, why
        assert d.summary and d.detail and d.allowed
    d = pose_defect(spoiled("column norms"))
    assert d.detail == "has rotation column 1 of length 1.001"
    assert "unit columns" in d.allowed and f"{POSE_TOLERANCE:g}" in d.allowed
    assert "det = -1" in pose_defect(spoiled("reflection")).summary


def test_nan_in_the_rotation_fails_without_a_finite_check_first():
    """The 1 kHz callers do not look for NaN first: the check itself must fail on it."""
    for i, j in ((0, 0), (1, 2), (2, 1), (3, 3)):
        T = tool()
        T[i, j] = math.nan
        assert pose_defect(T) is not None, (i, j)
    T = tool()
    T[2, 3] = math.inf
    assert pose_defect(T).part == "translation"


def test_the_fast_pass_and_the_words_agree_at_the_edge_of_the_tolerance():
    """A pose refused by the fast pass is always described as what it is (never as a finite
    translation 'not finite'), right at the tolerance too."""
    rng = np.random.default_rng(3)
    refused = 0
    for _ in range(3000):
        T = tool()
        T[:4, :3] += rng.uniform(-1.2, 1.2, (4, 3)) * POSE_TOLERANCE * (rng.random((4, 3)) < 0.3)
        d = pose_defect(T)
        if d is not None:
            refused += 1
            assert d.part != "translation", T
    assert 100 < refused < 2900  # both sides of the edge were tried


def sim_check(T: np.ndarray) -> None:
    problem = pose_problem_fast(T)
    if problem is not None:
        raise ValueError(problem)


def test_every_layer_applies_the_same_check():
    """The client's arguments, the motion generators and shapers, the kinematics and the
    simulator accept and refuse the same poses."""
    model = RobotModel(load_spec("xMate3"))
    T_ok = tool()
    T_ok[3, 3] = 1.0 + 0.9 * POSE_TOLERANCE
    T_ok[:3, 0] *= 1.0 + 0.9 * POSE_TOLERANCE
    checks = {
        "validate.pose": lambda T: validate.pose("T", T),
        "motion.as_pose": lambda T: as_pose(T, "T"),
        "RobotModel.set_tcp": model.set_tcp,
        "sim pose_problem_fast": sim_check,
    }
    accepted = []
    for name, check in checks.items():
        check(T_ok)
        for why in BAD:
            try:
                check(spoiled(why))
            except ValueError:
                continue
            accepted.append(f"{name} accepted a pose with {why}")
    assert not accepted


def test_argument_errors_say_what_and_what_is_allowed():
    with pytest.raises(ArgumentError, match=r"^T has rotation column 1 of length 1\.001; "
                                            r"allowed: unit columns \(tolerance 1e-05\)$"):
        validate.pose("T", spoiled("column norms"))
    with pytest.raises(ArgumentError, match=r"T is a reflection \(det = -1\)"):
        validate.pose("T", spoiled("reflection"))


def test_a_pose_from_position_and_quaternion():
    T = validate.xyz_quat_pose("tcp", [0.1, 0.2, 0.3], [0.0, 0.0, 0.0, 1.0 + 5e-4])
    np.testing.assert_allclose(T[:3, 3], [0.1, 0.2, 0.3])
    with pytest.raises(ArgumentError, match=r"^tcp.orientation has norm 0\.9; allowed: a unit "):
        validate.xyz_quat_pose("tcp", [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.9])
    with pytest.raises(ArgumentError, match=r"tcp.position\[1\] = nan is not finite"):
        validate.xyz_quat_pose("tcp", [0.0, math.nan, 0.0], [0.0, 0.0, 0.0, 1.0])


def test_xyz_quat_round_trip():
    T = tool()
    xyz, quat = pose_to_xyz_quat(T)
    assert quat.shape == (4,) and abs(np.linalg.norm(quat) - 1.0) < 1e-12
    np.testing.assert_allclose(xyz_quat_to_pose(xyz, quat), T, atol=1e-12)
    # ROS order (x, y, z, w): a quarter turn about z
    Tz = xyz_quat_to_pose([1, 2, 3], [0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)])
    np.testing.assert_allclose(Tz[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(xyz_quat_to_pose([0, 0, 0], [0, 0, 0, 2.0]), np.eye(4))
    with pytest.raises(ValueError, match="quaternion"):
        xyz_quat_to_pose([0, 0, 0], [0, 0, 0, 0])
