"""FollowJointTrajectory at `<ns>/joint_trajectory_controller/follow_joint_trajectory`, as
ros2_control's joint_trajectory_controller offers it to MoveIt.

A goal is checked first (trajectory_goal.py; refusals: INVALID_JOINTS / INVALID_GOAL /
OLD_HEADER_TIMESTAMP). Then, under the controller manager's lock, the joint_trajectory plugin is
made the running controller by switch_controller's rules (handed over from a plugin with the same
StartMove modes, else the running one brought to rest, StopMove, StartMove) and holds; the goal's
spline, starting from the desired state of the trajectory it replaces (or the measured position),
is handed over to a new instance of it. The real-time child interpolates it at 1 kHz on the
robot's cycle count. This thread reads every recorded cycle from the loop's ring and compares it
with the same spline: path tolerances (PATH_TOLERANCE_VIOLATED: the arm is brought to rest), the
goal tolerance within goal_time_tolerance after the end (GOAL_TOLERANCE_VIOLATED: it holds the
last point), feedback at 20 Hz. Cancel brings the arm to rest; a new goal replaces the running
one without stopping (the old one ends ABORTED, INVALID_GOAL, "replaced by a newer goal"). After
a goal the plugin keeps holding the last point; the manager records it without its spline, so a
recovery or a restore never replays an old trajectory.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np
from control_msgs.action import FollowJointTrajectory
from rclpy.action import ActionServer, CancelResponse, GoalResponse

from rci_driver.controllers.joint_trajectory import JointTrajectory, Spline
from rci_driver.errors import RciError
from rci_driver.node.threads import offload
from rci_driver.node.trajectory_goal import (
    INVALID_GOAL,
    OLD_HEADER_TIMESTAMP,
    Goal,
    GoalRefused,
    check_goal,
    check_path,
    plan,
)

ACTION = "joint_trajectory_controller/follow_joint_trajectory"
NAME = JointTrajectory.name
SUCCESSFUL, PATH_TOLERANCE_VIOLATED, GOAL_TOLERANCE_VIOLATED = 0, -4, -5
# cycles from the state a spline is planned from to its t = 0: the hand-over reaches the loop
# before (a later one would switch between two diverging paths)
LEAD = 20
POLL = 0.01  # s between reads of the loop's ring
FEEDBACK_PERIOD = 0.05


@dataclass
class Active:
    """The spline running in the real-time child, and who runs it."""

    spline: Spline
    m0: int
    run_id: float
    goal: Goal
    cycle: float
    preempted: bool = False
    done: threading.Event = field(default_factory=threading.Event)

    def t_of(self, mid) -> np.ndarray:
        return (np.asarray(mid, dtype=float) - self.m0) * self.cycle


class TrajectoryServer:
    def __init__(self, driver, executor) -> None:
        self.d = driver
        self.executor = executor
        self._lock = threading.Lock()  # one goal at a time enters or leaves the loop
        self.active: Active | None = None
        self.cycle = driver.spec.cycle_time
        self.slots = driver.rtp.packing.slots
        self.server = ActionServer(
            driver.node, FollowJointTrajectory, ACTION,
            driver.bag.action(ACTION, self._execute),
            goal_callback=lambda g: GoalResponse.ACCEPT,
            cancel_callback=lambda g: CancelResponse.ACCEPT)

    async def _execute(self, gh):
        try:
            status, result = await offload(self.executor, self._guarded, gh)
        except Exception as e:  # noqa: BLE001 - a bug must still end the goal with a reason
            status, result = "aborted", _result(INVALID_GOAL, f"internal error: {e}")
        if status == "succeeded":
            gh.succeed()
        elif status == "canceled" and gh.is_cancel_requested:
            gh.canceled()
        else:
            gh.abort()
        return result

    def _guarded(self, gh):
        try:
            return self._follow(gh)
        except GoalRefused as e:
            return "aborted", _result(e.code, str(e))
        except (RciError, ValueError) as e:
            return "aborted", _result(INVALID_GOAL, str(e))

    # -- the goal -------------------------------------------------------------------------------
    def _defaults(self) -> dict:
        m = self.d.manager
        return m.params_for(NAME, self.d.controller_values(NAME))

    def _follow(self, gh):
        d, m = self.d, self.d.manager
        req = gh.request
        defaults = self._defaults()
        state = d.state()
        if state is None:
            raise GoalRefused(INVALID_GOAL, "not connected (no RobotState from the controller)")
        goal = check_goal(req, d.spec, tuple(d.joint_names), state.q.copy(), defaults,
                          d.robot.joint_limits)
        delay = self._delay(req.trajectory.header.stamp, goal)
        zero = np.zeros(d.spec.n)
        joints = tuple(d.joint_names)
        check_path(plan(goal, state.q.copy(), zero, zero), goal, d.spec, joints,
                   d.robot.joint_limits)  # before anything moves
        with m.lock, self._lock:
            if m.move_active:
                raise GoalRefused(INVALID_GOAL, f"a {m.current} action goal is running; cancel "
                                  "it first")
            m.check_can_move("follow_joint_trajectory")
            m.user_stopped = False
            prev = self.active if self._running(self.active) else None
            if not (m.running and m.current == NAME):
                m._transition(NAME, defaults)  # switch_controller's rules; it holds
            state = d.state()
            mid = int(state.message_id) + LEAD + int(round(delay / self.cycle))
            if prev is not None:  # from where the running trajectory will be: no jump
                q0, v0, a0 = (x[0] for x in prev.spline.sample(prev.t_of([mid])))
                spline = plan(goal, q0, v0, a0)  # checked above from the measured state
            else:
                spline = plan(goal, state.q.copy(), zero, zero)
            tail = d.rtp.ring.head
            t0 = m.terminal_count()
            if prev is not None:
                prev.preempted = True  # before the hand-over: its monitor sees why
            try:
                m._transition(NAME, {**defaults, **spline.as_params(mid)})
            except BaseException:
                if prev is not None:
                    prev.preempted = False  # it goes on
                raise
            m.set_running(NAME, defaults)  # a restore or recovery holds; it never replays
            active = Active(spline, mid, m.run_id, goal, self.cycle)
            self.active = active
        try:
            return self._monitor(gh, active, tail, t0)
        finally:
            active.done.set()

    def _delay(self, stamp, goal: Goal) -> float:
        """s from now until header.stamp (0 = now); OLD_HEADER_TIMESTAMP when it all passed."""
        if stamp.sec == 0 and stamp.nanosec == 0:
            return 0.0
        now = self.d.node.get_clock().now().nanoseconds * 1e-9
        start = stamp.sec + stamp.nanosec * 1e-9
        if start + goal.times[-1] < now:
            raise GoalRefused(OLD_HEADER_TIMESTAMP, f"trajectory.header.stamp = {start:.3f} s "
                              f"plus its last time_from_start {goal.times[-1]:g} s is before "
                              f"now ({now:.3f} s)")
        return max(0.0, start - now)

    def _running(self, active: Active | None) -> bool:
        m = self.d.manager
        return (active is not None and m.running and m.current == NAME
                and m.run_id == active.run_id)

    # -- monitoring -----------------------------------------------------------------------------
    def _monitor(self, gh, a: Active, tail: int, t0: int):
        d, m = self.d, self.d.manager
        tol, names = a.goal.tolerances, d.joint_names
        end = a.spline.duration
        next_feedback = 0.0
        last = None
        while True:
            ev = m.wait_terminal(t0, POLL)
            if a.preempted:
                return "aborted", _result(INVALID_GOAL, "replaced by a newer goal")
            if ev is not None:
                how = f"{ev.controller} {ev.outcome}: {ev.text or 'ended'}"
                if m.user_stopped:
                    how = f"stopped by stop_move ({how})"
                return "aborted", _result(PATH_TOLERANCE_VIOLATED, how)
            if m.run_id != a.run_id or m.current != NAME:
                return "aborted", _result(PATH_TOLERANCE_VIOLATED, f"{m.current} took over "
                                          "the arm (switch_controller or an action)")
            if gh.is_cancel_requested:
                self._stop(a)
                return "canceled", _result(SUCCESSFUL, "canceled: brought to rest")
            recs, tail, _lost = d.rtp.read_log(tail)
            if not len(recs):
                continue
            st = recs["state"]
            t = a.t_of(st["message_id"])
            keep = t >= 0.0
            if not keep.any():
                continue
            t, st = t[keep], st[keep]
            q = st["q"][:, self.slots]
            dq = st["dq_m"][:, self.slots]
            qd, vd, ad = a.spline.sample(t)
            last = (t[-1], qd[-1], vd[-1], ad[-1], q[-1], dq[-1])
            on_path = t <= end
            bad = _violation(t[on_path], q[on_path] - qd[on_path], dq[on_path] - vd[on_path],
                             tol.path_position, tol.path_velocity, names)
            if bad:
                self._stop(a)
                return "aborted", _result(PATH_TOLERANCE_VIOLATED,
                                          f"path tolerance violated: {bad}; brought to rest")
            after = ~on_path
            if after.any():
                e_p = q[after] - qd[after]
                e_v = dq[after]
                ok = _within(e_p, tol.goal_position) & _within(e_v, tol.goal_velocity)
                if ok.any():
                    self._feedback(gh, last)
                    return "succeeded", _result(SUCCESSFUL, "")
                if t[-1] > end + tol.goal_time:
                    bad = _violation(t[-1:], e_p[-1:], e_v[-1:], tol.goal_position,
                                     tol.goal_velocity, names)
                    return "aborted", _result(GOAL_TOLERANCE_VIOLATED, (
                        f"goal tolerance violated {tol.goal_time:g} s after the end "
                        f"(goal_time_tolerance): {bad}; holding the last point"))
            now = time.monotonic()
            if now >= next_feedback:
                next_feedback = now + FEEDBACK_PERIOD
                self._feedback(gh, last)

    def _stop(self, a: Active) -> None:
        """Bring the arm to rest, unless a newer goal already runs."""
        with self.d.manager.lock, self._lock:
            if self.active is a and self._running(a):
                try:
                    self.d.manager.stop(user=False)
                except RciError as e:
                    self.d.log.error(f"follow_joint_trajectory: stopping: {e}")

    def _feedback(self, gh, last) -> None:
        if last is None or not gh.is_active:
            return
        t, qd, vd, ad, q, dq = last
        fb = FollowJointTrajectory.Feedback()
        fb.header.stamp = self.d.node.get_clock().now().to_msg()
        fb.joint_names = list(self.d.joint_names)
        secs = max(0.0, float(t))
        for p in (fb.desired, fb.actual, fb.error):
            p.time_from_start.sec = int(secs)
            p.time_from_start.nanosec = int((secs % 1.0) * 1e9)
        fb.desired.positions, fb.desired.velocities = qd.tolist(), vd.tolist()
        fb.desired.accelerations = ad.tolist()
        fb.actual.positions, fb.actual.velocities = q.tolist(), dq.tolist()
        fb.error.positions, fb.error.velocities = (qd - q).tolist(), (vd - dq).tolist()
        gh.publish_feedback(fb)


def _within(err: np.ndarray, tol: np.ndarray) -> np.ndarray:
    """Rows where every checked joint (tol not NaN) is within its tolerance."""
    checked = ~np.isnan(tol)
    return (np.abs(err[:, checked]) <= tol[checked]).all(axis=1)


def _violation(t, e_p, e_v, tol_p, tol_v, names) -> str:
    """'' or the first violation in words: joint, which, error, tolerance, time."""
    for err, tol, what, unit in ((e_p, tol_p, "position", "rad"),
                                 (e_v, tol_v, "velocity", "rad/s")):
        checked = ~np.isnan(tol)
        if not checked.any() or not len(err):
            continue
        over = np.abs(err) > np.where(checked, tol, np.inf)
        if over.any():
            i, j = np.argwhere(over)[0]
            return (f"{names[j]} {what} error {abs(err[i, j]):.4g} {unit} > tolerance "
                    f"{tol[j]:.4g} {unit} at t = {t[i]:.3f} s")
    return ""


def _result(code: int, text: str):
    r = FollowJointTrajectory.Result()
    r.error_code = code
    r.error_string = text
    return r
