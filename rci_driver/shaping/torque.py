"""Joint torque commands: low-pass, clamp, rate limit. No finite-difference machine: the
controller checks a torque and its rate, and both are bounded directly."""

from __future__ import annotations

import numpy as np

from rci_driver.motion import as_vector
from rci_driver.numeric import gain_over, lowpass_gain
from rci_driver.shaping.config import ShapingConfig, ShapingError
from rci_driver.shaping.differences import check_cycles
from rci_driver.spec import RobotSpec


class TorqueShaper:
    """Low-pass, clamp to tau_max*margin, rate-limit to dtau_max*margin per cycle.

    The torques are the ones sent (the robot adds gravity compensation itself), so hold()
    ramps them to zero at the rate limit. It has no velocity or acceleration (the position
    shapers' finite differences): what it sends is a torque, read as `torque`.
    """

    def __init__(self, spec: RobotSpec, config: ShapingConfig | None = None) -> None:
        config = config or ShapingConfig()
        self._n = spec.n
        self.config = config
        self.max_torque = spec.tau_max * config.margin
        self.max_rate = spec.dtau_max * config.margin
        self._step = self.max_rate * spec.cycle_time
        self._gain = lowpass_gain(config.cutoff_hz, spec.cycle_time)
        self._tau = np.zeros(spec.n)
        self._xf = np.zeros(spec.n)
        self._d = np.zeros(spec.n)
        self._out = np.zeros(spec.n)

    def reset(self, tau=None) -> None:
        """Seed with the torque last sent (zero by default)."""
        t = np.zeros(self._n) if tau is None else as_vector(tau, self._n, "tau", ShapingError)
        self._tau[:] = t
        self._xf[:] = t

    @property
    def torque(self) -> np.ndarray:
        """The last torque sent."""
        return self._tau.copy()

    def at_rest(self) -> bool:
        """True once the torque sent is zero (hold() ramps it there)."""
        return not self._tau.any()

    def shape(self, tau, cycles: int = 1) -> np.ndarray:
        """The torque to send this cycle (a reused buffer, valid until the next call);
        cycles as for JointShaper.shape."""
        x = as_vector(tau, self._n, "tau", ShapingError)
        k = cycles if cycles == 1 else check_cycles(cycles)
        if self._gain is not None:
            self._xf += (self._gain if k == 1 else gain_over(self._gain, k)) * (x - self._xf)
            x = self._xf
        d = self._d
        np.clip(x, -self.max_torque, self.max_torque, out=d)
        return self._move(d, k)

    def hold(self, cycles: int = 1) -> np.ndarray:
        """Ramp toward zero at the rate limit."""
        self._d.fill(0.0)
        return self._move(self._d, cycles if cycles == 1 else check_cycles(cycles))

    def _move(self, goal: np.ndarray, k: int) -> np.ndarray:
        d = self._d
        np.subtract(goal, self._tau, out=d)
        step = self._step if k == 1 else self._step * k
        np.clip(d, -step, step, out=d)
        self._tau += d
        self._out[:] = self._tau
        return self._out
