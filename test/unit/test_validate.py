"""client.validate on its own: every check refuses what it must with a message that names the
argument, the element, the value and the allowed range, and returns the value converted.

The client tests reach these checks through Robot's setters; here each one is called directly,
so a check that stops refusing (or refuses with the wrong words) fails here first.
"""

from __future__ import annotations

import math
import re
from enum import IntEnum

import numpy as np
import pytest

from rci_driver import protocol as wire
from rci_driver.client import validate
from rci_driver.errors import ArgumentError
from rci_driver.spec import load_spec

pytestmark = pytest.mark.unit  # the fast tier: no sockets, no processes

SPEC = load_spec("xMate3")  # 6 joints
SPEC7 = load_spec("xMatePro7")


def refused(call, *args, match: str, **kwargs) -> ArgumentError:
    """The ArgumentError `call` raises, whose message contains `match` word for word."""
    with pytest.raises(ArgumentError, match=re.escape(match)) as info:
        call(*args, **kwargs)
    assert isinstance(info.value, ValueError)  # callers that catch ValueError see it too
    return info.value


# -- scalar ------------------------------------------------------------------------------------


def test_scalar_accepts_numbers_in_range_and_returns_a_float():
    for value in (0, 0.5, np.float32(2.0), np.int64(3)):
        x = validate.scalar("x", value, 0.0, 3.0)
        assert type(x) is float and x == float(value)
    assert validate.scalar("x", -1.0, -1.0, 1.0) == -1.0  # both ends are inside
    assert validate.scalar("x", 1.0, -1.0, 1.0) == 1.0


def test_scalar_out_of_range_names_the_argument_the_value_and_the_range_with_unit():
    e = refused(validate.scalar, "mass", 3.5, 0.0, 3.0, "kg",
                match="mass = 3.5 is out of range; allowed: 0..3 kg")
    assert (e.argument, e.index, e.value, e.allowed) == ("mass", None, 3.5, "0..3 kg")
    refused(validate.scalar, "t", -1e-9, 0.0, 1.0,
            match="t = -1e-09 is out of range; allowed: 0..1")


@pytest.mark.parametrize("value,words", [
    (math.nan, "x = nan is not finite; allowed: finite numbers"),
    (math.inf, "x = inf is not finite"),
    (-math.inf, "x = -inf is not finite"),
    (True, "x = True is a bool, not a number; allowed: a number"),
    (np.bool_(False), "is a bool, not a number"),
    ("1.0", "x = '1.0' is not numeric; allowed: numbers"),
    ([1.0], "x = [1.0] is not a single number; allowed: a single number"),
    ([], "is not a single number"),
])
def test_scalar_refuses_what_is_not_one_finite_number(value, words):
    refused(validate.scalar, "x", value, -10.0, 10.0, match=words)
    refused(validate.scalar, "x", None, -10.0, 10.0, match="x = ")  # None is no number either


def test_frequency_is_a_scalar_in_the_models_filter_range():
    lo, hi = SPEC.filter_range
    assert validate.frequency(SPEC, "torque_hz", hi) == hi
    refused(validate.frequency, SPEC, "torque_hz", hi + 1,
            match=f"torque_hz = {hi + 1} is out of range; allowed: {lo:g}..{hi:g} Hz")
    refused(validate.frequency, SPEC, "hz", math.nan, match="hz = nan is not finite")


# -- vectors and joints -------------------------------------------------------------------------


def test_vector_returns_a_float_array_and_broadcasts_scalar_bounds():
    a = validate.vector("v", [1, 2, 3], 3, 0.0, 3.0)
    assert a.dtype == float and a.tolist() == [1.0, 2.0, 3.0]
    assert validate.vector("v", (0.0, -5.0), 2).tolist() == [0.0, -5.0]  # no bounds: any finite


