"""Move planning: the checked goal, the speed factor a whole move can keep to, and its duration.

The one place where a rest-to-rest move is planned from the measured start, for the Python API
(controllers.run move_j / move_l) and the node's MoveJoints / MoveCartesian actions alike.

Each space's limits alone do not keep the other's: a fast joint move can sweep the TCP faster
than dp_max (the controller may refuse it: kActualCartesianVelocityLimitsViolation), and a
straight TCP line at the Cartesian limits can need joint rates beyond dq_max near singular
poses. So the planned path is checked in the other space, and the speed factor lowered (up to
SLOWDOWN_TRIES times, each with a SLOWDOWN_MARGIN to spare) until it fits.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from rci_driver.errors import ArgumentError
from rci_driver.kinematics import IKError, RobotModel
from rci_driver.motion.checks import as_pose
from rci_driver.motion.generators import CartesianMotionGenerator, JointMotionGenerator
from rci_driver.motion.speed import SpeedFactor

TCP_SPEED_SHARE = 0.9  # of dp_max that a joint move's planned TCP speed may reach
JOINT_SPEED_SHARE = 0.9  # of dq_max / ddq_max that a Cartesian move's joints may reach
PATH_SAMPLES = 60  # IK points along a Cartesian path
SLOWDOWN_TRIES = 5
SLOWDOWN_MARGIN = 1.05

Generator = TypeVar("Generator", JointMotionGenerator, CartesianMotionGenerator)


@dataclass(frozen=True)
class MovePlan:
    """A planned rest-to-rest move from the measured start."""

    goal: np.ndarray  # what the move ends at: joints (clamped into the soft limits) or a 4x4 pose
    speed_factor: SpeedFactor  # at most the one asked for; lower where the other space needs it
    duration: float  # s
    psi: float | None = None  # the elbow angle a Cartesian move keeps (None: free)


def _slower(speed: SpeedFactor, ratio: float, why: str) -> SpeedFactor:
    """speed lowered so that `ratio` (the peak over the limit) fits, with a margin."""
    lowered = speed / (ratio * SLOWDOWN_MARGIN)
    if lowered < SpeedFactor.MIN:
        raise ValueError(f"the move would need a speed factor of {lowered:.2g}, below "
                         f"{SpeedFactor.MIN:g}, to keep {why} (a path near a singular pose?)")
    return SpeedFactor(lowered)


def _fastest_that_fits(speed: SpeedFactor, build: Callable[[SpeedFactor], Generator],
                       ratio_of: Callable[[Generator], float], why: str
                       ) -> tuple[SpeedFactor, Generator]:
    """The started generator at the highest speed found (at most `speed`) at which
    ratio_of(generator), the peak over the other space's limit, is at most 1."""
    for _ in range(SLOWDOWN_TRIES):
        generator = build(speed)
        ratio = ratio_of(generator)
        if ratio <= 1.0:
            return speed, generator
        speed = _slower(speed, ratio, why)
    return speed, build(speed)


def _tcp_speed_ratio(model: RobotModel, generator: JointMotionGenerator) -> float:
    """The planned path's peak TCP speed over TCP_SPEED_SHARE of dp_max (translation, rotation)."""
    limit = TCP_SPEED_SHARE * model.spec.dp_max
    peak = 0.0
    for q, dq in zip(*generator.samples(), strict=True):
        twist = model.jacobian(q) @ dq
        peak = max(peak, np.linalg.norm(twist[:3]) / limit[0],
                   np.linalg.norm(twist[3:]) / limit[1])
    return float(peak)


def plan_joint_move(model: RobotModel, q_start, q_goal, speed_factor) -> MovePlan:
    """The joint move from q_start (at rest) to q_goal; `model` includes the TCP. ValueError
    (ArgumentError for the speed factor) if the goal or the speed factor is refused."""

    def build(speed: SpeedFactor) -> JointMotionGenerator:
        generator = JointMotionGenerator(model.spec, speed, q_goal)
        generator.start(q_start)
        return generator

    speed, generator = _fastest_that_fits(
        SpeedFactor(speed_factor), build, lambda g: _tcp_speed_ratio(model, g),
        "the TCP inside its velocity limit")
    return MovePlan(generator.q_goal, speed, generator.duration)


def _path_derivatives(model: RobotModel, q_start: np.ndarray, path: CartesianMotionGenerator,
                      psi: float | None) -> tuple[np.ndarray, np.ndarray]:
    """q'(s) and q''(s) along the straight path, solved by IK at PATH_SAMPLES points."""
    s_grid = np.linspace(0.0, 1.0, PATH_SAMPLES)
    qs = [q_start]
    for s in s_grid[1:]:
        qs.append(model.ik(path.pose_at(s), qs[-1], psi=psi))
    h = s_grid[1]
    d1 = np.gradient(np.array(qs), h, axis=0)
    return d1, np.gradient(d1, h, axis=0)


def plan_cartesian_move(model: RobotModel, q_start, pose_goal, speed_factor,
                        psi: float | None, name: str = "pose_goal") -> MovePlan:
    """The straight-line TCP move from the pose at q_start (at rest) to pose_goal, at elbow
    angle psi (None: free); `model` includes the TCP. ArgumentError naming `name` if the goal
    is not reachable; ValueError if it is not a pose."""
    spec = model.spec
    speed = SpeedFactor(speed_factor)
    goal = as_pose(pose_goal, name).copy()
    q_start = np.asarray(q_start, dtype=float)
    try:
        model.ik(goal, q_start.copy(), psi=psi)
    except IKError as e:
        raise ArgumentError(name, "pose", "a reachable pose",
                            detail=f"is not reachable: {e}") from None
    start = model.fk(q_start)

    def build(speed: SpeedFactor) -> CartesianMotionGenerator:
        generator = CartesianMotionGenerator(spec, speed, goal)
        generator.start(start)
        return generator

    path = build(speed)
    if path.duration == 0.0:
        return MovePlan(goal, speed, 0.0, psi)
    d1, d2 = _path_derivatives(model, q_start, path, psi)
    vmax, amax = JOINT_SPEED_SHARE * spec.dq_max, JOINT_SPEED_SHARE * spec.ddq_max

    def joint_rate_ratio(generator: CartesianMotionGenerator) -> float:
        sv, sa = generator.path_rate_limits  # q' s' and q'' s'^2 + q' s'' must fit
        rv = float((np.abs(d1) * sv / vmax).max())
        ra = float(((np.abs(d2) * sv**2 + np.abs(d1) * sa) / amax).max())
        return max(rv, math.sqrt(ra))

    speed, generator = _fastest_that_fits(speed, build, joint_rate_ratio,
                                          "the joints inside their limits")
    return MovePlan(goal, speed, generator.duration, psi)
