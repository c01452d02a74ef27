"""TCP pose commands (4x4): the rate limiter (ShapingMachine) on 6 coordinates.

Cartesian poses use the same machine on 6 coordinates: position, and the running sum of the
body-frame rotation increments log3(R_prev^T R). Their finite differences are the translational
and rotational velocity, acceleration and jerk, checked as vector norms. Chase runs Ruckig in a
rotation chart re-anchored at the last command every cycle, with per-axis limits of
limit/sqrt(3) so the norms stay inside. The rates are carried over to first order in the
one-cycle increment, so the rotation limits get CHART_SLACK. Cartesian chase paths are
time-synchronised but not straight; use CartesianMotionGenerator for a straight line.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from ruckig import Synchronization

from rci_driver.motion import as_pose
from rci_driver.numeric import gain_over, lowpass_gain
from rci_driver.shaping.config import ShapingConfig, ShapingError
from rci_driver.shaping.differences import LimitUsage
from rci_driver.shaping.machine import ShapingMachine
from rci_driver.spec import RobotSpec

CHART_SLACK = 1e-3  # chase: rotation limits kept this much further in (the module docstring)
REBASE = 4096  # cycles between re-basing the rotation sums
_SQRT3 = math.sqrt(3.0)


def _log3(r: np.ndarray) -> np.ndarray:
    return pin.log3(r)


class CartesianShaper(ShapingMachine):
    """Low-pass and jerk-limit TCP pose commands (4x4), translation and rotation."""

    def __init__(self, spec: RobotSpec, config: ShapingConfig | None = None) -> None:
        config = config or ShapingConfig()
        h = spec.cycle_time
        self._spec, self.config = spec, config
        k = config.margin
        # (translation, rotation) norms of velocity, acceleration, jerk
        self.max_velocity = spec.dp_max * k
        self.max_acceleration = spec.ddp_max * k
        self.max_jerk = spec.dddp_max * k
        self.profile_jerk = self.max_jerk * config.jerk_share  # what chase, merge and hold use
        # Ruckig's per-axis limits: limit/sqrt(3) keeps the vector norms inside; rotation gets
        # CHART_SLACK for carrying the rates over to the re-centred chart to first order only
        slack = np.array([1.0, 1.0 - CHART_SLACK])
        per_axis = [np.repeat(lim * slack / _SQRT3, 3) for lim in
                    (self.max_velocity, self.max_acceleration, self.profile_jerk)]
        usage = LimitUsage(h, self.max_velocity, self.max_acceleration, self.max_jerk, 6, block=3,
                           brake_jerk=self.profile_jerk)
        super().__init__(h, 6, usage, *per_axis, Synchronization.Phase,
                         np.repeat(self.max_velocity * h, 3), per_axis)
        self._gain = lowpass_gain(config.cutoff_hz, h)
        self._ru = np.zeros((4, 3, 3))  # rotations of the commands [u3, u2, u1] + candidate
        self._rx = np.zeros((4, 3, 3))  # rotations of the targets
        self._pf = np.zeros(3)  # low-pass state
        self._rf = np.eye(3)
        self._out = np.eye(4)
        self._cycles = 0

    def reset(self, pose) -> None:
        """Seed with the measured TCP pose: at rest there, target there, filter there."""
        t = as_pose(pose, "pose", ShapingError)
        self._hist[:, :3] = t[:3, 3]
        self._hist[:, 3:] = 0.0
        self._xh[:] = self._hist
        self._ru[:] = t[:3, :3]
        self._rx[:] = t[:3, :3]
        self._pf[:] = t[:3, 3]
        self._rf[:] = t[:3, :3]
        self._out[:] = t
        self._out[3] = (0.0, 0.0, 0.0, 1.0)
        self._restart()

    @property
    def pose(self) -> np.ndarray:
        """The last command sent (4x4)."""
        return self._out.copy()

    def shape(self, pose_target, cycles: int = 1) -> np.ndarray:
        """The pose to send this cycle for pose_target (a reused 4x4, valid until next call);
        cycles as for JointShaper.shape."""
        self._check_ready("shape")
        t = as_pose(pose_target, "pose_target", ShapingError)
        self._begin(cycles)
        p, r = t[:3, 3], t[:3, :3]
        if self._gain is not None:
            g = self._gain if cycles == 1 else gain_over(self._gain, self._k0)
            self._pf += g * (p - self._pf)
            self._rf[:] = self._rf @ pin.exp3(g * _log3(self._rf.T @ r))
            p, r = self._pf, self._rf
        xh, rx = self._xh, self._rx
        xh[:3] = xh[1:]
        rx[:3] = rx[1:]
        rx[3] = r
        inc = _log3(rx[2].T @ r)
        xh[3, :3] = p
        np.add(xh[2, 3:], inc, out=xh[3, 3:])
        if self._synced >= 3:  # the last command was the last target: same increment
            hist = self._hist
            hist[3, :3] = p
            np.add(hist[2, 3:], inc, out=hist[3, 3:])
            self._ru[3] = r
        else:
            self._set_candidate(p, r)
        self._decide()
        return self._out

    def hold(self, cycles: int = 1) -> np.ndarray:
        """What to send when no command came: brake translation and rotation to a stop,
        jerk-limited, along the current direction. Call shape() again to resume."""
        self._check_ready("hold")
        self._begin(cycles)
        self._hold()
        return self._out

    # --- geometry ---------------------------------------------------------------------------
    def _set_candidate(self, p: np.ndarray, r: np.ndarray) -> None:
        hist = self._hist
        hist[3, :3] = p
        hist[3, 3:] = hist[2, 3:] + _log3(self._ru[2].T @ r)
        self._ru[3] = r

    def _g_output(self) -> None:
        self._out[:3, :3] = self._ru[3]
        self._out[:3, 3] = self._hist[3, :3]

    def _g_shifted(self) -> None:
        self._ru[:3] = self._ru[1:]
        self._cycles += 1
        if self._cycles >= REBASE:  # keep the rotation sums small (only differences matter)
            self._cycles = 0
            for a in (self._hist, self._xh):
                a[:, 3:] -= a[0, 3:].copy()

    def _g_offsets(self, out: np.ndarray) -> bool:
        hist, xh, ru, rx = self._hist, self._xh, self._ru, self._rx
        if np.array_equal(hist[:3, :3], xh[:3, :3]) and np.array_equal(ru[:3], rx[:3]):
            out.fill(0.0)
            return False
        np.subtract(hist[:3, :3], xh[:3, :3], out=out[:, :3])
        for i in range(3):
            out[i, 3:] = _log3(rx[i].T @ ru[i])  # command = target * exp3(offset)
        return True

    def _g_merge_candidate(self, d) -> None:
        self._set_candidate(self._xh[3, :3] + d[:3], self._rx[3] @ pin.exp3(np.asarray(d[3:])))

    def _g_chase_seed(self, inp) -> None:
        self._seed(inp, self._hist[:3])
        pos = inp.current_position
        inp.current_position = pos[:3] + [0.0, 0.0, 0.0]  # rotation chart centred on u1

    def _g_chase_target(self, inp) -> None:
        inp.target_position = (self._xh[3, :3].tolist()
                               + _log3(self._ru[2].T @ self._rx[3]).tolist())

    def _g_chase_sample(self, inp, out) -> None:
        pos, vel, acc = out.new_position, out.new_velocity, out.new_acceleration
        d = pos[3:]
        hist = self._hist
        hist[3, :3] = pos[:3]
        hist[3, 3:] = hist[2, 3:] + d
        self._ru[3] = self._ru[2] @ pin.exp3(np.asarray(d))
        # re-centre the chart on the new command; rates carried over to first order in d
        inp.current_position = pos[:3] + [0.0, 0.0, 0.0]
        inp.current_velocity = vel[:3] + _minus_half_cross(d, vel[3:])
        inp.current_acceleration = acc[:3] + _minus_half_cross(d, acc[3:])

    def _g_stay(self) -> None:
        self._hist[3] = self._hist[2]
        self._ru[3] = self._ru[2]

    def _g_moved(self) -> None:
        hist = self._hist
        self._ru[3] = self._ru[2] @ pin.exp3(hist[3, 3:] - hist[2, 3:])


def _minus_half_cross(d, w) -> list[float]:
    """w - (d x w)/2: a body rate expressed in the chart moved by the small rotation d."""
    return [w[0] - 0.5 * (d[1] * w[2] - d[2] * w[1]),
            w[1] - 0.5 * (d[2] * w[0] - d[0] * w[2]),
            w[2] - 0.5 * (d[0] * w[1] - d[1] * w[0])]
