"""FollowJointTrajectory against the simulator: a 10-point trajectory followed within 2 mrad,
every error code (tolerances violated by an external wrench from the simulator's fault
interface), a subset of joints in another order, cancel, preemption; and the spline itself.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import poll_until
from node_harness import rig_fixture, wait_future

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("control_msgs")

from action_msgs.msg import GoalStatus  # noqa: E402
from builtin_interfaces.msg import Duration  # noqa: E402
from control_msgs.action import FollowJointTrajectory as FJT  # noqa: E402
from control_msgs.msg import JointTolerance  # noqa: E402
from node_calls import reset  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectoryPoint  # noqa: E402

from rci_driver.controllers.joint_trajectory import JointTrajectory, Spline  # noqa: E402
from rci_driver.spec import load_spec  # noqa: E402
from rci_msgs import srv as S  # noqa: E402

ACTION = "/joint_trajectory_controller/follow_joint_trajectory"
NAMES = [f"joint{i + 1}" for i in range(7)]
PARAMS = {"realtime.priority": 70, "diagnostics_rate": 5.0, "joint_states_rate": 500.0}
R = FJT.Result
PATH_BOUND = 5e-3  # rad, per cycle (see the 10-point test)


rig = rig_fixture(params=PARAMS, loss_threshold=200)


@pytest.fixture(autouse=True)
def fresh(rig):
    reset(rig)
    rig.sim.control.clear_external_force()
    yield
    rig.sim.control.clear_external_force()


def q_now(rig) -> np.ndarray:
    return np.array(rig.sim.control.status()["q"])


def duration(t: float) -> Duration:
    return Duration(sec=int(t), nanosec=int(round((t % 1.0) * 1e9)) % 1000000000)


def point(t, positions, velocities=(), accelerations=()) -> JointTrajectoryPoint:
    return JointTrajectoryPoint(positions=[float(x) for x in positions],
                                velocities=[float(x) for x in velocities],
                                accelerations=[float(x) for x in accelerations],
                                time_from_start=duration(t))


def goal(names, points, **kw) -> FJT.Goal:
    g = FJT.Goal(**kw)
    g.trajectory.joint_names = list(names)
    g.trajectory.points = points
    return g


def send(rig, g: FJT.Goal):
    client = rig.action_client(FJT, ACTION)
    assert client.wait_for_server(10.0)
    feedback: list = []
    handle = wait_future(client.send_goal_async(
        g, feedback_callback=lambda m: feedback.append(m.feedback)), 10.0, "goal")
    assert handle.accepted
    return handle, feedback


def result(handle, timeout: float = 30.0):
    res = wait_future(handle.get_result_async(), timeout, "result")
    return res.status, res.result


def run(rig, g: FJT.Goal, timeout: float = 30.0):
    handle, feedback = send(rig, g)
    st, res = result(handle, timeout)
    return st, res, feedback


def smooth(q0: np.ndarray, amplitude: np.ndarray, T: float):
    """f(t) = q0 + A (1 - cos(pi t / T)) / 2 and its two derivatives: rest to rest in T."""
    w = math.pi / T

    def f(t):
        t = np.asarray(t, dtype=float)[..., None]
        return (q0 + amplitude * (1 - np.cos(w * t)) / 2, amplitude * w / 2 * np.sin(w * t),
                amplitude * w * w / 2 * np.cos(w * t))
    return f


def one_joint(rig, j: int, delta: float, T: float, points: int = 4):
    """A rest-to-rest move of joint j by delta in T s (others held), positions and velocities."""
    q0 = q_now(rig)
    amp = np.zeros(7)
    amp[j] = delta
    f = smooth(q0, amp, T)
    ts = np.linspace(T / points, T, points)
    q, v, _ = f(ts)
    return [point(t, q[k], v[k]) for k, t in enumerate(ts)], q0, f


def moved(rig, j: int, q0: np.ndarray, by: float, timeout: float = 10.0) -> None:
    """Wait until joint j is `by` rad away from q0 (how far into the motion, not a sleep)."""
    poll_until(lambda: abs(q_now(rig)[j] - q0[j]) >= by, timeout,
               f"joint {j + 1} to move {by} rad")


def no_tcp_commands(rig):
    return rig.sim.control.status()["counters"]["commands_executed"]


# ---------------------------------------------------------------------------------------------
# the spline, without the node


def test_spline_meets_its_points_and_the_plugin_evaluates_it_the_same():
    rng = np.random.default_rng(3)
    t = np.array([0.0, 0.3, 0.7, 1.2, 1.5])
    p = rng.uniform(-1, 1, (5, 3))
    v = rng.uniform(-1, 1, (5, 3))
    a = rng.uniform(-1, 1, (5, 3))
    v[3], a[2:4] = np.nan, np.nan  # segments: quintic, cubic, linear, linear
    s = Spline.through(t, p, v, a)
    q, dq, ddq = s.sample(t[:-1])
    np.testing.assert_allclose(q, p[:-1], atol=1e-12)
    np.testing.assert_allclose(s.sample(t[1:] - 1e-9)[0], p[1:], atol=1e-7)
    np.testing.assert_allclose(dq[:2], v[:2], atol=1e-9)  # quintic and cubic starts
    np.testing.assert_allclose(ddq[0], a[0], atol=1e-9)
    np.testing.assert_allclose(s.sample(0.3 - 1e-7)[1][0], v[1], atol=1e-5)  # C1 at a knot
    np.testing.assert_allclose(s.sample(0.3 - 1e-9)[2][0], a[1], atol=1e-5)  # C2 (quintic)
    np.testing.assert_allclose(s.sample(2.0)[0][0], p[-1], atol=1e-12)  # held after the end
    np.testing.assert_allclose(s.sample(-0.01)[0][0], p[0] - v[0] * 0.01 + a[0] * 5e-5,
                               atol=1e-12)  # before t = 0: the start knot's own motion

    spec = load_spec("xMate3")  # 6 joints
    n = spec.n
    assert n == 6
    p6 = rng.uniform(-1, 1, (5, n))
    s6 = Spline.through(t, p6, np.zeros((5, n)), np.zeros((5, n)))
    plugin = JointTrajectory(spec, {**s6.as_params(1000)}, None)

    class State:
        message_id = 983
        q = p6[0]
    plugin.start(State)
    # The loop's calls: each dt the time since the state the last output answered (7 cycles
    # here), the state given the last one received (running ahead). The plugin counts its
    # message_id from start's and dt, never from the state it is given.
    State.message_id = -1
    assert plugin.reads_state is False
    for mid in range(990, 2600, 7):
        out = plugin.update(State, 7e-3)
        np.testing.assert_allclose(out, s6.sample((mid - 1000) * 1e-3)[0][0], atol=1e-12)


# ---------------------------------------------------------------------------------------------
# following


def test_ten_point_trajectory_is_followed_within_2_mrad(rig):
    q0 = q_now(rig)
    T = 4.0
    amp = np.array([0.1, -0.08, 0.1, 0.08, -0.1, 0.08, 0.1])
    f = smooth(q0, amp, T)
    ts = np.linspace(T / 10, T, 10)
    q, v, a = f(ts)
    g = goal(NAMES, [point(t, q[k], v[k], a[k]) for k, t in enumerate(ts)])
    # every cycle, node-side: a functional bound; a command lost to a host stall shows as lag,
    # so the strict 2 mrad per cycle is measured in bench/bench_trajectory.py
    g.path_tolerance = [JointTolerance(name=n, position=PATH_BOUND) for n in NAMES]
    g.goal_tolerance = [JointTolerance(name=n, position=1e-3) for n in NAMES]
    states = rig.record(JointState, "joint_states")
    st, res, fb = run(rig, g)
    assert st == GoalStatus.STATUS_SUCCEEDED and res.error_code == R.SUCCESSFUL, res.error_string
    assert len(fb) > 40
    for m in fb:
        t = m.desired.time_from_start.sec + m.desired.time_from_start.nanosec * 1e-9
        want = f(min(t, T))[0]
        # as written: the quintics through the points (the first from rest) stay this close to f
        np.testing.assert_allclose(m.desired.positions, want, atol=3e-4)
        np.testing.assert_allclose(m.actual.positions, want, atol=PATH_BOUND)
        np.testing.assert_allclose(m.error.positions, np.subtract(m.desired.positions,
                                                                  m.actual.positions), atol=1e-12)
    errors = np.array([np.abs(m.error.positions).max() for m in fb])
    assert np.median(errors) < 1e-3 and np.percentile(errors, 90) < 2e-3, errors
    np.testing.assert_allclose(q_now(rig), q[-1], atol=1e-3)
    # every waypoint is passed: its distance to the measured path (joint_states, an independent
    # reader of the arm, as line segments between its samples: the publisher may skip states)
    js = np.array([m.position for m in list(states.messages)])
    a, b = js[:-1], js[1:]
    for k in range(10):
        d = b - a
        u = np.clip(np.einsum("ij,ij->i", q[k] - a, d) / np.maximum(
            np.einsum("ij,ij->i", d, d), 1e-30), 0.0, 1.0)
        nearest = a + u[:, None] * d
        assert np.abs(nearest - q[k]).max(axis=1).min() < 2e-3, k
    cs = rig.sim.control.status()
    assert cs["moving"] and not cs["errors"]  # it holds the last point


def test_a_subset_in_another_order_keeps_the_other_joints(rig):
    q0 = q_now(rig)
    names = ["joint4", "joint2"]
    target = q0[[3, 1]] + [0.1, -0.08]
    st, res, _ = run(rig, goal(names, [point(1.0, target, [0.0, 0.0])]))
    assert st == GoalStatus.STATUS_SUCCEEDED, res.error_string
    q = q_now(rig)
    np.testing.assert_allclose(q[[3, 1]], target, atol=2e-3)
    others = [0, 2, 4, 5, 6]
    np.testing.assert_allclose(q[others], q0[others], atol=1e-3)


# ---------------------------------------------------------------------------------------------
# refused goals: nothing moves, nothing is sent


def _refusals(q0, spec):
    up = q0.copy()
    up[1] = spec.q_max[1] + 0.01
    fast = q0.copy()
    fast[2] += 1.5
    return [
        (goal(["joint1", "jointX"], [point(1.0, q0[:2])]), R.INVALID_JOINTS,
         "joint_names[1] = 'jointX' is not a joint of this arm"),
        (goal(["joint1", "joint1"], [point(1.0, q0[:2])]), R.INVALID_JOINTS, "is repeated"),
        (goal([], [point(1.0, [])]), R.INVALID_JOINTS, "joint_names is empty"),
        (goal(NAMES, [point(1.0, q0), point(1.0, q0)]), R.INVALID_GOAL,
         "points[1].time_from_start = 1 s is not strictly increasing"),
        (goal(NAMES, [point(1.0, q0[:6])]), R.INVALID_GOAL, "points[0].positions has 6 values"),
        (goal(NAMES, [point(1.0, up)]), R.INVALID_GOAL,
         "points[0].positions of joint2 = "),
        (goal(NAMES, [point(1.0, q0, [0, 0, 9.0, 0, 0, 0, 0])]), R.INVALID_GOAL,
         "points[0].velocities of joint3 = 9 rad/s is over the limit"),
        (goal(NAMES, [point(0.5, fast)]), R.INVALID_GOAL,
         "interpolated velocity of joint3 between the start and points[0]"),
        (goal(NAMES, [point(0.0, q0 + np.eye(7)[0] * 0.2), point(1.0, q0)]), R.INVALID_GOAL,
         "points[0] (time 0) of joint1"),
        (goal(NAMES, [point(1.0, [math.nan] * 7)]), R.INVALID_GOAL,
         "points[0].positions[0] = nan is not finite"),
    ]


def test_refused_goals_name_the_joint_the_point_and_the_limit(rig):
    q0 = q_now(rig)
    executed = no_tcp_commands(rig)
    spec = load_spec("xMatePro7")
    for g, code, words in _refusals(q0, spec):
        st, res, _ = run(rig, g)
        assert st == GoalStatus.STATUS_ABORTED, words
        assert res.error_code == code and words in res.error_string, (words, res.error_string)
        if "positions of joint2" in words:
            assert "outside the soft limits; allowed:" in res.error_string
    assert no_tcp_commands(rig) == executed  # refused before anything was sent
    np.testing.assert_allclose(q_now(rig), q0, atol=1e-4)


def test_old_header_timestamp(rig):
    g = goal(NAMES, [point(0.5, q_now(rig))])
    now = rig.client.get_clock().now().nanoseconds * 1e-9
    g.trajectory.header.stamp.sec = int(now) - 10
    st, res, _ = run(rig, g)
    assert st == GoalStatus.STATUS_ABORTED
    assert res.error_code == R.OLD_HEADER_TIMESTAMP and "is before now" in res.error_string


# ---------------------------------------------------------------------------------------------
# tolerances, with an external wrench from the simulator's fault interface

WRIST = [0.0, 0.0, 0.0, 0.0, 0.0, 1.0]  # Nm about z at the TCP: deflects the wrist joint


def test_path_tolerance_violated_by_an_external_wrench(rig):
    points, q0, _ = one_joint(rig, 0, 0.3, 3.0)
    g = goal(NAMES, points)
    g.path_tolerance = [JointTolerance(name="joint7", position=2e-3)]
    handle, _ = send(rig, g)
    moved(rig, 0, q0, 0.03)  # the push comes in the motion
    rig.sim.control.set_external_force(WRIST)
    st, res = result(handle)
    assert st == GoalStatus.STATUS_ABORTED
    assert res.error_code == R.PATH_TOLERANCE_VIOLATED, res.error_string
    assert "joint7 position error" in res.error_string and "> tolerance 0.002 rad" in \
        res.error_string
    rig.sim.control.clear_external_force()
    cs = rig.sim.control.status()
    assert not cs["errors"]
    assert abs(cs["q"][0] - q0[0]) < 0.25  # brought to rest before the end


def test_goal_tolerance_violated_within_goal_time_tolerance(rig):
    rig.sim.control.set_external_force(WRIST)
    points, _, _ = one_joint(rig, 0, 0.05, 0.5, points=2)
    g = goal(NAMES, points, goal_time_tolerance=duration(0.3))
    g.goal_tolerance = [JointTolerance(name="joint7", position=1e-3)]
    st, res, _ = run(rig, g)
    assert st == GoalStatus.STATUS_ABORTED
    assert res.error_code == R.GOAL_TOLERANCE_VIOLATED, res.error_string
    assert "0.3 s after the end" in res.error_string and "joint7 position error" in \
        res.error_string
    # erased (-1): the same goal succeeds
    rig.sim.control.clear_external_force()
    points, _, _ = one_joint(rig, 0, -0.05, 0.5, points=2)
    g = goal(NAMES, points, goal_time_tolerance=duration(0.3))
    rig.sim.control.set_external_force(WRIST)
    g.goal_tolerance = [JointTolerance(name="joint7", position=-1.0)]
    st, res, _ = run(rig, g)
    assert st == GoalStatus.STATUS_SUCCEEDED, res.error_string


# ---------------------------------------------------------------------------------------------
# cancel and preemption


def test_cancel_brings_the_arm_to_rest(rig):
    points, q0, _ = one_joint(rig, 0, 0.4, 4.0)
    handle, _ = send(rig, goal(NAMES, points))
    moved(rig, 0, q0, 0.05)  # the cancel comes in the motion
    wait_future(handle.cancel_goal_async(), 10.0, "cancel")
    st, res = result(handle)
    assert st == GoalStatus.STATUS_CANCELED, res.error_string
    assert "brought to rest" in res.error_string
    cs = rig.sim.control.status()
    assert not cs["moving"] and not cs["errors"]
    assert np.abs(cs["dq"]).max() < 1e-2
    assert 0.01 < cs["q"][0] - q0[0] < 0.35


def test_a_new_goal_replaces_the_running_one_smoothly(rig):
    spec = load_spec("xMatePro7")
    points, q0, _ = one_joint(rig, 0, 0.3, 3.0)
    states = rig.record(JointState, "joint_states")
    first, _ = send(rig, goal(NAMES, points))
    moved(rig, 0, q0, 0.06)  # mid-motion, at speed
    back = q_now(rig)
    back[0] = q0[0] - 0.05
    second, _ = send(rig, goal(["joint1"], [point(2.0, back[:1], [0.0])]))
    st1, res1 = result(first)
    st2, res2 = result(second)
    assert st1 == GoalStatus.STATUS_ABORTED and res1.error_code == R.INVALID_GOAL
    assert "replaced by a newer goal" in res1.error_string
    assert st2 == GoalStatus.STATUS_SUCCEEDED, res2.error_string
    assert abs(q_now(rig)[0] - back[0]) < 2e-3
    cs = rig.sim.control.status()
    # the simulator checks every command's acceleration and jerk against the robot's limits
    # (config/robots)
    assert not cs["errors"], cs["last_error"]
    # no jump at the switch: the measured joint 1 velocity (joint_states, 500 Hz) changes by
    # less between two messages than the acceleration limit allows in 10 ms
    msgs = list(states.messages)
    v = np.array([m.velocity[0] for m in msgs])
    assert v.max() > 0.1 and v.min() < -0.02  # it went out and came back
    assert np.abs(np.diff(v)).max() < spec.ddq_max[0] * 0.01, np.abs(np.diff(v)).max()


def test_controller_state_names_the_trajectory_plugin(rig):
    points, _, _ = one_joint(rig, 0, 0.02, 0.3, points=1)
    st, res, _ = run(rig, goal(NAMES, points))
    assert st == GoalStatus.STATUS_SUCCEEDED, res.error_string
    r = rig.call(S.ListControllers, "list_controllers")
    assert r.active == "joint_trajectory", r