@pytest.mark.parametrize("value,words", [
    ([1.0, 2.0], "v has 2 values; allowed: 3 values"),
    ([1.0] * 4, "v has 4 values"),
    ([], "v has 0 values"),
    ([[1.0, 2.0, 3.0]], "v has shape (1, 3); allowed: 3 values"),
    (1.0, "v has shape ()"),
    ("abc", "v = 'abc' is not numeric"),
    ([1.0, "a", 2.0], "is not numeric"),
])
def test_vector_of_the_wrong_length_or_kind_is_refused(value, words):
    refused(validate.vector, "v", value, 3, match=words)


def test_vector_names_the_first_bad_element():
    e = refused(validate.vector, "v", [0.0, math.nan, math.inf], 3,
                match="v[1] = nan is not finite; allowed: finite numbers")
    assert e.index == 1 and math.isnan(e.value)
    e = refused(validate.vector, "v", [0.5, 2.5, -1.0], 3, [0, 0, 0], [1, 2, 3], "N",
                match="v[1] = 2.5 is out of range; allowed: 0..2 N")
    assert (e.index, e.value, e.allowed) == (1, 2.5, "0..2 N")


def test_joints_take_their_length_from_the_model_and_say_so():
    assert validate.joints("q", [0.0] * 7, SPEC7).shape == (7,)
    refused(validate.joints, "q", [0.0] * 7, SPEC,
            match="q has 7 values; allowed: 6 values (one per joint of the xMate3)")


def test_joint_angles_out_of_range_are_given_in_degrees_too():
    q = np.zeros(6)
    q[2] = SPEC.q_max[2] + 0.1
    e = refused(validate.joints, "q", q, SPEC, SPEC.q_min, SPEC.q_max, "rad",
                match=f"q[2] = {float(q[2])!r} is out of range; allowed: -2.0944..2.0944 rad "
                      "(-120..120 deg)")
    assert e.index == 2


# -- booleans and enums ------------------------------------------------------------------------


@pytest.mark.parametrize("value,expected", [
    (True, True), (False, False), (1, True), (0, False), (np.bool_(True), True),
    (np.int8(0), False),
])
def test_boolean_accepts_bools_and_0_or_1(value, expected):
    b = validate.boolean("on", value)
    assert type(b) is bool and b is expected


@pytest.mark.parametrize("value", [2, -1, 1.0, 0.0, "True", None, [1]])
def test_boolean_refuses_anything_else(value):
    refused(validate.boolean, "on", value,
            match=f"on = {value!r} is not a bool; allowed: True/False (or 1/0)")


def test_enum_accepts_the_member_or_its_int_value_and_returns_the_member():
    m = validate.enum("mode", wire.ControllerMode, 2)
    assert m is wire.ControllerMode.JOINT_IMPEDANCE
    assert validate.enum("mode", wire.ControllerMode, np.int32(0)) is wire.ControllerMode(0)
    assert validate.enum("mode", wire.ControllerMode, wire.ControllerMode.TORQUE) is \
        wire.ControllerMode.TORQUE


def test_enum_refusals_list_the_accepted_members():
    words = "; allowed: StartMotionMode: 0 IDLE, 1 JOINT_POSITION, 2 CARTESIAN_POSITION"
    refused(validate.enum, "motion_mode", wire.StartMotionMode, 7,
            match="motion_mode = 7 is not an accepted StartMotionMode" + words)
    refused(validate.enum, "motion_mode", wire.StartMotionMode, True,
            match="motion_mode = True is not a StartMotionMode")
    refused(validate.enum, "motion_mode", wire.StartMotionMode, 1.0,
            match="motion_mode = 1.0 is not a StartMotionMode")
    refused(validate.enum, "motion_mode", wire.StartMotionMode, "IDLE",
            match="is not a StartMotionMode")


def test_enum_refuses_a_member_of_another_enum_with_the_same_value():
    class Other(IntEnum):
        ONE = 1

    refused(validate.enum, "motion_mode", wire.StartMotionMode, Other.ONE,
            match="is a Other, not a StartMotionMode")


