"""The controller's checks of every received command and of the measured motion: the joint
position, velocity, acceleration and jerk limits, torque and torque rate, the TCP velocity,
acceleration and jerk limits, the Cartesian limit box and the elbow angle range (the model's
values in rci_driver.spec).

Each check returns None or a Violation (error bit + a sentence naming joint, value and limit);
the sentence is only built when something is wrong, so the hot path is a few numpy operations
on preallocated 7-arrays. Derivatives are divided differences between consecutive *executed*
commands over the time between them: (stamp - stamp_prev) * cycle time, where the stamp is the
controller cycle the command ran in (command policy "arrival", sim/inbox.py) or the id of the
state it answers (the earlier "first-per-id" policy). `stamp` defaults to the id.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rci_driver.geometry import pose_defect
from rci_driver.protocol import ERROR_NAMES, ErrorBit
from rci_driver.spec import RobotSpec


@dataclass(frozen=True)
class Violation:
    bit: ErrorBit
    detail: str

    @property
    def name(self) -> str:
        return ERROR_NAMES[self.bit]


def _all(flags: np.ndarray) -> bool:
    """flags.all(), without numpy's Python-level wrapper (a few checks every cycle)."""
    return np.count_nonzero(flags) == flags.size


def _first_over(values: np.ndarray, limit: np.ndarray) -> int:
    """Index of the first |value| over its limit (NaN counts as over), or -1."""
    ok = np.abs(values) <= limit
    if _all(ok):
        return -1
    return int(np.flatnonzero(~ok)[0])


def pose_problem_fast(T: np.ndarray) -> str | None:
    """None for a valid 4x4 rigid transform; else why not (geometry's check: the tolerance of
    every layer, plain floats, cheap enough for every cycle)."""
    defect = pose_defect(T)
    return None if defect is None else defect.summary


class Derivatives:
    """Velocity, acceleration and jerk of a vector command stream, from consecutive samples.

    `count` samples seen so far in this motion; with `from_rest` the history starts at a given
    value with zero velocity and acceleration, so even the first sample is checked."""

    def __init__(self, size: int, cycle: float) -> None:
        self.cycle = cycle
        self.x = np.zeros(size)
        self.vaj = np.zeros((3, size))  # velocity, acceleration, jerk: one array, checked at once
        self.v, self.a, self.j = self.vaj
        self._v = np.zeros(size)
        self._a = np.zeros(size)
        self.dt = self.dt2 = cycle  # the last two intervals
        self.count = 0
        self.last_id: int | None = None

    def reset(self, x0: np.ndarray | None = None) -> None:
        """Forget the history; with x0, continue from x0 at rest one cycle before the next
        sample (strict start)."""
        self.v[:] = 0.0
        self.a[:] = 0.0
        self.j[:] = 0.0
        self.dt = self.dt2 = self.cycle
        self.last_id = None
        self.count = 0
        if x0 is not None:
            self.x[:] = x0
            self.count = 3  # position, velocity and acceleration known (at rest)

    def push(self, x: np.ndarray, stamp: int, delta: np.ndarray | None = None) -> None:
        """Add a sample taken at `stamp` (cycles); `delta` = x - x_prev when a plain difference
        is wrong (rotations)."""
        if self.count == 0:
            self.x[:] = x
            self.count = 1
            self.last_id = stamp
            return
        dt = self.cycle if self.last_id is None else max(stamp - self.last_id, 1) * self.cycle
        mean_dt = 0.5 * (dt + self.dt)
        # jerk over the three intervals it spans (the exact third divided difference): samples
        # of a smooth profile keep it within the profile's jerk however unevenly they are spaced
        # (a command that came too late and was dropped leaves such a gap)
        jerk_dt = (dt + self.dt + self.dt2) / 3.0
        self._v[:] = self.v
        self._a[:] = self.a
        if delta is None:
            np.subtract(x, self.x, out=self.v)
        else:
            self.v[:] = delta
        self.v /= dt
        if self.count >= 2:
            np.subtract(self.v, self._v, out=self.a)
            self.a /= mean_dt
        if self.count >= 3:
            np.subtract(self.a, self._a, out=self.j)
            self.j /= jerk_dt
        self.x[:] = x
        self.dt2 = self.dt
        self.dt = dt
        self.last_id = stamp
        self.count += 1


