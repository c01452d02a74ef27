"""Joint position commands: clamp into the soft limits, low-pass, then the rate limiter
(ShapingMachine); the steady pass runs on floats (PassStream) unless FAST_PASS is off."""

from __future__ import annotations

import numpy as np
from ruckig import Synchronization

from rci_driver.motion import as_vector, joint_limits, soft_limits
from rci_driver.numeric import lowpass_gain, ramp_weights
from rci_driver.shaping.config import ShapingConfig, ShapingError
from rci_driver.shaping.differences import MAX_CYCLES, LimitUsage, stop_offset
from rci_driver.shaping.fastpath import PassStream
from rci_driver.shaping.machine import PASS, REST, ShapingMachine
from rci_driver.spec import RobotSpec

FAST_PASS = True  # the steady pass on floats (PassStream); False: the numpy path only


class JointShaper(ShapingMachine):
    """Clamp, low-pass and jerk-limit joint position commands (rci_driver.shaping.machine)."""

    def __init__(self, spec: RobotSpec, config: ShapingConfig | None = None) -> None:
        config = config or ShapingConfig()
        n, h = spec.n, spec.cycle_time
        self._spec, self.config, self._n = spec, config, n
        lo, hi = soft_limits(spec, config.soft_limit_margin_rad)
        if config.q_min is not None:
            lo = np.maximum(lo, as_vector(config.q_min, n, "ShapingConfig.q_min"))
        if config.q_max is not None:
            hi = np.minimum(hi, as_vector(config.q_max, n, "ShapingConfig.q_max"))
        if (lo >= hi).any():
            i = int(np.flatnonzero(lo >= hi)[0])
            raise ValueError(f"joint {i + 1}: soft limits [{lo[i]:.6f}, {hi[i]:.6f}] rad are empty")
        self.q_min, self.q_max = lo, hi
        self.max_velocity, self.max_acceleration, self.max_jerk = v, a, j = joint_limits(
            spec, 1.0, config.margin)
        self.profile_jerk = jp = j * config.jerk_share  # what chase, merge and hold use
        super().__init__(h, n, LimitUsage(h, v, a, j, n, brake_jerk=jp), v, a, jp,
                         Synchronization.No, v * h, (v, a, j))
        self._gain = lowpass_gain(config.cutoff_hz, h)
        reach = stop_offset(v, a, a, jp) + v * h  # farther from a limit: always stoppable
        self._check = LimitUsage(h, v, a, j, n, brake_jerk=jp,
                                 near=((lo + hi) / 2.0, (hi - lo) / 2.0 - reach))
        self._xf = np.zeros(n)  # low-pass state
        self._xr = np.zeros(n)  # the low-pass's last input (the clamped target)
        self._tmp = np.zeros(n)
        self._out = np.zeros(n)
        self._fast = PassStream(self)
        self.proposal: list[float] | None = None  # propose()'s command, until accepted or void

    def reset(self, q) -> None:
        """Seed with the measured position: at rest there, target there, filter there."""
        q = as_vector(q, self._n, "q", ShapingError)
        self._fast.rows = None
        self.proposal = None
        self._hist[:] = q
        self._xh[:] = q
        self._xf[:] = q
        self._xr[:] = q
        self._out[:] = q
        self._restart()

    def _flush(self) -> None:
        self.proposal = None
        if self._fast.rows is not None:
            self._fast.flush(self)

    @property
    def position(self) -> np.ndarray:
        """The last command sent."""
        self._flush()
        return self._hist[2].copy()

    @property
    def velocity(self) -> np.ndarray:
        self._flush()
        return super().velocity

    @property
    def acceleration(self) -> np.ndarray:
        self._flush()
        return super().acceleration

    def at_rest(self) -> bool:
        rows = self._fast.rows
        if rows is None:
            return super().at_rest()
        # the steady pass's own rows (the last three commands are rows 1..3): no flush, so
        # that a settling motion stays in the steady pass from one cycle to the next
        for u0, u1, u2 in zip(rows[1], rows[2], rows[3]):
            if abs(u2 - u1) > REST or abs(u1 - u0) > REST:
                return False
        return True

    def shape(self, q_target, cycles: int = 1) -> np.ndarray:
        """The command to send this cycle for q_target (a reused buffer, valid until next call).

        cycles: RCI cycles since the last command (message_id - the last answered id; more than
        1 after a lost state), since the controller differentiates over that time."""
        c = self._fast_step(q_target, cycles)
        if c is None:
            return self._general(q_target, cycles)
        self._out[:] = c
        return self._out

    def shape_values(self, q_target, cycles: int = 1):
        """shape() for a caller that packs the floats itself (the real-time loop): in the
        steady pass a list of floats (the shaper's own, valid until the next call; no numpy on
        that path), else the reused array. Either holds the n joint positions to send."""
        c = self._fast_step(q_target, cycles)
        return self._general(q_target, cycles) if c is None else c

    def warm(self) -> None:
        """Run the steady pass once without keeping anything, on the last target: called while
        the loop waits for a state, so that the cycle runs on hot caches."""
        fast = self._fast
        if fast.rows is not None:
            fast.propose(fast.rows[3], False, 1, self._k1, self._k2)

    def propose(self, q_target) -> list[float] | None:
        """The next cycle's command for q_target, computed now and kept only by accept(): the
        real-time loop shapes a controller's output that does not depend on the state before
        that state arrives, and keeps it once the state is answered with it one cycle on. Only
        in the steady pass (None otherwise: shape() it when the state is there). Anything else
        done to the shaper in between voids the proposal (`proposal` is then None)."""
        return self._propose(q_target, 1)

    def _propose(self, q_target, cycles: int) -> list[float] | None:
        self.proposal = None
        if self._steady():
            fast = self._fast
            if fast.rows is None:
                fast.start(self._xh, self._xr)
            self.proposal = fast.propose(q_target, True, cycles, self._k1, self._k2)
            self._proposed_cycles = cycles
        return self.proposal

    def accept(self) -> None:
        """The proposal was sent: keep it, as shape() would have (the spacing moves on as the
        general path's _begin and _commit move it)."""
        self.proposal = None
        self._fast.accept()
        self._begin(self._proposed_cycles)
        self._k2, self._k1 = self._k1, self._k0
        self._synced += 1

    _proposed_cycles = 1

    def _steady(self) -> bool:
        return self._mode == PASS and self._synced >= 3 and FAST_PASS and self._ready

    def _fast_step(self, q_target, cycles: int) -> list[float] | None:
        """The steady pass now: propose and accept in one (None: nothing changed). Over a
        lost state too (cycles > 1); a count the general path would refuse goes there."""
        if cycles != 1 and not (type(cycles) is int and 1 < cycles <= MAX_CYCLES):
            self.proposal = None
            return None
        c = self._propose(q_target, cycles)
        if c is not None:
            self.accept()
        return c

    def _general(self, q_target, cycles: int) -> np.ndarray:
        self._check_ready("shape")
        self._flush()
        x = as_vector(q_target, self._n, "q_target", ShapingError)
        self._begin(cycles)
        xh = self._xh
        xh[:3] = xh[1:]
        c = xh[3]
        np.minimum(np.maximum(x, self.q_min, out=c), self.q_max, out=c)
        if self._gain is not None:
            if cycles == 1:
                np.subtract(c, self._xf, out=self._tmp)
                self._tmp *= self._gain
                self._xf += self._tmp
            else:  # the input ramped from the last target to this one over the lost cycles
                wy, wr, wd = ramp_weights(self._gain, self._k0)
                np.subtract(c, self._xr, out=self._tmp)
                self._tmp *= wd
                self._xf *= wy
                self._xf += self._tmp
                self._xf += wr * self._xr
            self._xr[:] = c
            c[:] = self._xf
        self._hist[3] = c
        self._decide()
        return self._out

    def hold(self, cycles: int = 1) -> np.ndarray:
        """What to send when no command came: every joint brakes to a stop as fast as the limits
        allow (jerk-limited, never a jump). Call shape() again to resume."""
        self._check_ready("hold")
        self._flush()
        self._begin(cycles)
        self._hold()
        return self._out

    # --- geometry ---------------------------------------------------------------------------
    def _g_output(self) -> None:
        self._out[:] = self._hist[3]

    def _ok(self) -> bool:
        """Is _hist[3] a safe next command: finite differences, and near a soft limit also the
        stopping distance (an upper bound for a brake from the candidate's state)?"""
        chk = self._check
        if chk(self._hist, self._K) <= 1.0:
            return True  # inside the limits and far from the soft limits
        if chk.g[:5].max() > 1.0:
            return False
        c, f = self._hist[3], chk.f  # f = (v, vc, a, j) of the candidate
        stop = c + stop_offset(f[1], f[2], self.max_acceleration, self.profile_jerk)
        return not ((stop < self.q_min).any() or (stop > self.q_max).any())

    def _g_offsets(self, out: np.ndarray) -> bool:
        np.subtract(self._hist[:3], self._xh[:3], out=out)
        return bool(out.any())

    def _g_merge_candidate(self, d) -> None:
        np.add(self._xh[3], d, out=self._hist[3])

    def _g_chase_target(self, inp) -> None:
        inp.target_position = self._xh[3].tolist()
