"""How fast a move may go: the speed factor, checked once when built, and the limits it scales.

Velocity, acceleration and jerk limits are all scaled linearly by the speed factor and by a
margin (0.9 by default) below the model's values, so that the finite differences a controller
takes of the commands never reach its limits. (Linear scaling keeps slow moves from creeping:
scaling acceleration by speed_factor**2 would make a 0.1 move take seconds just to get going.)
"""

from __future__ import annotations

import math

import numpy as np

from rci_driver.errors import ArgumentError
from rci_driver.spec import RobotSpec

DEFAULT_MARGIN = 0.9


class SpeedFactor(float):
    """A share of the model's velocity, acceleration and jerk limits, in [MIN, MAX].

    Built once where a value enters (an API call, an action goal, a plugin parameter) and passed
    on as is: building a SpeedFactor from a SpeedFactor checks nothing again. The floor keeps a
    move's duration bounded (at 0.001 a 1 rad joint move already takes minutes). Anything else
    raises an ArgumentError (a ValueError) that names the field and the range.
    """

    __slots__ = ()
    MIN = 1e-3
    MAX = 1.0

    def __new__(cls, value, name: str = "speed_factor") -> SpeedFactor:
        if isinstance(value, cls):
            return value
        allowed = f"{cls.MIN:g}..{cls.MAX:g}"
        if isinstance(value, (bool, np.bool_)):
            raise ArgumentError(name, value, allowed, problem="is a bool, not a number")
        if isinstance(value, (str, bytes)):
            raise ArgumentError(name, value, allowed, problem="is not a number")
        if np.ndim(value) != 0:
            raise ArgumentError(name, value, allowed, problem="is not a single number")
        try:
            x = float(value)
        except (TypeError, ValueError):
            raise ArgumentError(name, value, allowed, problem="is not numeric") from None
        if not math.isfinite(x):
            raise ArgumentError(name, x, allowed, problem="is not finite")
        if not cls.MIN <= x <= cls.MAX:
            raise ArgumentError(name, x, allowed)
        return super().__new__(cls, x)


def joint_limits(spec: RobotSpec, speed_factor: float = 1.0, margin: float = DEFAULT_MARGIN
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(velocity, acceleration, jerk) limits: the model's, times margin, times speed_factor."""
    k = SpeedFactor(speed_factor) * margin
    return spec.dq_max * k, spec.ddq_max * k, spec.dddq_max * k