class CartesianBox:
    """SetCartesianLimit: the TCP position must stay in a box (centre pose, full sizes)."""

    def __init__(self) -> None:
        self.active = False
        self.R = np.eye(3)
        self.c = np.zeros(3)
        self.half = np.zeros(3)

    def set(self, size, frame: np.ndarray, active: bool) -> None:
        self.half = 0.5 * np.asarray(size, dtype=float)
        self.R = frame[:3, :3].copy()
        self.c = frame[:3, 3].copy()
        self.active = bool(active)

    def outside(self, p: np.ndarray) -> int:
        """-1 if p is inside (or the box is off), else the box axis it leaves along."""
        if not self.active:
            return -1
        local = self.R.T @ (p - self.c)
        return _first_over(local, self.half)


class CommandChecks:
    """The limit checks of one motion's command stream, and of the measured motion."""

    def __init__(self, spec: RobotSpec, cycle: float, margin: float, start_tolerance: float,
                 strict_start: bool) -> None:
        n = spec.n
        k = 1.0 + margin
        self.spec = spec
        self.q_lo = np.array(spec.q_min)
        self.q_hi = np.array(spec.q_max)
        self.dq_max = spec.dq_max * k
        self.ddq_max = spec.ddq_max * k
        self.dddq_max = spec.dddq_max * k
        self.tau_max = spec.tau_max * k
        self.dtau_max = spec.dtau_max * k
        self.dp_max = spec.dp_max * k
        self.ddp_max = spec.ddp_max * k
        self.dddp_max = spec.dddp_max * k
        self.start_tolerance = start_tolerance
        self.strict_start = strict_start
        self.joint = Derivatives(n, cycle)
        self.pose = Derivatives(6, cycle)  # (p, accumulated rotation vector)
        self.torque = Derivatives(n, cycle)
        self._vaj_max = np.array([self.dq_max, self.ddq_max, self.dddq_max])
        self._vaj_abs = np.zeros((3, n))
        self._vaj_ok = np.zeros((3, n), dtype=bool)
        self.box = CartesianBox()
        self._last_T = np.eye(4)
        self._pose_x = np.zeros(6)

    def set_soft_limits(self, lower: np.ndarray, upper: np.ndarray) -> None:
        self.q_lo = np.array(lower, dtype=float)
        self.q_hi = np.array(upper, dtype=float)

    def start(self, q_meas: np.ndarray, T_meas: np.ndarray) -> None:
        """A new motion: forget the history (strict: assume it starts at rest where it is)."""
        self._last_T[:] = T_meas
        self._pose_x[:3] = T_meas[:3, 3]
        self._pose_x[3:] = 0.0
        if self.strict_start:
            self.joint.reset(q_meas)
            self.pose.reset(self._pose_x)
            self.torque.reset(np.zeros(len(q_meas)))
        else:
            self.joint.reset()
            self.pose.reset()
            self.torque.reset()

    # -- joint space -----------------------------------------------------------------------------

    def joint_position(self, q: np.ndarray, what: str = "commanded") -> Violation | None:
        if _all(q >= self.q_lo) and _all(q <= self.q_hi):
            return None
        bad = np.flatnonzero(~((q >= self.q_lo) & (q <= self.q_hi)))
        i = int(bad[0])
        return Violation(ErrorBit.COMMAND_JOINT_POSITION,
                         f"{what} joint {i + 1} position {q[i]:.6g} rad is outside "
                         f"{self.q_lo[i]:.6g}..{self.q_hi[i]:.6g} rad")

    def joint_start(self, q: np.ndarray, q_meas: np.ndarray, bit: ErrorBit) -> Violation | None:
        """The first command of a motion must be the measured position (within the tolerance)."""
        i = _first_over(q - q_meas, np.full(len(q), self.start_tolerance))
        if i < 0:
            return None
        return Violation(bit, f"first command of the motion: joint {i + 1} at {q[i]:.6g} rad, "
                              f"measured {q_meas[i]:.6g} rad (start tolerance "
                              f"{self.start_tolerance:g} rad)")

    def joint_motion(self, q: np.ndarray, cmd_id: int, full: bool = True,
                     stamp: int | None = None) -> Violation | None:
        """Position, then velocity / acceleration / jerk (the last two only when `full`), the
        derivatives over the `stamp`s (cycles; default the id)."""
        v = self.joint_position(q)
        if v is not None:
            return v
        d = self.joint
        d.push(q, cmd_id if stamp is None else stamp)
        if full and d.count >= 4:  # the steady case: all three within their limits at once
            np.abs(d.vaj, out=self._vaj_abs)
            np.less_equal(self._vaj_abs, self._vaj_max, out=self._vaj_ok)  # NaN: not ok
            if _all(self._vaj_ok):
                return None
        if d.count >= 2:
            i = _first_over(d.v, self.dq_max)
            if i >= 0:
                return self._over(ErrorBit.COMMAND_JOINT_VELOCITY, "velocity", i, d.v,
                                  self.dq_max, "rad/s", cmd_id)
        if full and d.count >= 3:
            i = _first_over(d.a, self.ddq_max)
            if i >= 0:
                return self._over(ErrorBit.COMMAND_JOINT_ACCELERATION, "acceleration", i, d.a,
                                  self.ddq_max, "rad/s^2", cmd_id)
        if full and d.count >= 4:
            i = _first_over(d.j, self.dddq_max)
            if i >= 0:
                return self._over(ErrorBit.COMMAND_JOINT_JERK, "jerk", i, d.j, self.dddq_max,
                                  "rad/s^3", cmd_id)
        return None

    def _over(self, bit, what, i, values, limits, unit, cmd_id) -> Violation:
        return Violation(bit, f"commanded joint {i + 1} {what} {values[i]:.6g} {unit} exceeds "
                              f"{limits[i]:.6g} {unit} (command for message_id {cmd_id})")

    # -- torque ----------------------------------------------------------------------------------

    def torque_command(self, tau: np.ndarray, cmd_id: int,
                       stamp: int | None = None) -> Violation | None:
        i = _first_over(tau, self.tau_max)
        if i >= 0:
            return Violation(ErrorBit.COMMAND_TORQUE_RANGE,
                             f"commanded joint {i + 1} torque {tau[i]:.6g} Nm exceeds "
                             f"{self.tau_max[i]:.6g} Nm (command for message_id {cmd_id})")
        d = self.torque
        d.push(tau, cmd_id if stamp is None else stamp)
        if d.count >= 2:
            i = _first_over(d.v, self.dtau_max)
            if i >= 0:
                return Violation(ErrorBit.COMMAND_TORQUE_RATE,
                                 f"commanded joint {i + 1} torque rate {d.v[i]:.6g} Nm/s exceeds "
                                 f"{self.dtau_max[i]:.6g} Nm/s (command for message_id {cmd_id})")
        return None

    # -- Cartesian -------------------------------------------------------------------------------

    def pose_start(self, T: np.ndarray, T_meas: np.ndarray, error6: np.ndarray) -> Violation | None:
        dp = math.sqrt(float(error6[:3] @ error6[:3]))
        dr = math.sqrt(float(error6[3:] @ error6[3:]))
        if dp <= self.start_tolerance and dr <= self.start_tolerance:
            return None
        return Violation(ErrorBit.COMMAND_CARTESIAN_POSITION,
                         f"first command of the motion: commanded TCP pose is {dp:.6g} m and "
                         f"{dr:.6g} rad from the measured pose (start tolerance "
                         f"{self.start_tolerance:g} m / rad)")

    def pose_motion(self, T: np.ndarray, delta6: np.ndarray, cmd_id: int,
                    stamp: int | None = None) -> Violation | None:
        """Velocity, acceleration, jerk of a valid pose (check pose_problem_fast first);
        delta6 = pose_error(T, previous commanded T): translation and rotation vector."""
        d = self.pose
        stamp = cmd_id if stamp is None else stamp
        if d.count == 0:
            self._pose_x[:3] = T[:3, 3]
            self._pose_x[3:] = 0.0
            d.push(self._pose_x, stamp)
        else:
            self._pose_x += delta6
            d.push(self._pose_x, stamp, delta6)
        self._last_T[:] = T
        for level, values, limits, bit in (
            (2, d.v, self.dp_max, ErrorBit.COMMAND_CARTESIAN_VELOCITY),
            (3, d.a, self.ddp_max, ErrorBit.COMMAND_CARTESIAN_ACCELERATION),
            (4, d.j, self.dddp_max, ErrorBit.COMMAND_CARTESIAN_ACCELERATION),
        ):
            if d.count < level:
                break
            lin = math.sqrt(float(values[:3] @ values[:3]))
            ang = math.sqrt(float(values[3:] @ values[3:]))
            if not (lin <= limits[0] and ang <= limits[1]):
                what = ("velocity", "acceleration", "jerk")[level - 2]
                units = (("m/s", "rad/s"), ("m/s^2", "rad/s^2"), ("m/s^3", "rad/s^3"))[level - 2]
                return Violation(bit, f"commanded TCP {what} {lin:.6g} {units[0]} / {ang:.6g} "
                                      f"{units[1]} exceeds {limits[0]:g} {units[0]} / "
                                      f"{limits[1]:g} {units[1]} (command for message_id "
                                      f"{cmd_id})")
        return None

    @property
    def last_pose(self) -> np.ndarray:
        return self._last_T

    def box_position(self, p: np.ndarray, bit: ErrorBit, what: str) -> Violation | None:
        i = self.box.outside(p)
        if i < 0:
            return None
        return Violation(bit, f"{what} TCP position {p.round(6).tolist()} m leaves the Cartesian "
                              f"limit box along its axis {'xyz'[i]} (half size "
                              f"{self.box.half[i]:g} m)")

    @staticmethod
    def elbow(psi: float) -> Violation | None:
        if -math.pi <= psi <= math.pi:
            return None
        return Violation(ErrorBit.COMMAND_ELBOW,
                         f"commanded elbow angle psi = {psi!r} rad is outside -pi..pi")

    # -- measured motion -------------------------------------------------------------------------

    def measured(self, q: np.ndarray, dq: np.ndarray,
                 v_tcp: np.ndarray | None) -> Violation | None:
        """Measured joint position and velocity; TCP velocity too when `v_tcp` is given."""
        if not (_all(q >= self.q_lo) and _all(q <= self.q_hi)):
            i = int(np.flatnonzero(~((q >= self.q_lo) & (q <= self.q_hi)))[0])
            return Violation(ErrorBit.ACTUAL_JOINT_POSITION,
                             f"measured joint {i + 1} position {q[i]:.6g} rad is outside "
                             f"{self.q_lo[i]:.6g}..{self.q_hi[i]:.6g} rad")
        i = _first_over(dq, self.dq_max)
        if i >= 0:
            return Violation(ErrorBit.ACTUAL_JOINT_VELOCITY,
                             f"measured joint {i + 1} velocity {dq[i]:.6g} rad/s exceeds "
                             f"{self.dq_max[i]:.6g} rad/s")
        if v_tcp is None:
            return None
        lin = math.sqrt(float(v_tcp[:3] @ v_tcp[:3]))
        ang = math.sqrt(float(v_tcp[3:] @ v_tcp[3:]))
        if not (lin <= self.dp_max[0] and ang <= self.dp_max[1]):
            return Violation(ErrorBit.ACTUAL_CARTESIAN_VELOCITY,
                             f"measured TCP velocity {lin:.6g} m/s / {ang:.6g} rad/s exceeds "
                             f"{self.dp_max[0]:g} m/s / {self.dp_max[1]:g} rad/s")
        return None
