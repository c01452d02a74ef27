"""Checking a FollowJointTrajectory goal before anything moves (no rclpy here).

A goal is refused with INVALID_JOINTS (unknown, repeated or missing joint names; multi-DOF
joints) or INVALID_GOAL (no points, wrong lengths, NaN, times not strictly increasing, a position
outside the soft limits, a velocity over the limit — given, or of the interpolated path — the
first point away from the measured position), and the text names the field, the joint, the point
and the limit. Joints the goal leaves out are kept where they are. Tolerances follow
control_msgs: 0 takes the server's default, a negative value means not checked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rci_driver.controllers.joint_trajectory import Spline
from rci_driver.motion import joint_limits, soft_limits
from rci_driver.shaping import ShapingConfig
from rci_driver.spec import RobotSpec

INVALID_GOAL, INVALID_JOINTS, OLD_HEADER_TIMESTAMP = -1, -2, -3
MAX_DURATION = 600.0  # s
HOLD_TIME = 0.1  # s to reach a lone point given at time 0
SAMPLES = 20000  # at most this many samples when checking the interpolated path


class GoalRefused(Exception):
    def __init__(self, code: int, text: str) -> None:
        super().__init__(text)
        self.code = code


@dataclass
class Tolerances:
    """Per joint (our order); NaN = not checked."""

    path_position: np.ndarray
    path_velocity: np.ndarray
    goal_position: np.ndarray
    goal_velocity: np.ndarray
    goal_time: float  # s after the end; the goal tolerance must be met by then


@dataclass
class Goal:
    """The checked goal: points in our joint order (subset filled with the current position)."""

    times: np.ndarray  # (K,) time_from_start, s
    positions: np.ndarray  # (K, n)
    velocities: np.ndarray  # (K, n), NaN rows where the point gives none
    accelerations: np.ndarray
    given: list[int]  # indices (our order) of the joints the goal names
    tolerances: Tolerances


def _duration(d) -> float:
    return d.sec + d.nanosec * 1e-9


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def check_names(names: list[str], joints: tuple[str, ...]) -> list[int]:
    """The goal's joint names -> our indices (any order, a subset allowed)."""
    if not names:
        raise GoalRefused(INVALID_JOINTS, f"trajectory.joint_names is empty; allowed: a subset "
                          f"of {', '.join(joints)}")
    out = []
    for i, name in enumerate(names):
        if name not in joints:
            raise GoalRefused(INVALID_JOINTS, f"trajectory.joint_names[{i}] = {name!r} is not a "
                              f"joint of this arm; allowed: {', '.join(joints)}")
        if joints.index(name) in out:
            raise GoalRefused(INVALID_JOINTS, f"trajectory.joint_names[{i}] = {name!r} is "
                              "repeated")
        out.append(joints.index(name))
    return out


def _values(point, field: str, k: int, width: int, required: bool) -> np.ndarray | None:
    values = list(getattr(point, field))
    if not values and not required:
        return None
    if len(values) != width:
        raise GoalRefused(INVALID_GOAL, f"trajectory.points[{k}].{field} has {len(values)} "
                          f"values; allowed: {width} (one per joint name)"
                          + ("" if required else " or none"))
    a = np.asarray(values, dtype=float)
    if not np.isfinite(a).all():
        j = int(np.flatnonzero(~np.isfinite(a))[0])
        raise GoalRefused(INVALID_GOAL, f"trajectory.points[{k}].{field}[{j}] = {a[j]} is not "
                          "finite")
    return a


def soft_range(spec: RobotSpec, user_limits=None) -> tuple[np.ndarray, np.ndarray]:
    """The joint range the shaper keeps commands to (the model's, or SetJointLimit's with
    auto_limit, less the soft-limit margin)."""
    m = ShapingConfig().soft_limit_margin_rad
    lo, hi = soft_limits(spec, m)
    if user_limits is not None and user_limits.auto_limit:
        lo = np.maximum(lo, np.asarray(user_limits.lower) + m)
        hi = np.minimum(hi, np.asarray(user_limits.upper) - m)
    return lo, hi


