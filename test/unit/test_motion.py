"""Motion generators: synchronised rest-to-rest joint moves, straight Cartesian moves, streaming.

Every limit is checked the way the controller checks commands: finite differences of the
sampled outputs (padded with the rest state before and after, so "starts and ends at rest" is
part of the check).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pinocchio as pin
import pytest
from limit_checks import TOL, H, fd_ratios, make_pose, pose_fd_ratios

from rci_driver.controllers.cartesian_pose import OnlineCartesianTarget
from rci_driver.errors import ArgumentError
from rci_driver.kinematics import RobotModel
from rci_driver.motion import (
    CartesianMotionGenerator,
    JointMotionGenerator,
    OnlineJointTarget,
    SpeedFactor,
    joint_limits,
    plan_cartesian_move,
    plan_joint_move,
    planning,
)
from rci_driver.spec import MODELS, load_spec

pytestmark = pytest.mark.unit  # the fast tier: no sockets, no processes


def run_joint(gen: JointMotionGenerator, q0) -> tuple[np.ndarray, int]:
    gen.start(q0)
    out, done, k = [q0, q0, q0], False, 0
    while not done:
        q, done = gen.step()
        out.append(q)
        k += 1
        assert k < 100_000
    return np.array(out + [out[-1], out[-1], out[-1]]), k


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("speed", [1.0, 0.3])
def test_joint_move_is_synchronised_within_limits_and_exact(model, speed):
    spec = load_spec(model)
    q0 = 0.3 * spec.q_min
    goal = 0.6 * spec.q_max
    goal[1] = q0[1]  # one joint does not move
    gen = JointMotionGenerator(spec, speed, goal)
    traj, steps = run_joint(gen, q0)
    assert np.array_equal(traj[-1], goal)
    assert steps == round(gen.duration / H) and gen.duration > 0.1
    r = fd_ratios(traj, gen.max_velocity, gen.max_acceleration, gen.max_jerk)
    assert (r <= TOL).all(), r
    assert r.max() > 0.9  # the move does use its limits (time-optimal for the slowest joint)
    np.testing.assert_allclose(gen.max_velocity, speed * 0.9 * spec.dq_max)
    np.testing.assert_allclose(gen.max_jerk, speed * 0.9 * spec.dddq_max)
    # synchronised: every moving joint is still moving on the last cycle before the end
    moving = np.flatnonzero(goal != q0)
    last = traj[-5]  # the sample before the final goal sample (3 pads + the goal)
    assert (np.abs(last[moving] - goal[moving]) > 0).all()
    assert np.array_equal(traj[:, 1], np.full(len(traj), q0[1]))
    # finished stays finished, at the goal
    q, done = gen.step()
    assert done and np.array_equal(q, goal)


def test_joint_move_restarts_from_a_new_start():
    spec = load_spec("xMatePro7")
    gen = JointMotionGenerator(spec, 0.5, np.full(7, 0.2))
    run_joint(gen, np.zeros(7))
    traj, _ = run_joint(gen, np.full(7, -0.2))
    assert np.array_equal(traj[-1], np.full(7, 0.2))
    np.testing.assert_allclose(traj[3], np.full(7, -0.2), atol=1e-6)


@pytest.mark.parametrize("bad,problem", [
    (0.0, "= 0.0 is out of range"), (-0.1, "= -0.1 is out of range"),
    (1.01, "= 1.01 is out of range"), (0.0009, "= 0.0009 is out of range"),
    (math.nan, "= nan is not finite"), (math.inf, "= inf is not finite"),
    (True, "= True is a bool, not a number"), ("0.5", "= '0.5' is not a number"),
    ([0.5], "= [0.5] is not a single number"), (None, "= None is not numeric"),
])
def test_bad_speed_factor_is_refused_with_value_and_range(bad, problem):
    spec = load_spec("xMate3")
    words = re.escape(f"speed_factor {problem}; allowed: 0.001..1")
    for make in (lambda: SpeedFactor(bad),
                 lambda: JointMotionGenerator(spec, bad, np.zeros(6)),
                 lambda: CartesianMotionGenerator(spec, bad, np.eye(4)),
                 lambda: OnlineJointTarget(spec, bad),
                 lambda: OnlineCartesianTarget(spec, bad),
                 lambda: joint_limits(spec, bad)):
        with pytest.raises(ArgumentError, match=words) as info:
            make()
        assert isinstance(info.value, ValueError) and info.value.argument == "speed_factor"
    with pytest.raises(ArgumentError, match=r"^elbow_speed = 0\.0 is out of range"):
        SpeedFactor(0.0, "elbow_speed")  # the field is named as the caller calls it


def test_speed_factor_is_a_float_checked_once():
    s = SpeedFactor(np.float32(0.25))
    assert type(s) is SpeedFactor and s == 0.25 and isinstance(s, float)
    assert SpeedFactor(s) is s  # passed on, not checked again
    assert SpeedFactor(1) == 1.0 and SpeedFactor(SpeedFactor.MIN) == 0.001
    assert JointMotionGenerator(load_spec("xMate3"), 0.5, np.zeros(6)).speed_factor == 0.5


def test_goal_outside_joint_limits_names_the_joint_and_limit():
    spec = load_spec("xMatePro3")
    goal = np.zeros(7)
    goal[3] = spec.q_max[3] + 0.01
    with pytest.raises(ValueError, match=r"q_goal\[3\] = 2\.10\d+ rad is outside joint 4's limits "
                                         r"\[-2\.094395, 2\.094395\]"):
        JointMotionGenerator(spec, 0.5, goal)
    with pytest.raises(ValueError, match=r"q_goal has shape \(6,\), expected \(7,\)"):
        JointMotionGenerator(spec, 0.5, np.zeros(6))
    with pytest.raises(ValueError, match=r"q_goal\[2\] is nan"):
        JointMotionGenerator(spec, 0.5, [0, 0, math.nan, 0, 0, 0, 0])
    # inside the limits but within the 1 deg soft margin: moved onto the soft limit
    goal[3] = spec.q_max[3] - 0.001
    gen = JointMotionGenerator(spec, 0.5, goal)
    assert gen.q_goal[3] == pytest.approx(spec.q_max[3] - math.radians(1.0))


def run_cartesian(gen: CartesianMotionGenerator, t0) -> list[np.ndarray]:
    gen.start(t0)
    out, done = [t0, t0, t0], False
    while not done:
        t, done = gen.step()
        out.append(t)
    return out + [out[-1], out[-1], out[-1]]


@pytest.mark.parametrize("speed", [1.0, 0.25])
def test_cartesian_move_is_straight_and_within_limits(speed):
    spec = load_spec("xMatePro7")
    t0 = make_pose([0.45, -0.1, 0.5], [math.pi, 0.0, 0.0])
    t1 = make_pose([0.2, 0.3, 0.35], [2.4, 0.6, -0.5])
    gen = CartesianMotionGenerator(spec, speed, t1)
    poses = run_cartesian(gen, t0)
    assert np.array_equal(poses[-1], t1)
    assert len(poses) - 6 == round(gen.duration / H)
    p = np.array([t[:3, 3] for t in poses])
    u = (t1[:3, 3] - t0[:3, 3]) / np.linalg.norm(t1[:3, 3] - t0[:3, 3])
    rel = p - t0[:3, 3]
    off_line = np.linalg.norm(rel - np.outer(rel @ u, u), axis=1)
    assert off_line.max() < 1e-6
    # rotation about one fixed axis: every R0^T R is exp3 of a multiple of the same vector
    w = pin.log3(t0[:3, :3].T @ t1[:3, :3])
    for t in poses[3:-3]:
        assert np.linalg.norm(np.cross(pin.log3(t0[:3, :3].T @ t[:3, :3]), w)) < 1e-9
    k = speed * 0.9
    lims = (spec.dp_max * k, spec.ddp_max * k, spec.dddp_max * k)
    for frame in ("body", "space"):
        r = pose_fd_ratios(poses, *lims, frame=frame)
        assert (r <= TOL).all(), r
    assert r.max() > 0.9


def test_cartesian_move_pure_rotation_and_no_move():
    spec = load_spec("xMate7")
    t0 = make_pose([0.4, 0.0, 0.4], [math.pi, 0, 0])
    t1 = make_pose([0.4, 0.0, 0.4], [math.pi - 1.0, 0, 0])
    poses = run_cartesian(CartesianMotionGenerator(spec, 1.0, t1), t0)
    r = pose_fd_ratios(poses, spec.dp_max * 0.9, spec.ddp_max * 0.9, spec.dddp_max * 0.9)
    assert (r <= TOL).all() and r[1].max() > 0.9 and r[0].max() == 0
    gen = CartesianMotionGenerator(spec, 0.5, t0)
    gen.start(t0)
    assert gen.duration == 0.0
    t, done = gen.step()
    assert done and np.array_equal(t, t0)


def test_cartesian_move_refuses_bad_poses():
    spec = load_spec("xMate7")
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match=r"pose_goal\[:3, :3\] is not a rotation"):
        CartesianMotionGenerator(spec, 0.5, bad)
    bad = np.eye(4)
    bad[1, 3] = math.inf
    with pytest.raises(ValueError, match=r"pose_goal\[1, 3\] is inf"):
        CartesianMotionGenerator(spec, 0.5, bad)


def test_online_target_retargets_continuously_and_settles():
    spec = load_spec("xMatePro7")
    tgt = OnlineJointTarget(spec, 0.8)
    q0 = np.zeros(7)
    tgt.reset(q0)
    assert tgt.at_target
    out = [q0, q0, q0]
    tgt.set_target(np.full(7, 1.0))
    assert not tgt.at_target
    goals = [np.full(7, -0.8), np.linspace(-1, 1, 7), 0.5 * spec.q_max]
    jumps = []
    for k in range(6000):
        if k in (150, 400, 700):  # mid-motion, at speed
            v_before, a_before = tgt.velocity, tgt.acceleration
            assert np.abs(v_before).max() > 0.3
            tgt.set_target(goals[(150, 400, 700).index(k)])
            out.append(tgt.step())
            jumps.append((np.abs(tgt.velocity - v_before).max(),
                          np.abs(tgt.acceleration - a_before).max()))
        else:
            out.append(tgt.step())
        if k > 700 and tgt.at_target:
            break
    assert tgt.at_target
    assert np.array_equal(out[-1], 0.5 * spec.q_max)
    out += [out[-1]] * 3
    r = fd_ratios(out, tgt.max_velocity, tgt.max_acceleration, tgt.max_jerk)
    assert (r <= TOL).all(), r
    for dv, da in jumps:  # across a retarget velocity and acceleration change by one step only
        assert dv <= tgt.max_acceleration.max() * H * TOL
        assert da <= tgt.max_jerk.max() * H * TOL
    with pytest.raises(ValueError, match=r"q_target\[6\] = 7\.0+ rad is outside joint 7's"):
        tgt.set_target([0, 0, 0, 0, 0, 0, 7.0])


def test_online_target_needs_reset():
    tgt = OnlineJointTarget(load_spec("xMate3"))
    with pytest.raises(RuntimeError, match="before reset"):
        tgt.step()


def test_generators_keep_to_time_across_skipped_cycles():
    """step(k) after lost or skipped states lands where k single steps would: what is sent
    stays a sample of one smooth profile (a generator that lags would bend it)."""
    spec = load_spec("xMatePro7")
    goal = spec.q_min * 0.3 + spec.q_max * 0.2
    a, b = JointMotionGenerator(spec, 0.5, goal), JointMotionGenerator(spec, 0.5, goal)
    q0 = np.zeros(spec.n)
    a.start(q0)
    b.start(q0)
    for _ in range(4):
        qa, _ = a.step()
    qb, _ = b.step(4)
    np.testing.assert_array_equal(qa, qb)
    s, t = OnlineJointTarget(spec), OnlineJointTarget(spec)
    for x in (s, t):
        x.reset(q0)
        x.set_target(goal)
    for _ in range(3):
        qs = s.step()
    np.testing.assert_allclose(t.step(3), qs, atol=1e-12)
    np.testing.assert_allclose(t.velocity, s.velocity, atol=1e-12)


# -- move planning: each space's limits kept in the other ---------------------------------------


@pytest.mark.parametrize("model", MODELS)
def test_joint_plan_slows_a_fast_move_so_the_tcp_keeps_its_velocity_limit(model):
    robot = RobotModel(load_spec(model))
    spec = robot.spec
    q0, goal = 0.3 * spec.q_min, 0.6 * spec.q_max

    def tcp_speed(speed):  # translational and rotational peak over dp_max, by finite differences
        gen = JointMotionGenerator(spec, speed, goal)
        traj, _ = run_joint(gen, q0)
        free = (np.inf, np.inf)
        return pose_fd_ratios([robot.fk(q) for q in traj], spec.dp_max, free, free)[:, 0]

    assert tcp_speed(1.0).max() > 1.0  # the joint limits alone would let the TCP go too fast
    plan = plan_joint_move(robot, q0, goal, 1.0)
    assert 0.001 < plan.speed_factor < 1.0 and type(plan.speed_factor) is SpeedFactor
    assert tcp_speed(plan.speed_factor).max() <= planning.TCP_SPEED_SHARE * TOL
    gen = JointMotionGenerator(spec, plan.speed_factor, goal)
    gen.start(q0)
    assert plan.duration == gen.duration and np.array_equal(plan.goal, gen.q_goal)


def test_joint_plan_keeps_a_slow_speed_and_clamps_the_goal_into_the_soft_limits():
    robot = RobotModel(load_spec("xMatePro7"))
    spec = robot.spec
    goal = np.zeros(7)
    goal[0] = spec.q_max[0] - 1e-4
    plan = plan_joint_move(robot, np.zeros(7), goal, 0.05)
    assert plan.speed_factor == 0.05 and plan.psi is None
    assert plan.goal[0] == pytest.approx(spec.q_max[0] - math.radians(1.0))
    with pytest.raises(ArgumentError, match=r"speed_factor = 1\.5 is out of range"):
        plan_joint_move(robot, np.zeros(7), goal, 1.5)
    with pytest.raises(ValueError, match=r"q_goal\[0\] = .* is outside joint 1's limits"):
        plan_joint_move(robot, np.zeros(7), spec.q_max + 0.1, 0.5)


def test_cartesian_plan_slows_the_line_so_the_joints_keep_their_velocity_limits():
    robot = RobotModel(load_spec("xMate7"))
    spec = robot.spec
    q0 = 0.3 * spec.q_min
    start = robot.fk(q0)
    goal = start.copy()
    goal[:3, 3] += (0.0, 0.3, -0.2)

    def joint_speed(speed, every):  # peak |dq| / dq_max over the line, solved by IK
        gen = CartesianMotionGenerator(spec, speed, goal)
        gen.start(start)
        qs, done = [q0], False
        while not done:
            pose, done = gen.step(every)
            qs.append(robot.ik(pose, qs[-1]))
        return float((np.abs(np.diff(qs, axis=0)) / (every * H) / spec.dq_max).max())

    assert joint_speed(1.0, 5) > 1.0  # a straight line at the Cartesian limits is too fast
    plan = plan_cartesian_move(robot, q0, goal, 1.0, None)
    assert plan.speed_factor < 1.0 and np.array_equal(plan.goal, goal)
    assert joint_speed(plan.speed_factor, 50) <= planning.JOINT_SPEED_SHARE
    gen = CartesianMotionGenerator(spec, plan.speed_factor, goal)
    gen.start(start)
    assert plan.duration == gen.duration


def test_cartesian_plan_refuses_what_it_cannot_reach_naming_the_field():
    robot = RobotModel(load_spec("xMate3"))
    q0 = np.zeros(6)
    far = robot.fk(q0)
    far[:3, 3] = (3.0, 0.0, 0.4)
    with pytest.raises(ArgumentError, match=r"^target is not reachable: .*allowed: a reachable"):
        plan_cartesian_move(robot, q0, far, 0.5, None, "target")
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match=r"pose_goal\[:3, :3\] is not a rotation"):
        plan_cartesian_move(robot, q0, bad, 0.5, None)
    here = plan_cartesian_move(robot, q0, robot.fk(q0), 0.5, None)
    assert here.duration == 0.0 and here.speed_factor == 0.5


def test_a_plan_that_would_need_a_speed_factor_below_the_floor_is_refused():
    assert planning._slower(SpeedFactor(0.5), 2.0, "x") == pytest.approx(0.5 / 2.1)
    with pytest.raises(ValueError, match=r"speed factor of 0\.00095, below 0\.001, to keep x"):
        planning._slower(SpeedFactor(0.002), 2.0, "x")
