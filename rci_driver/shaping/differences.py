"""Finite differences of the commands sent, as the controller computes them (stencils), the
share of the limits they use (LimitUsage), and a jerk-limited stop's distance (stop_offset).
The stencils for a spacing are computed once (timing); LimitUsage runs every cycle, on buffers
it allocates up front.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

MAX_CYCLES = 100_000  # cycles one call may cover


def stop_offset(v: np.ndarray, a: np.ndarray, amax: np.ndarray, jmax: np.ndarray) -> np.ndarray:
    """Signed distance (an upper bound) a jerk-limited stop from velocity v, acceleration a
    needs, with acceleration and jerk limits amax, jmax (per coordinate)."""
    s = np.where(v != 0.0, np.sign(v), np.sign(a))
    vs = np.abs(v)
    ap = np.maximum(a * s, 0.0)  # acceleration along the motion must first be taken out
    t1 = ap / jmax
    d1 = vs * t1 + ap * t1 * t1 / 2.0 - jmax * t1**3 / 6.0
    v1 = vs + ap * ap / (2.0 * jmax)
    d2 = np.where(v1 <= amax * amax / jmax, v1 * np.sqrt(v1 / jmax),
                  v1 * v1 / (2.0 * amax) + v1 * amax / (2.0 * jmax))
    return s * (d1 + d2)


def stencils(h: float, k0: int = 1, k1: int = 1, k2: int = 1) -> np.ndarray:
    """Finite differences on history rows [p3, p2, p1, p0], spaced k2, k1, k0 cycles.

    The rows (v, vc, a, j) at p0, computed as the controller does (rci_driver/sim/limits.py):
    v = dp / dt, a = dv / mean of the last two dt, j = da / mean of the last three dt (the
    divided differences: exact for samples of a polynomial of that degree, whatever the
    spacing). vc = v + a dt/2 is the velocity at p0 of the parabola through the last three.
    """
    d0, d1, d2 = k0 * h, k1 * h, k2 * h
    v0 = np.array([0.0, 0.0, -1.0, 1.0]) / d0
    v1 = np.array([0.0, -1.0, 1.0, 0.0]) / d1
    v2 = np.array([-1.0, 1.0, 0.0, 0.0]) / d2
    a0 = (v0 - v1) / ((d0 + d1) / 2.0)
    a1 = (v1 - v2) / ((d1 + d2) / 2.0)
    return np.stack([v0, v0 + a0 * d0 / 2.0, a0, (a0 - a1) / ((d0 + d1 + d2) / 3.0)])


def seeding(h: float, k1: int = 1, k2: int = 1) -> np.ndarray:
    """(p, v, a) at p1 from rows [p3, p2, p1] spaced k2, k1 cycles: the state a Ruckig profile
    must start from so that its samples continue the controller's differences (v1 = dp/dt,
    a1 = dv/mean dt) without a step: p = p1, a = a1, v = v1 + a1 dt/2 (uniform spacing: the
    parabola through the three points)."""
    d1, d2 = k1 * h, k2 * h
    v1 = np.array([0.0, -1.0, 1.0]) / d1
    v2 = np.array([-1.0, 1.0, 0.0]) / d2
    a1 = (v1 - v2) / ((d1 + d2) / 2.0)
    return np.stack([np.array([0.0, 0.0, 1.0]), v1 + a1 * d1 / 2.0, a1])


@lru_cache(maxsize=256)
def timing(h: float, k0: int, k1: int, k2: int) -> tuple[np.ndarray, np.ndarray]:
    return stencils(h, k0, k1, k2), seeding(h, k1, k2)


def check_cycles(cycles) -> int:
    """The cycles since the last command: an int >= 1 (a lost state makes it 2, ...)."""
    k = int(cycles)
    if k != cycles or not 1 <= k <= MAX_CYCLES:
        raise ValueError(f"cycles {cycles!r} must be a whole number in 1..{MAX_CYCLES}")
    return k


class LimitUsage:
    """The share of the limits a 4-sample history uses: the max over v, vc, the velocity the
    current acceleration will still add (|vc| + a^2/2j), a and j. block=None: per coordinate;
    block=k: per Euclidean norm of consecutive k-coordinate blocks (limits given per block).
    near=(mid, half): also a 6th row |p0 - mid| / half, above 1 when p0 is near a position limit
    (one max() then answers both questions in the common case)."""

    def __init__(self, h: float, v, a, j, m: int, block: int | None = None,
                 near: tuple[np.ndarray, np.ndarray] | None = None, brake_jerk=None) -> None:
        """brake_jerk: the jerk the shaper's own profiles brake with (default j)."""
        self.block = block
        g = m if block is None else m // block
        v, a, j = (np.asarray(x, dtype=float) for x in (v, a, j))
        jb = j if brake_jerk is None else np.asarray(brake_jerk, dtype=float)
        rows = [1.0 / v, 1.0 / v, 1.0 / a, 1.0 / j, 1.0 / v]
        self.mid = None
        if near is not None:
            self.mid = near[0]
            rows.append(1.0 / np.maximum(near[1], 1e-300))
        self.ilim = np.stack(rows)
        self.i2j = 1.0 / (2.0 * jb)
        self.f = np.empty((4, m))
        self.ff = np.empty((4, m))
        if block is not None:  # sums each block of squares with one matmul
            self.blocks = np.kron(np.eye(g), np.ones((block, 1)))
        self.g = np.empty((len(rows), g))

    def __call__(self, hist: np.ndarray, k: np.ndarray) -> float:
        """k: the stencils for the history's spacing (timing)."""
        f, g = self.f, self.g
        np.matmul(k, hist, out=f)
        if self.block is None:
            np.abs(f, out=g[:4])
        else:
            np.multiply(f, f, out=self.ff)
            np.matmul(self.ff, self.blocks, out=g[:4])
            np.sqrt(g[:4], out=g[:4])
        np.multiply(g[2], g[2], out=g[4])
        g[4] *= self.i2j
        g[4] += g[1]
        if self.mid is not None:
            np.subtract(hist[3], self.mid, out=g[5])
            np.abs(g[5], out=g[5])
        g *= self.ilim
        return float(g.max())


class FiniteDifferences:
    """velocity/acceleration of the last commands sent, from a history `_hist` (rows: oldest
    first), spaced `_k2`, `_k1` cycles of `_h` s, as the controller differentiates them."""

    _hist: np.ndarray
    _h: float
    _k1: int
    _k2: int

    @property
    def velocity(self) -> np.ndarray:
        """Finite-difference velocity of the commands sent, as the controller computes it
        (Cartesian: linear, then angular from the body-frame rotation increments)."""
        return (self._hist[2] - self._hist[1]) / (self._k1 * self._h)

    @property
    def acceleration(self) -> np.ndarray:
        """Finite-difference acceleration of the commands sent."""
        h, k1, k2 = self._h, self._k1, self._k2
        v1 = (self._hist[2] - self._hist[1]) / (k1 * h)
        v2 = (self._hist[1] - self._hist[0]) / (k2 * h)
        return (v1 - v2) / ((k1 + k2) * h / 2.0)