def check_goal(request, spec: RobotSpec, joints: tuple[str, ...], q_now: np.ndarray,
               defaults: dict, user_limits=None) -> Goal:
    """The checked goal, or GoalRefused naming what is wrong."""
    traj = request.trajectory
    if request.multi_dof_trajectory.joint_names or request.multi_dof_trajectory.points:
        raise GoalRefused(INVALID_JOINTS, "multi_dof_trajectory is not empty; this arm has no "
                          "multi-DOF joints")
    given = check_names(list(traj.joint_names), joints)
    if not traj.points:
        raise GoalRefused(INVALID_GOAL, "trajectory.points is empty; allowed: at least one point")
    n, width = spec.n, len(given)
    kk = len(traj.points)
    times = np.zeros(kk)
    P = np.tile(q_now, (kk, 1))
    V = np.full((kk, n), np.nan)
    A = np.full((kk, n), np.nan)
    for k, p in enumerate(traj.points):
        t = _duration(p.time_from_start)
        if t < 0 or (k and t <= times[k - 1]):
            low = "0 s" if not k else f"later than points[{k - 1}] ({_fmt(times[k - 1])} s)"
            raise GoalRefused(INVALID_GOAL, f"trajectory.points[{k}].time_from_start = "
                              f"{_fmt(t)} s is not strictly increasing; allowed: {low}")
        if t > MAX_DURATION:
            raise GoalRefused(INVALID_GOAL, f"trajectory.points[{k}].time_from_start = "
                              f"{_fmt(t)} s; allowed: 0..{MAX_DURATION:g} s")
        times[k] = t
        P[k, given] = _values(p, "positions", k, width, True)
        v = _values(p, "velocities", k, width, False)
        a = _values(p, "accelerations", k, width, False)
        if a is not None and v is None:
            raise GoalRefused(INVALID_GOAL, f"trajectory.points[{k}] has accelerations but no "
                              "velocities")
        if v is not None:
            V[k] = 0.0
            V[k, given] = v
        if a is not None:
            A[k] = 0.0
            A[k, given] = a
    lo, hi = soft_range(spec, user_limits)
    vmax = joint_limits(spec, 1.0, ShapingConfig().margin)[0]
    for k in range(kk):
        for j in given:
            if not lo[j] <= P[k, j] <= hi[j]:
                raise GoalRefused(INVALID_GOAL, f"trajectory.points[{k}].positions of "
                                  f"{joints[j]} = {_fmt(P[k, j])} rad is outside the soft "
                                  f"limits; allowed: {_fmt(lo[j])}..{_fmt(hi[j])} rad")
            if not math.isnan(V[k, j]) and abs(V[k, j]) > vmax[j]:
                raise GoalRefused(INVALID_GOAL, f"trajectory.points[{k}].velocities of "
                                  f"{joints[j]} = {_fmt(V[k, j])} rad/s is over the limit; "
                                  f"allowed: |v| <= {_fmt(vmax[j])} rad/s")
    tol = _tolerances(request, joints, given, defaults)
    start = float(defaults["start_tolerance"])
    if times[0] == 0.0:
        far = np.abs(P[0] - q_now)
        j = int(np.argmax(far))
        if far[j] > start:
            raise GoalRefused(INVALID_GOAL, f"trajectory.points[0] (time 0) of {joints[j]} = "
                              f"{_fmt(P[0, j])} rad is {_fmt(far[j])} rad from the measured "
                              f"position {_fmt(q_now[j])} rad; allowed: <= {_fmt(start)} rad "
                              "(start_tolerance)")
    return Goal(times, P, V, A, given, tol)


