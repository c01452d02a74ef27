"""JointShaper's steady pass in plain floats: the shaping work of a 1 kHz cycle in the common
case, without numpy calls."""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from rci_driver.numeric import ramp_weights
from rci_driver.shaping.differences import timing

if TYPE_CHECKING:
    from rci_driver.shaping.joint import JointShaper


@lru_cache(maxsize=64)
def uneven_terms(h: float, gain: float | None, k0: int, k1: int, k2: int) -> tuple:
    """The stencils of one uneven spacing as floats, rows v, vc, a, j, each (c3, c2, c1, c0)
    on [p3, p2, p1, p0] (differences.stencils), and the low-pass's ramp over k0 cycles
    ((w_y, w_r, w_d), numeric.ramp_weights; None: k0 == 1 or no low-pass)."""
    rows = tuple(tuple(r) for r in timing(h, k0, k1, k2)[0].tolist())
    ramp = ramp_weights(gain, k0) if gain is not None and k0 != 1 else None
    return rows, ramp


class PassStream:
    """JointShaper's steady state in plain floats: while a stream passes unchanged every cycle,
    clamp, low-pass and the finite-difference check of LimitUsage run here on Python lists. On a
    virtual CPU that halted between cycles its caches are cold, and there a few dozen float
    operations cost about a third of the two dozen numpy calls of the general path. The numpy
    state is written back (flush) only when the general path or a reader needs it.

    The decision is the general path's (test_shaping checks that they agree): pass when every
    coordinate's v, vc, a, j, vc + a^2/2j and distance from the soft-limit middle are inside.
    Over an uneven spacing (a lost state, and the two cycles after it) the same check runs on
    that spacing's stencils (uneven_terms): three cycles after every stall of the host went
    through the general path, 54 µs a cycle warm here (15 in floats) and 150-650 µs cold."""

    def __init__(self, shaper: JointShaper) -> None:
        s = shaper
        n = s._n
        self.n = n
        self.lo, self.hi = s.q_min.tolist(), s.q_max.tolist()
        u = s._check
        h = s._h
        # LimitUsage's shares, each <= 1, rewritten on the differences d0 = x - p1, d1 = p1 - p2,
        # d2 = p2 - p3 (one cycle apart), so that no per-coordinate 1/h scaling is left:
        #   |v0| = |d0|/h <= v             ->  |d0| <= v h
        #   vc = |v0 + a0 h/2| = |d0 + (d0 - d1)/2|/h <= v
        #   |a0| = |d0 - d1|/h^2 <= a      ->  |e| <= a h^2,  e = d0 - d1
        #   |j| = |e - d1 + d2|/h^3 <= j
        #   vc + a0^2/2jb <= v             ->  h vc + e^2 (1/2jb)/h^3 <= v h
        v, vc, a, j, vr = (1.0 / u.ilim[r] for r in range(5))
        self.limits = list(zip(
            self.lo, self.hi, (v * h).tolist(), (vc * h).tolist(), (a * h * h).tolist(),
            (j * h ** 3).tolist(), (u.i2j / h ** 3).tolist(), (vr * h).tolist(),
            u.mid.tolist(), u.ilim[5].tolist()))
        # the same limits for any spacing: 1/v, 1/a, 1/j, 1/(2 jb), mid, 1/half (LimitUsage's)
        self.ilimits = list(zip(
            self.lo, self.hi, u.ilim[0].tolist(), u.ilim[2].tolist(), u.ilim[3].tolist(),
            u.i2j.tolist(), u.mid.tolist(), u.ilim[5].tolist()))
        self.h = h
        self.gain = s._gain
        self.rows: list[list[float]] | None = None  # the last 4 targets, oldest first, or None
        self._spare = [0.0] * n  # the next command's list (the oldest row, recycled)
        self._dry = [0.0] * n  # warm(): computed, never kept
        self.last_x: list[float] | None = None  # the last target (before clamp and filter)
        self._xr: list[float] | None = None  # the filter's last input when start() was called
        self._x: list[float] | None = None  # propose()'s target, for accept()

    def start(self, xh: np.ndarray, xr: np.ndarray) -> None:
        self.rows = xh.tolist()
        self.last_x = None
        self._xr = xr.tolist()

    def propose(self, q_target, keep: bool = True, k0: int = 1, k1: int = 1,
                k2: int = 1) -> list[float] | None:
        """The next command if the target passes unchanged (None: nothing changed), k0 cycles
        after the last, whose rows were k1 and k2 apart. The command is computed into the list
        accept() keeps (keep=False: a scratch list, nothing kept: warm(), the code and data
        made hot); the history moves on only with accept()."""
        if isinstance(q_target, np.ndarray):
            if q_target.shape != (self.n,):
                return None
            x = q_target.tolist()  # a list of our own
        elif isinstance(q_target, (list, tuple)) and len(q_target) == self.n:
            x = q_target
            if keep:
                x = list(x)  # kept as the filter's last input: the caller may change theirs
        else:
            return None
        try:
            total = sum(x)
        except TypeError:
            return None
        if total - total != 0.0:  # NaN or inf somewhere: the general path names it
            return None
        if k0 != 1 or k1 != 1 or k2 != 1:
            c = self._uneven(x, keep, k0, k1, k2)
            if c is not None and keep:
                self._x = x
            return c
        rows, gain = self.rows, self.gain
        p3, p2, p1 = rows[1], rows[2], rows[3]
        c = self._spare if keep else self._dry
        i = 0
        for xi, q1, q2, q3, (lo, hi, lv, lvc, la, lj, k, lvr, mid, inear) in zip(
                x, p1, p2, p3, self.limits):
            if xi < lo:
                xi = lo
            elif xi > hi:
                xi = hi
            if gain is not None:
                xi = q1 + (xi - q1) * gain
            c[i] = xi
            i += 1
            d0 = xi - q1
            d1 = q1 - q2
            e = d0 - d1
            vc = abs(d0 + 0.5 * e)
            # each share of its limit at most 1 (written as comparisons: no max() call)
            if not (-lv <= d0 <= lv and vc <= lvc and -la <= e <= la
                    and -lj <= e - d1 + q2 - q3 <= lj and vc + e * e * k <= lvr
                    and abs(xi - mid) * inear <= 1.0):
                return None
        if keep:
            self._x = x
        return c

    def _uneven(self, x: list[float], keep: bool, k0: int, k1: int,
                k2: int) -> list[float] | None:
        """propose() over an uneven spacing: clamp, the low-pass (ramped over k0 cycles when
        k0 > 1, as the general path), then LimitUsage's shares on that spacing's stencils, in
        its order of operations."""
        stencil, ramp = uneven_terms(self.h, self.gain, k0, k1, k2)
        (v3, v2, v1, v0), (w3, w2, w1, w0), (a3, a2, a1, a0), (j3, j2, j1, j0) = stencil
        rows, gain = self.rows, self.gain
        p3, p2, p1 = rows[1], rows[2], rows[3]
        xr = self.last_x if self.last_x is not None else self._xr
        c = self._spare if keep else self._dry
        i = 0
        for xi, q1, q2, q3, r, (lo, hi, iv, ia, ij, i2j, mid, inear) in zip(
                x, p1, p2, p3, xr, self.ilimits):
            if xi < lo:
                xi = lo
            elif xi > hi:
                xi = hi
            if ramp is not None:
                if r < lo:
                    r = lo
                elif r > hi:
                    r = hi
                xi = q1 * ramp[0] + (xi - r) * ramp[2] + ramp[1] * r
            elif gain is not None:
                xi = q1 + (xi - q1) * gain
            c[i] = xi
            i += 1
            fv = abs(v3 * q3 + v2 * q2 + v1 * q1 + v0 * xi)
            fw = abs(w3 * q3 + w2 * q2 + w1 * q1 + w0 * xi)
            fa = abs(a3 * q3 + a2 * q2 + a1 * q1 + a0 * xi)
            fj = abs(j3 * q3 + j2 * q2 + j1 * q1 + j0 * xi)
            if not (fv * iv <= 1.0 and fw * iv <= 1.0 and fa * ia <= 1.0 and fj * ij <= 1.0
                    and (fa * fa * i2j + fw) * iv <= 1.0 and abs(xi - mid) * inear <= 1.0):
                return None
        return c

    def accept(self) -> None:
        """Keep the command of the last propose(keep=True) as sent: the history moves on."""
        rows, c = self.rows, self._spare
        self._spare = rows[0]
        rows[0], rows[1], rows[2], rows[3] = rows[1], rows[2], rows[3], c
        self.last_x = self._x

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
