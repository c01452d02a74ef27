"""joint_trajectory: a joint trajectory interpolated in the real-time loop at 1 kHz.

The FollowJointTrajectory action (rci_driver/node/trajectory.py) builds a `Spline` from the goal's
points — per segment quintic where both ends give accelerations, cubic where both give
velocities, linear otherwise (as ros2_control's joint_trajectory_controller) — and hands it over
to a new instance of this plugin as typed data (knot times and polynomial coefficients). Each
cycle evaluates it at t = (message_id - m0) * cycle: time comes from the robot's own cycle count,
so it keeps to time across lost states, and the node can compute the same desired value for
every recorded state (tolerances, feedback). The plugin counts that message_id itself (the
start state's, plus the cycles in each dt), so it does not read the state (reads_state =
False) and the loop runs it a cycle ahead: the answer to a state is then only its send.
Before t = 0 the start knot moves on with its velocity and acceleration; after the last knot
the last position is held. Without a spline (a plain switch_controller, or a goal's first
step) it holds the position measured at its start. The output goes through the loop's shaper
like every joint command.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rci_driver import protocol as wire
from rci_driver.controllers.base import ControllerPlugin, ParameterSpec
from rci_driver.motion import cycles_of
from rci_driver.realtime.loop import OutputKind

ORDER = 6  # coefficients per segment (quintic); lower orders leave the top ones zero


@dataclass
class Spline:
    """Piecewise polynomial q(t) = sum_i c[k, i] (t - t[k])^i on [t[k], t[k+1]]."""

    t: np.ndarray  # (K,) knot times, s, strictly increasing, t[0] = 0
    c: np.ndarray  # (K-1, ORDER, n)
    v0: np.ndarray | None = None  # the start knot's velocity and acceleration (for t < 0)
    a0: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.v0 is None:
            self.v0 = self.c[0, 1].copy()
        if self.a0 is None:
            self.a0 = 2.0 * self.c[0, 2]

    @classmethod
    def through(cls, t, p, v=None, a=None) -> Spline:
        """Through positions p (K, n) at times t; v, a (K, n) with NaN rows where a point gives
        none. A segment is quintic when both ends have accelerations, cubic when both have
        velocities, else linear."""
        t = np.asarray(t, dtype=float)
        p = np.asarray(p, dtype=float)
        k, n = p.shape
        v = np.full((k, n), np.nan) if v is None else np.asarray(v, dtype=float)
        a = np.full((k, n), np.nan) if a is None else np.asarray(a, dtype=float)
        c = np.zeros((k - 1, ORDER, n))
        for i in range(k - 1):
            T = t[i + 1] - t[i]
            p0, p1 = p[i], p[i + 1]
            c[i, 0] = p0
            if not (np.isnan(v[i]).any() or np.isnan(v[i + 1]).any()):
                v0, v1 = v[i], v[i + 1]
                c[i, 1] = v0
                if not (np.isnan(a[i]).any() or np.isnan(a[i + 1]).any()):
                    a0, a1 = a[i], a[i + 1]
                    d = p1 - p0
                    c[i, 2] = a0 / 2.0
                    c[i, 3] = (20 * d - (8 * v1 + 12 * v0) * T - (3 * a0 - a1) * T**2) / (2 * T**3)
                    c[i, 4] = (-30 * d + (14 * v1 + 16 * v0) * T + (3 * a0 - 2 * a1) * T**2) / (
                        2 * T**4)
                    c[i, 5] = (12 * d - 6 * (v1 + v0) * T - (a0 - a1) * T**2) / (2 * T**5)
                else:
                    c[i, 2] = (3 * (p1 - p0) - (2 * v0 + v1) * T) / T**2
                    c[i, 3] = (2 * (p0 - p1) + (v0 + v1) * T) / T**3
            else:
                c[i, 1] = (p1 - p0) / T
        v0 = np.where(np.isnan(v[0]), c[0, 1], v[0])
        a0 = np.where(np.isnan(a[0]), 2.0 * c[0, 2], a[0])
        return cls(t, c, v0, a0)

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def end(self) -> np.ndarray:
        T = self.t[-1] - self.t[-2]
        return self.c[-1].T @ (T ** np.arange(ORDER))

    def sample(self, times) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, dq, ddq), each (len(times), n), at the given times (node side, vectorised)."""
        tq = np.atleast_1d(np.asarray(times, dtype=float))
        k = np.clip(np.searchsorted(self.t, tq, side="right") - 1, 0, len(self.c) - 1)
        s = tq - self.t[k]
        last = self.t[-1] - self.t[-2]
        after, before = tq >= self.t[-1], tq < 0.0
        s = np.where(after, last, np.where(before, 0.0, s))
        c = self.c[k]  # (N, ORDER, n)
        pw = s[:, None] ** np.arange(ORDER)[None, :]  # (N, ORDER)
        i = np.arange(ORDER)
        q = np.einsum("ko,kon->kn", pw, c)
        dpw = np.zeros_like(pw)
        dpw[:, 1:] = pw[:, :-1] * i[1:]
        dq = np.einsum("ko,kon->kn", dpw, c)
        ddpw = np.zeros_like(pw)
        ddpw[:, 2:] = pw[:, :-2] * (i[2:] * (i[2:] - 1))
        ddq = np.einsum("ko,kon->kn", ddpw, c)
        if before.any():  # the start knot's own motion (Taylor, 2nd order), as the plugin
            tb = tq[before, None]
            q[before] = c[before, 0] + (self.v0 + 0.5 * self.a0 * tb) * tb
            dq[before] = self.v0 + self.a0 * tb
            ddq[before] = self.a0
        dq[after] = 0.0
        ddq[after] = 0.0
        return q, dq, ddq

    def as_params(self, m0: int) -> dict:
        """What the plugin needs (picklable), `m0` the message_id of t = 0."""
        return {"spline_t": self.t.copy(), "spline_c": self.c.copy(), "spline_m0": int(m0),
                "spline_v0": self.v0.copy(), "spline_a0": self.a0.copy()}