def _tolerances(request, joints, given, defaults) -> Tolerances:
    n = len(joints)

    def table(entries, field: str, default: float) -> np.ndarray:
        out = np.full(n, np.nan if default <= 0 else default)
        for i, e in enumerate(entries):
            if e.name not in joints:
                raise GoalRefused(INVALID_JOINTS, f"{field}[{i}].name = {e.name!r} is not a "
                                  f"joint of this arm; allowed: {', '.join(joints)}")
        return out

    def fill(out: np.ndarray, entries, attr: str) -> np.ndarray:
        for e in entries:
            value = float(getattr(e, attr))
            j = joints.index(e.name)
            if value > 0:
                out[j] = value
            elif value < 0:
                out[j] = np.nan  # "erased": not checked
        return out

    pp = fill(table(request.path_tolerance, "path_tolerance", defaults["path_tolerance"]),
              request.path_tolerance, "position")
    pv = fill(np.full(n, np.nan), request.path_tolerance, "velocity")
    gp = fill(table(request.goal_tolerance, "goal_tolerance", defaults["goal_tolerance"]),
              request.goal_tolerance, "position")
    gv = fill(np.full(n, float(defaults["stopped_velocity_tolerance"]) or np.nan),
              request.goal_tolerance, "velocity")
    gt = _duration(request.goal_time_tolerance)
    return Tolerances(pp, pv, gp, gv, gt if gt > 0 else float(defaults["goal_time"]))


def plan(goal: Goal, start_q, start_v, start_a) -> Spline:
    """The spline from the start state (t = 0) through the goal's points. A first point at
    time 0 is replaced by the start state (it was checked to be near it)."""
    t, P, V, A = goal.times, goal.positions, goal.velocities, goal.accelerations
    if t[0] == 0.0 and len(t) > 1:
        t, P, V, A = t[1:], P[1:], V[1:], A[1:]
    elif t[0] == 0.0:  # a single point at time 0 (near here): go there in HOLD_TIME, hold
        t = np.array([HOLD_TIME])
    times = np.concatenate(([0.0], t))
    pos = np.vstack([start_q, P])
    vel = np.vstack([start_v, V])
    acc = np.vstack([start_a, A])
    return Spline.through(times, pos, vel, acc)


def check_path(spline: Spline, goal: Goal, spec: RobotSpec, joints, user_limits=None) -> None:
    """The interpolated path inside the soft limits and the velocity limit (INVALID_GOAL naming
    the joint, the segment and the limit otherwise)."""
    dur = spline.duration
    ts = np.linspace(0.0, dur, int(min(SAMPLES, max(2, dur * 1000.0 + 1))))
    q, dq, _ = spline.sample(ts)
    lo, hi = soft_range(spec, user_limits)
    vmax = joint_limits(spec, 1.0, ShapingConfig().margin)[0]
    offset = 0 if goal.times[0] == 0.0 else 1  # spline knot i+offset... goal point i

    def where(t: float) -> str:
        k = int(np.searchsorted(spline.t, t, side="right")) - 1
        k = min(max(k, 0), len(spline.t) - 2)
        a = "the start" if k == 0 and offset else f"points[{k - offset}]"
        return f"between {a} and points[{k + 1 - offset}] (t = {_fmt(t)} s)"

    for name, bad, text in (
            ("positions", (q < lo - 1e-9) | (q > hi + 1e-9), "outside the soft limits; "
             "allowed: {lo}..{hi} rad"),
            ("velocity", np.abs(dq) > vmax * (1 + 1e-9), "over the limit; allowed: |v| <= "
             "{v} rad/s")):
        if bad.any():
            i, j = np.argwhere(bad)[0]
            value = q[i, j] if name == "positions" else dq[i, j]
            raise GoalRefused(INVALID_GOAL, (
                f"the interpolated {name} of {joints[j]} {where(ts[i])} = {_fmt(value)} is "
                + text.format(lo=_fmt(lo[j]), hi=_fmt(hi[j]), v=_fmt(vmax[j]))))
