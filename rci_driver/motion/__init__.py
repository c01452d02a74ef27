"""Motion generators on Ruckig: joint moves, straight Cartesian moves, a streaming joint target.

All of them start and end at rest and keep to the manual's limits (rci-manual.md section 4)
scaled by a speed factor, like the SDK's JointMotionGenerator / MOVEL helpers. Each step() is
one RCI cycle (spec.cycle_time). Pure: no sockets, no clocks.

Limits: velocity, acceleration and jerk are all scaled linearly by speed_factor and by a margin
(0.9 by default) below the manual's values, so that the finite differences a controller takes of
the commands never reach its limits. (Linear scaling keeps slow moves from creeping: scaling
acceleration by speed_factor**2 would make a 0.1 move take seconds just to get going.)

Also holds the small helpers (input checks, Ruckig construction) that shaping.py shares.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from ruckig import (
    ControlInterface,
    DurationDiscretization,
    InputParameter,
    OutputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
    Trajectory,
)

from rci_driver.spec import RobotSpec

DEFAULT_MARGIN = 0.9
DEFAULT_SOFT_LIMIT_MARGIN = math.radians(1.0)
ROTATION_TOLERANCE = 1e-5  # max |R^T R - I| accepted as a rotation

__all__ = [
    "CartesianMotionGenerator",
    "JointMotionGenerator",
    "OnlineJointTarget",
    "joint_limits",
]


# --------------------------------------------------------------------------------------------
# Shared checks and helpers


def as_vector(x, n: int, name: str, exc: type[Exception] = ValueError) -> np.ndarray:
    """x as a float (n,) array; exc naming the field (and index) if it is not n finite numbers."""
    a = np.asarray(x, dtype=float)
    if a.shape != (n,):
        raise exc(f"{name} has shape {a.shape}, expected ({n},)")
    if not math.isfinite(a.dot(a)):  # cheap; overflow of huge values lands here too
        _check_finite(a, name, exc)
    return a


def _check_finite(a: np.ndarray, name: str, exc: type[Exception]) -> None:
    bad = np.argwhere(~np.isfinite(a))
    if bad.size:
        idx = ", ".join(str(int(i)) for i in bad[0])
        raise exc(f"{name}[{idx}] is {a[tuple(bad[0])]}; commands must be finite (no NaN or inf)")


def as_pose(x, name: str, exc: type[Exception] = ValueError) -> np.ndarray:
    """x as a float 4x4 homogeneous transform whose rotation block is a rotation."""
    a = np.asarray(x, dtype=float)
    if a.shape != (4, 4):
        raise exc(f"{name} has shape {a.shape}, expected (4, 4)")
    if not math.isfinite(np.vdot(a, a)):
        _check_finite(a, name, exc)
    (r0, r1, r2), (r3, r4, r5), (r6, r7, r8) = a[:3, :3].tolist()
    err = max(abs(r0 * r0 + r3 * r3 + r6 * r6 - 1.0), abs(r1 * r1 + r4 * r4 + r7 * r7 - 1.0),
              abs(r2 * r2 + r5 * r5 + r8 * r8 - 1.0), abs(r0 * r1 + r3 * r4 + r6 * r7),
              abs(r0 * r2 + r3 * r5 + r6 * r8), abs(r1 * r2 + r4 * r5 + r7 * r8))
    det = r0 * (r4 * r8 - r5 * r7) - r1 * (r3 * r8 - r5 * r6) + r2 * (r3 * r7 - r4 * r6)
    if err > ROTATION_TOLERANCE or det < 0.0:
        raise exc(f"{name}[:3, :3] is not a rotation (|R^T R - I| = {err:.2e}, det = {det:.6f})")
    return a


def check_speed_factor(speed_factor: float) -> float:
    s = float(speed_factor)
    if not (math.isfinite(s) and 0.0 < s <= 1.0):
        raise ValueError(f"speed_factor {speed_factor!r} is outside the range (0, 1]")
    return s


def soft_limits(spec: RobotSpec, margin_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """[q_min + m, q_max - m]: the range commands are kept to, as the vendor's auto_limit."""
    return spec.q_min + margin_rad, spec.q_max - margin_rad