def test_enum_allowed_narrows_the_members():
    allowed = (wire.ControllerMode.JOINT_POSITION, wire.ControllerMode.TORQUE)
    assert validate.enum("mode", wire.ControllerMode, 4, allowed) is wire.ControllerMode.TORQUE
    refused(validate.enum, "mode", wire.ControllerMode, 2, allowed,
            match="mode = 2 is not an accepted ControllerMode; allowed: ControllerMode: "
                  "0 JOINT_POSITION, 4 TORQUE")


# -- poses --------------------------------------------------------------------------------------


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    t = np.eye(4)
    t[:2, :2] = [[c, -s], [s, c]]
    return t


def test_pose_accepts_4x4_or_16_row_major_values():
    t = rot_z(0.3)
    t[:3, 3] = (0.1, 0.2, 0.3)
    np.testing.assert_array_equal(validate.pose("frame", t), t)
    a = validate.pose("frame", t.ravel().tolist())
    assert a.shape == (4, 4) and np.array_equal(a, t)
    near = t.copy()
    near[0, 0] += 5e-6  # inside the tolerance
    validate.pose("frame", near)


@pytest.mark.parametrize("change,words", [
    (lambda t: t[:3], "frame has shape (3, 4); allowed: a 4x4 matrix or 16 row-major values"),
    (lambda t: t.ravel()[:12], "frame has shape (12,)"),
    (lambda t: np.where(np.eye(4, dtype=bool), t, math.nan), "frame[1] = nan is not finite"),
])
def test_pose_of_the_wrong_shape_or_not_finite_is_refused(change, words):
    refused(validate.pose, "frame", change(rot_z(0.2)), match=words)