class JointTrajectory(ControllerPlugin):
    name = "joint_trajectory"
    description = ("a joint trajectory interpolated at 1 kHz (FollowJointTrajectory goals at "
                   "joint_trajectory_controller/follow_joint_trajectory); holds when idle")
    controller_mode = wire.ControllerMode.JOINT_POSITION
    motion_mode = wire.StartMotionMode.JOINT_POSITION
    kind = OutputKind.JOINT
    reads_state = False  # the spline in the robot's cycles, counted from dt: run a cycle ahead
    parameters = {
        "start_tolerance": ParameterSpec(float, 0.05, 1e-4, 1.0, "largest distance of a "
                                         "trajectory's point at time 0 from the measured "
                                         "position", unit="rad"),
        "path_tolerance": ParameterSpec(float, 0.0, 0.0, 10.0, "default position tolerance "
                                        "along the path (0: not checked)", unit="rad"),
        "goal_tolerance": ParameterSpec(float, 0.002, 0.0, 10.0, "default position tolerance "
                                        "at the end (0: not checked)", unit="rad"),
        "stopped_velocity_tolerance": ParameterSpec(float, 0.01, 0.0, 10.0, "default velocity "
                                                    "tolerance at the end", unit="rad/s"),
        "goal_time": ParameterSpec(float, 0.5, 0.0, 60.0, "default time after the end by "
                                   "which the goal tolerance must be met", unit="s"),
    }

    def __init__(self, spec, params, setpoint) -> None:
        super().__init__(spec, params, setpoint)
        t = params.get("spline_t")
        self._t = None if t is None else [float(x) for x in t]
        self._c = None if t is None else np.ascontiguousarray(params["spline_c"], dtype=float)
        self._m0 = int(params.get("spline_m0", 0))
        self._cycle = spec.cycle_time
        self._k = 0
        self._mid = 0  # the message_id of the state the last output answered (or start's)
        self._q = np.zeros(spec.n)
        self._end = None if t is None else Spline(np.asarray(self._t), self._c).end()
        n = spec.n
        self._v0 = np.zeros(n) if t is None else np.asarray(params["spline_v0"], dtype=float)
        self._a0 = np.zeros(n) if t is None else np.asarray(params["spline_a0"], dtype=float)

    def start(self, state) -> None:
        self._q[:] = state.q
        self._k = 0
        self._mid = int(state.message_id)

    def update(self, state, dt):
        self._mid += cycles_of(dt, self._cycle)  # dt: since the state the last output answered
        if self._c is None:
            return self._q
        t = (self._mid - self._m0) * self._cycle
        knots = self._t
        if t >= knots[-1]:
            return self._end
        c, q = self._c, self._q
        if t < 0.0:  # before the start: the start knot's own motion (Taylor, 2nd order)
            np.multiply(self._a0, 0.5 * t, out=q)
            np.add(q, self._v0, out=q)
            np.multiply(q, t, out=q)
            np.add(q, c[0, 0], out=q)
            return q
        k = self._k
        while t >= knots[k + 1]:
            k += 1
        self._k = k
        s = t - knots[k]
        ck = c[k]
        q[:] = ck[ORDER - 1]
        for i in range(ORDER - 2, -1, -1):  # Horner, in place
            np.multiply(q, s, out=q)
            np.add(q, ck[i], out=q)
        return q
