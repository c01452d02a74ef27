"""A streamed joint goal that may change at any time, reached along Ruckig's online profile."""

from __future__ import annotations

import numpy as np
from ruckig import Result

from rci_driver.motion.checks import DEFAULT_SOFT_LIMIT_MARGIN, as_vector, check_joint_goal
from rci_driver.motion.profiles import advance, make_ruckig, set_rest
from rci_driver.motion.speed import DEFAULT_MARGIN, SpeedFactor, joint_limits
from rci_driver.spec import RobotSpec


class OnlineJointTarget:
    """A streamed joint goal: set_target() at any time, step() continues from the current state.

    Ruckig's online mode: a new target re-plans from the current position, velocity and
    acceleration, so the output stays continuous in all three and keeps to the scaled limits.
    """

    def __init__(self, spec: RobotSpec, speed_factor: float = 1.0, *,
                 margin: float = DEFAULT_MARGIN,
                 soft_limit_margin_rad: float = DEFAULT_SOFT_LIMIT_MARGIN) -> None:
        self.speed_factor = SpeedFactor(speed_factor)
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