def check_joint_goal(spec: RobotSpec, q, name: str, margin_rad: float) -> np.ndarray:
    """q as n finite values inside the manual's joint limits (ValueError naming the joint and
    the limit otherwise), clamped into the soft limits the command shaping keeps to."""
    a = as_vector(q, spec.n, name).copy()
    bad = np.flatnonzero((a < spec.q_min) | (a > spec.q_max))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"{name}[{i}] = {a[i]:.6f} rad is outside joint {i + 1}'s limits "
            f"[{spec.q_min[i]:.6f}, {spec.q_max[i]:.6f}] rad ({spec.model})")
    lo, hi = soft_limits(spec, margin_rad)
    return np.minimum(np.maximum(a, lo, out=a), hi, out=a)


def joint_limits(spec: RobotSpec, speed_factor: float = 1.0, margin: float = DEFAULT_MARGIN
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(velocity, acceleration, jerk) limits: the manual's, times margin, times speed_factor."""
    k = check_speed_factor(speed_factor) * margin
    return spec.dq_max * k, spec.ddq_max * k, spec.dddq_max * k


def make_ruckig(n: int, dt: float, v, a, j, sync: Synchronization = Synchronization.Phase
                ) -> tuple[Ruckig, InputParameter, OutputParameter]:
    """One online Ruckig with its reusable input/output (created once, mutated every cycle)."""
    otg = Ruckig(n, dt)
    inp = InputParameter(n)
    inp.max_velocity = list(map(float, v))
    inp.max_acceleration = list(map(float, a))
    inp.max_jerk = list(map(float, j))
    inp.synchronization = sync
    return otg, inp, OutputParameter(n)


def set_rest(inp: InputParameter, position) -> None:
    """Current state = position at rest; target = the same point at rest."""
    n = inp.degrees_of_freedom
    p = [float(v) for v in position]
    inp.current_position = p
    inp.current_velocity = [0.0] * n
    inp.current_acceleration = [0.0] * n
    inp.target_position = p
    inp.target_velocity = [0.0] * n
    inp.target_acceleration = [0.0] * n
    inp.control_interface = ControlInterface.Position


def cycles_of(dt: float, cycle_time: float) -> int:
    """The whole cycles in a controller's dt (1 normally; more after lost or skipped states)."""
    return max(1, round(dt / cycle_time))


def advance(otg: Ruckig, inp: InputParameter, out: OutputParameter, cycles: int) -> Result:
    """Run an online Ruckig `cycles` cycles on: a stream keeps to time across lost states, so
    its samples stay on one jerk-limited profile (which any spacing of them respects)."""
    result = Result.Finished
    for _ in range(cycles):
        result = otg.update(inp, out)
        out.pass_to_input(inp)
        if result == Result.Finished:
            break
    return result


def _plan(otg: Ruckig, inp: InputParameter, traj: Trajectory, what: str) -> None:
    try:
        result = otg.calculate(inp, traj)
    except RuckigError as e:
        raise ValueError(f"{what}: Ruckig could not plan it: {str(e).strip()}") from e
    if result not in (Result.Working, Result.Finished):
        raise ValueError(f"{what}: Ruckig could not plan it ({result})")


# --------------------------------------------------------------------------------------------
# Generators


class JointMotionGenerator:
    """Rest-to-rest joint move to q_goal, all joints time-synchronised (the SDK's generator).

    Phase synchronisation where Ruckig can (then every joint follows the same normalised
    profile: a straight line in joint space), time synchronisation otherwise. The duration is
    a whole number of cycles, so the last step lands exactly on q_goal. A goal within the soft
    margin of a limit is moved onto the soft limit (the shaper would not go further anyway).
    """

    def __init__(self, spec: RobotSpec, speed_factor: float, q_goal, *,
                 margin: float = DEFAULT_MARGIN,
                 soft_limit_margin_rad: float = DEFAULT_SOFT_LIMIT_MARGIN) -> None:
        self.speed_factor = check_speed_factor(speed_factor)
        self._spec = spec
        self.q_goal = check_joint_goal(spec, q_goal, "q_goal", soft_limit_margin_rad)
        self.max_velocity, self.max_acceleration, self.max_jerk = joint_limits(
            spec, self.speed_factor, margin)
        self._otg, self._inp, _ = make_ruckig(
            spec.n, spec.cycle_time, self.max_velocity, self.max_acceleration, self.max_jerk)
        self._inp.duration_discretization = DurationDiscretization.Discrete
        self._traj = Trajectory(spec.n)
        self._steps = -1
        self._k = 0
        self.duration = 0.0
        self.velocity = np.zeros(spec.n)
        self.acceleration = np.zeros(spec.n)

    def start(self, q_start) -> None:
        """Plan from q_start (the measured joints, at rest)."""
        q = as_vector(q_start, self._spec.n, "q_start")
        set_rest(self._inp, q)
        self._inp.target_position = self.q_goal.tolist()
        _plan(self._otg, self._inp, self._traj, "joint move")
        self.duration = float(self._traj.duration)
        self._steps = round(self.duration / self._spec.cycle_time)
        self._k = 0

    def samples(self, count: int = 100) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities (count x n) at evenly spaced instants of the planned move,
        for checks that need the whole path (e.g. the TCP speed it implies)."""
        if self._steps < 0:
            raise RuntimeError("JointMotionGenerator.samples() before start()")
        pv = [self._traj.at_time(t)[:2] for t in np.linspace(0.0, self.duration, count)]
        return np.array([p for p, _ in pv]), np.array([v for _, v in pv])

    def step(self, cycles: int = 1) -> tuple[np.ndarray, bool]:
        """The joint position `cycles` cycles on (more than 1 after lost or skipped states: the
        move keeps to time, so what is sent stays a sample of one smooth profile), and whether
        the move is finished (at q_goal)."""
        if self._steps < 0:
            raise RuntimeError("JointMotionGenerator.step() before start()")
        self._k += cycles
        if self._k >= self._steps:
            self._k = self._steps
            self.velocity.fill(0.0)
            self.acceleration.fill(0.0)
            return self.q_goal.copy(), True
        p, v, a = self._traj.at_time(self._k * self._spec.cycle_time)
        self.velocity[:] = v
        self.acceleration[:] = a
        return np.array(p), False


class CartesianMotionGenerator:
    """Straight-line TCP move: translation on the segment, rotation by slerp about one axis.

    One Ruckig profile on the path parameter s in [0, 1]; its limits are the Cartesian ones
    (dp/ddp/dddp, each times margin and speed_factor) divided by the path length and by the
    rotation angle, whichever is tighter, so both the translational and the rotational speed,
    acceleration and jerk stay inside. Start and end at rest.
    """

    def __init__(self, spec: RobotSpec, speed_factor: float, pose_goal, *,
                 margin: float = DEFAULT_MARGIN) -> None:
        self.speed_factor = check_speed_factor(speed_factor)
        self._spec = spec
        self.pose_goal = as_pose(pose_goal, "pose_goal").copy()
        k = self.speed_factor * margin
        self._limits = np.array([spec.dp_max, spec.ddp_max, spec.dddp_max]) * k  # (3, 2)
        self._otg, self._inp, _ = make_ruckig(1, spec.cycle_time, [1.0], [1.0], [1.0])
        self._inp.duration_discretization = DurationDiscretization.Discrete
        self._traj = Trajectory(1)
        self._steps = -1
        self._k = 0
        self.duration = 0.0

    def start(self, pose_start) -> None:
        """Plan from pose_start (the measured TCP pose, at rest)."""
        t0 = as_pose(pose_start, "pose_start")
        self._p0 = t0[:3, 3].copy()
        self._r0 = t0[:3, :3].copy()
        self._dp = self.pose_goal[:3, 3] - self._p0
        self._w = np.asarray(pin.log3(self._r0.T @ self.pose_goal[:3, :3]), dtype=float)
        length = float(np.linalg.norm(self._dp))
        angle = float(np.linalg.norm(self._w))
        self._k = 0
        if length < 1e-12 and angle < 1e-12:
            self.duration, self._steps = 0.0, 0
            return
        # s' * length <= v_t and s' * angle <= v_r, likewise for s'' and s'''
        scale = np.array([length, angle])
        with np.errstate(divide="ignore"):
            per_s = np.where(scale > 0, self._limits / scale, np.inf).min(axis=1)
        inp = self._inp
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = ([float(v)] for v in per_s)
        set_rest(inp, [0.0])
        inp.target_position = [1.0]
        _plan(self._otg, inp, self._traj, "Cartesian move")
        self.duration = float(self._traj.duration)
        self._steps = round(self.duration / self._spec.cycle_time)

    @property
    def path_rate_limits(self) -> tuple[float, float]:
        """Upper bounds of the path parameter's first and second time derivative (after start)."""
        inp = self._inp
        return float(inp.max_velocity[0]), float(inp.max_acceleration[0])

    def pose_at(self, s: float) -> np.ndarray:
        """The pose at path parameter s (0 = start, 1 = goal)."""
        t = np.eye(4)
        t[:3, :3] = self._r0 @ pin.exp3(s * self._w)
        t[:3, 3] = self._p0 + s * self._dp
        return t

    def step(self, cycles: int = 1) -> tuple[np.ndarray, bool]:
        """The TCP pose (4x4) `cycles` cycles on, and whether the move is finished (at
        pose_goal)."""
        if self._steps < 0:
            raise RuntimeError("CartesianMotionGenerator.step() before start()")
        self._k += cycles
        if self._k >= self._steps:
            self._k = self._steps
            return self.pose_goal.copy(), True
        s = self._traj.at_time(self._k * self._spec.cycle_time)[0][0]
        return self.pose_at(s), False


class OnlineJointTarget:
    """A streamed joint goal: set_target() at any time, step() continues from the current state.

    Ruckig's online mode: a new target re-plans from the current position, velocity and
    acceleration, so the output stays continuous in all three and keeps to the scaled limits.
    """

    def __init__(self, spec: RobotSpec, speed_factor: float = 1.0, *,
                 margin: float = DEFAULT_MARGIN,
                 soft_limit_margin_rad: float = DEFAULT_SOFT_LIMIT_MARGIN) -> None:
        self.speed_factor = check_speed_factor(speed_factor)
        self._spec = spec
        self.cycle_time = spec.cycle_time
        self._soft = soft_limit_margin_rad
        self.max_velocity, self.max_acceleration, self.max_jerk = joint_limits(
            spec, self.speed_factor, margin)
        self._otg, self._inp, self._out = make_ruckig(
            spec.n, spec.cycle_time, self.max_velocity, self.max_acceleration, self.max_jerk)
        self._result = Result.Finished
        self._ready = False

    def reset(self, q) -> None:
        """Start at q (the measured joints) at rest, with q as the target."""
        set_rest(self._inp, as_vector(q, self._spec.n, "q"))
        self._otg.reset()
        self._result = Result.Finished
        self._ready = True

    def set_target(self, q) -> None:
        """The new goal (at rest); ValueError if it is outside the joint limits (a goal within
        the soft margin of a limit is moved onto the soft limit)."""
        self._inp.target_position = check_joint_goal(
            self._spec, q, "q_target", self._soft).tolist()
        self._result = Result.Working

    def step(self, cycles: int = 1) -> np.ndarray:
        """The joint position `cycles` cycles on."""
        if not self._ready:
            raise RuntimeError("OnlineJointTarget.step() before reset()")
        self._result = advance(self._otg, self._inp, self._out, cycles)
        if self._result == Result.Finished:  # land exactly on the target (Ruckig: to ~1 ulp)
            self._inp.current_position = self._inp.target_position
            return np.array(self._inp.target_position)
        return np.array(self._out.new_position)

    @property
    def at_target(self) -> bool:
        """True once the last step reached the target at rest."""
        return self._result == Result.Finished

    @property
    def position(self) -> np.ndarray:
        return np.array(self._inp.current_position)

    @property
    def velocity(self) -> np.ndarray:
        return np.array(self._inp.current_velocity)

    @property
    def acceleration(self) -> np.ndarray:
        return np.array(self._inp.current_acceleration)


# --------------------------------------------------------------------------------------------
# Speed factors that keep a whole move inside the limits of the other space

TCP_SPEED_SHARE = 0.9  # of dp_max that a joint move's planned TCP speed may reach


def joint_move_speed(model, q_start, q_goal, speed_factor: float) -> float:
    """The speed factor (at most `speed_factor`) at which a joint move keeps its planned TCP
    speed inside the Cartesian velocity limit; `model` is a model.RobotModel (TCP included).

    Joint limits alone let a fast joint move sweep the TCP faster than dp_max (1 m/s), which the
    controller may refuse (kActualCartesianVelocityLimitsViolation); so the planned path is
    sampled through the Jacobian and the speed factor lowered until it fits.
    """
    spec = model.spec
    limit = TCP_SPEED_SHARE * spec.dp_max
    for _ in range(5):
        generator = JointMotionGenerator(spec, speed_factor, q_goal)
        generator.start(q_start)
        peak = 0.0
        for q, dq in zip(*generator.samples(), strict=True):
            twist = model.jacobian(q) @ dq
            peak = max(peak, np.linalg.norm(twist[:3]) / limit[0],
                       np.linalg.norm(twist[3:]) / limit[1])
        if peak <= 1.0:
            break
        speed_factor = speed_factor / (peak * 1.05)
    return speed_factor


JOINT_SPEED_SHARE = 0.9  # of dq_max / ddq_max that a Cartesian move's joints may reach
PATH_SAMPLES = 60


def cartesian_move_speed(model, q_start, pose_goal, speed_factor: float,
                         psi: float | None) -> float:
    """The speed factor (at most `speed_factor`) at which a straight-line move keeps the joints
    it needs inside their limits; `model` is a model.RobotModel (TCP included).

    A straight TCP line at the Cartesian limits can need joint rates beyond dq_max near
    singular poses, which the controller refuses; the path is solved by IK at PATH_SAMPLES points
    and the speed factor lowered until q'(s) s' and q''(s) s'^2 + q'(s) s'' fit.
    """
    spec = model.spec
    start = model.fk(q_start)
    qs = [np.asarray(q_start, dtype=float)]
    s_grid = np.linspace(0.0, 1.0, PATH_SAMPLES)
    probe = CartesianMotionGenerator(spec, speed_factor, pose_goal)
    probe.start(start)
    for s in s_grid[1:]:
        qs.append(model.ik(probe.pose_at(s), qs[-1], psi=psi))
    q = np.array(qs)
    h = s_grid[1]
    d1 = np.gradient(q, h, axis=0)
    d2 = np.gradient(d1, h, axis=0)
    vmax, amax = JOINT_SPEED_SHARE * spec.dq_max, JOINT_SPEED_SHARE * spec.ddq_max
    for _ in range(5):
        generator = CartesianMotionGenerator(spec, speed_factor, pose_goal)
        generator.start(start)
        sv, sa = generator.path_rate_limits
        if generator.duration == 0.0:
            return speed_factor
        rv = float((np.abs(d1) * sv / vmax).max())
        ra = float(((np.abs(d2) * sv**2 + np.abs(d1) * sa) / amax).max())
        ratio = max(rv, math.sqrt(ra))
        if ratio <= 1.0:
            break
        speed_factor = speed_factor / (ratio * 1.05)
    return speed_factor
