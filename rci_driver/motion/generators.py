"""Rest-to-rest moves on Ruckig: a synchronised joint move and a straight-line Cartesian move.

Like the SDK's JointMotionGenerator / MOVEL helpers: each starts and ends at rest, keeps to the
model's limits scaled by a speed factor (speed.py), and its step() is one RCI cycle. Pure: no
sockets, no clocks.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from ruckig import DurationDiscretization, Trajectory

from rci_driver.motion.checks import (
    DEFAULT_SOFT_LIMIT_MARGIN,
    as_pose,
    as_vector,
    check_joint_goal,
)
from rci_driver.motion.profiles import make_ruckig, plan_profile, set_rest
from rci_driver.motion.speed import DEFAULT_MARGIN, SpeedFactor, joint_limits
from rci_driver.spec import RobotSpec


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
        self.speed_factor = SpeedFactor(speed_factor)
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
        plan_profile(self._otg, self._inp, self._traj, "joint move")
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
        self.speed_factor = SpeedFactor(speed_factor)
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
        plan_profile(self._otg, inp, self._traj, "Cartesian move")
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
