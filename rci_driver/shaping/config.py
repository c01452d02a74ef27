"""What a caller chooses about shaping (ShapingConfig) and what it refuses (ShapingError)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rci_driver.numeric import LOWPASS_OFF_HZ


class ShapingError(ValueError):
    """A command that cannot be shaped: NaN/inf or a wrong length; the text names field/index."""


@dataclass
class ShapingConfig:
    """Shaping's settings, checked when made (a bad value fails there, not in a cycle)."""

    cutoff_hz: float = 100.0  # first-order low-pass; 1000 = off (as the vendor client)
    margin: float = 0.9  # share of each limit of the robot's that shaping keeps to
    # share of margin x the jerk limit the shaper's own profiles (chase, merge, hold) use, as
    # headroom for a controller that estimates jerk over uneven spacing (a late command it
    # dropped) less exactly than the divided differences the simulator uses
    jerk_share: float = 1.0
    soft_limit_margin_rad: float = math.radians(1.0)  # joints kept to [q_min + m, q_max - m]
    q_min: np.ndarray | None = None  # optional tighter user soft limits (SetJointLimit)
    q_max: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cutoff_hz) and 0.0 < self.cutoff_hz <= LOWPASS_OFF_HZ):
            raise ValueError(f"cutoff_hz {self.cutoff_hz!r} is outside (0, {LOWPASS_OFF_HZ:g}] Hz")
        if not (math.isfinite(self.margin) and 0.0 < self.margin <= 1.0):
            raise ValueError(f"margin {self.margin!r} is outside (0, 1]")
        if not (math.isfinite(self.jerk_share) and 0.0 < self.jerk_share <= 1.0):
            raise ValueError(f"jerk_share {self.jerk_share!r} is outside (0, 1]")
        if not (math.isfinite(self.soft_limit_margin_rad) and self.soft_limit_margin_rad >= 0):
            raise ValueError(f"soft_limit_margin_rad {self.soft_limit_margin_rad!r} must be >= 0")
