"""JointShaper's steady pass in plain floats: the shaping work of a 1 kHz cycle in the common
case, without numpy calls."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from rci_driver.shaping.joint import JointShaper


class PassStream:
    """JointShaper's steady state in plain floats: while a stream passes unchanged every cycle,
    clamp, low-pass and the finite-difference check of LimitUsage run here on Python lists. On a
    virtual CPU that halted between cycles its caches are cold, and there a few dozen float
    operations cost about a third of the two dozen numpy calls of the general path. The numpy
    state is written back (flush) only when the general path or a reader needs it.

    The decision is the general path's (test_shaping checks that they agree): pass when every
    coordinate's v, vc, a, j, vc + a^2/2j and distance from the soft-limit middle are inside."""

    def __init__(self, shaper: JointShaper) -> None:
        s = shaper
        n = s._n
        self.n = n
        self.lo, self.hi = s.q_min.tolist(), s.q_max.tolist()
        u = s._check
        self.iv, self.ivc, self.ia, self.ij, self.ivr = (u.ilim[r].tolist() for r in range(5))
        self.inear = u.ilim[5].tolist()
        self.mid = u.mid.tolist()
        self.i2j = u.i2j.tolist()
        self.ih = 1.0 / s._h
        self.gain = s._gain
        self.rows: list[list[float]] | None = None  # the last 4 targets, oldest first, or None
        self._spare = [0.0] * n  # the next command's list (the oldest row, recycled)
        self._dry = [0.0] * n  # warm(): computed, never kept
        self.last_x: list[float] | None = None  # the last target (before clamp and filter)

    def start(self, xh: np.ndarray) -> None:
        self.rows = xh.tolist()
        self.last_x = None

    def step(self, q_target, commit: bool = True) -> list[float] | None:
        """The next command if the target passes unchanged; None (nothing changed) if not.
        The list returned is the shaper's own (valid until the 4th next step). commit=False:
        the same work without keeping anything (warm(): the code and data made hot)."""
        if isinstance(q_target, np.ndarray):
            if q_target.shape != (self.n,):
                return None
            x = q_target.tolist()  # a list of our own
        elif isinstance(q_target, (list, tuple)) and len(q_target) == self.n:
            x = q_target
            if commit:
                x = list(x)  # kept as the filter's last input: the caller may change theirs
        else:
            return None
        try:
            total = sum(x)
        except TypeError:
            return None
        if total - total != 0.0:  # NaN or inf somewhere: the general path names it
            return None
        rows, ih, gain = self.rows, self.ih, self.gain
        p3, p2, p1 = rows[1], rows[2], rows[3]
        lo, hi, mid = self.lo, self.hi, self.mid
        iv, ivc, ia, ij, ivr, inear, i2j = (self.iv, self.ivc, self.ia, self.ij, self.ivr,
                                           self.inear, self.i2j)
        c = self._spare if commit else self._dry
        for i in range(self.n):
            xi = x[i]
            if xi < lo[i]:
                xi = lo[i]
            elif xi > hi[i]:
                xi = hi[i]
            q1 = p1[i]
            if gain is not None:
                xi = q1 + (xi - q1) * gain
            c[i] = xi
            v0 = (xi - q1) * ih
            v1 = (q1 - p2[i]) * ih
            a0 = (v0 - v1) * ih
            j = (a0 - (v1 - (p2[i] - p3[i]) * ih) * ih) * ih
            vc = abs(v0 + a0 * 0.5 / ih)
            # each share of its limit at most 1 (written as comparisons: no max() call)
            if not (abs(v0) * iv[i] <= 1.0 and vc * ivc[i] <= 1.0 and abs(a0) * ia[i] <= 1.0
                    and abs(j) * ij[i] <= 1.0 and (vc + a0 * a0 * i2j[i]) * ivr[i] <= 1.0
                    and abs(xi - mid[i]) * inear[i] <= 1.0):
                return None
        if commit:
            self._spare = rows[0]
            rows[0], rows[1], rows[2], rows[3] = p3, p2, p1, c
            self.last_x = x
        return c

    def flush(self, s: JointShaper) -> None:
        """Write the lists back into the shaper's arrays (the state the general path expects
        after a pass: commands == targets, filter at the last one)."""
        rows, self.rows = self.rows, None
        s._xh[:] = rows
        s._hist[:3] = rows[1:]
        s._hist[3] = rows[3]
        s._xf[:] = rows[3]
        if self.last_x is not None:  # the filter's last input: the last target, clamped
            np.minimum(np.maximum(self.last_x, s.q_min, out=s._xr), s.q_max, out=s._xr)
            self.last_x = None