def test_pose_names_what_is_wrong_with_the_transform():
    t = np.eye(4)
    t[3] = (0.0, 0.0, 0.1, 1.0)
    e = refused(validate.pose, "frame", t, match="frame has bottom row")
    assert "0 0 0 1" in e.allowed and e.argument == "frame"
    t = np.eye(4)
    t[:3, 1] *= 1.01
    assert "column 1" in str(refused(validate.pose, "frame", t, match="frame has rotation"))
    t = np.eye(4)
    t[:3, :3] = [[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    t[:3, 1] /= np.linalg.norm(t[:3, 1])  # unit but not orthogonal
    assert "orthogonal" in refused(validate.pose, "frame", t, match="columns 0 and 1").allowed
    t = np.diag([1.0, 1.0, -1.0, 1.0])  # orthonormal but a reflection
    refused(validate.pose, "flange_T_tcp", t, match="flange_T_tcp is a reflection")


# -- the commands' arguments ---------------------------------------------------------------------


@pytest.mark.parametrize("check,name,maximum,unit", [
    (validate.collision_thresholds, "thresholds", SPEC.collision_max, "Nm"),
    (validate.joint_impedance, "stiffness", SPEC.joint_impedance_max, "Nm/rad"),
])
def test_per_joint_settings_are_within_0_and_the_models_maximum(check, name, maximum, unit):
    np.testing.assert_array_equal(check(SPEC, maximum), maximum)
    too_high = maximum.copy()
    too_high[3] *= 1.5
    e = refused(check, SPEC, too_high,
                match=f"{name}[3] = {float(too_high[3])!r} is out of range; "
                      f"allowed: 0..{maximum[3]:g} {unit}")
    assert e.index == 3
    refused(check, SPEC, -np.ones(6), match=f"{name}[0] = -1.0 is out of range")
    refused(check, SPEC, np.ones(7), match=f"{name} has 7 values")


def test_cartesian_impedance_and_wrench_ranges():
    k = SPEC.cartesian_impedance_max
    np.testing.assert_array_equal(validate.cartesian_impedance(SPEC, k), k)
    refused(validate.cartesian_impedance, SPEC, k + 1, match="stiffness[0] = ")
    refused(validate.cartesian_impedance, SPEC, k + 1, "desired", match="desired[0] = ")
    refused(validate.cartesian_impedance, SPEC, k[:5], match="stiffness has 5 values")
    m = SPEC.wrench_max
    np.testing.assert_array_equal(validate.wrench(SPEC, -m), -m)
    w = np.zeros(6)
    w[4] = -m[4] - 1
    refused(validate.wrench, SPEC, w,
            match=f"wrench[4] = {float(w[4])!r} is out of range; allowed: {-m[4]:g}..{m[4]:g} "
                  "(N x3, Nm x3)")


def test_soft_joint_limits_are_inside_the_model_and_lower_below_upper():
    up, lo = validate.joint_limits(SPEC, SPEC.q_max * 0.5, SPEC.q_min * 0.5)
    np.testing.assert_array_equal(up, SPEC.q_max * 0.5)
    np.testing.assert_array_equal(lo, SPEC.q_min * 0.5)
    upper = SPEC.q_max.copy()
    upper[1] += 0.01
    refused(validate.joint_limits, SPEC, upper, SPEC.q_min, match="upper[1] = ")
    lower = SPEC.q_min * 0.5
    lower[4] = 0.2
    upper = SPEC.q_max * 0.5
    upper[4] = 0.2  # equal: not below
    e = refused(validate.joint_limits, SPEC, upper, lower,
                match="lower[4] = 0.2 is not below upper[4] = 0.2 rad")
    assert e.index == 4 and e.argument == "lower"


def test_box_size_is_three_positive_lengths():
    assert validate.box_size([0.1, 0.2, 0.3]).tolist() == [0.1, 0.2, 0.3]
    refused(validate.box_size, [0.1, 0.0, 0.3],
            match="size[1] = 0.0 is not a positive size; allowed: greater than 0 m")
    refused(validate.box_size, [0.1, 0.2], match="size has 2 values")


# -- loads ---------------------------------------------------------------------------------------


def test_load_accepts_three_forms_of_inertia_and_returns_nine_values():
    diag = [0.01, 0.02, 0.03]
    full = np.diag(diag)
    full[0, 1] = full[1, 0] = 0.001
    for inertia, expected in ((diag, np.diag(diag)), (full, full), (full.ravel(), full)):
        m, c, i = validate.load(SPEC, 1.5, [0.0, 0.0, 0.05], inertia)
        assert m == 1.5 and c.tolist() == [0.0, 0.0, 0.05]
        np.testing.assert_array_equal(i, expected.ravel())
        assert i.shape == (9,)


def test_load_refusals_name_the_part():
    ok = [0.01] * 3
    refused(validate.load, SPEC, SPEC.payload_max + 0.5, [0.0] * 3, ok,
            match=f"mass = {SPEC.payload_max + 0.5} is out of range; allowed: "
                  f"0..{SPEC.payload_max:g} kg")
    refused(validate.load, SPEC, -0.1, [0.0] * 3, ok, match="mass = -0.1 is out of range")
    refused(validate.load, SPEC, 1.0, [0.0, math.nan, 0.0], ok, match="center[1] = nan")
    refused(validate.load, SPEC, 1.0, [0.0] * 3, [0.01] * 4,
            match="inertia has shape (4,); allowed: 3 diagonal values, or 9 row-major values")
    refused(validate.load, SPEC, 1.0, [0.0] * 3, [0.01, -0.02, 0.03],
            match="inertia[4] = -0.02 has a negative diagonal element")
    asym = np.diag([0.01, 0.02, 0.03])
    asym[0, 2] = 0.005
    e = refused(validate.load, SPEC, 1.0, [0.0] * 3, asym,
                match="inertia[2] = 0.005 is not symmetric; allowed: equal to inertia[6]")
    assert e.index == 2
    refused(validate.load, SPEC, 1.0, [0.0] * 3, [0.01, math.inf, 0.01],
            match="inertia[4] = inf is not finite")
