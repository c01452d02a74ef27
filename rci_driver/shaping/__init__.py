"""Command shaping applied before every send, so no command trips the controller's limit reflexes.

The controller (rci-manual.md section 4, rci-wire.md section 7) checks every command: joint
positions against q_min/q_max, and the finite-difference velocity, acceleration and jerk of
consecutive commands against dq/ddq/dddq_max (Cartesian: dp/ddp/dddp_max, translation and
rotation), torques against tau_max and their rate against dtau_max. The shapers keep every one of
those finite differences inside `margin` x the limit whatever the caller sends, and reject
NaN/inf/wrong lengths with a ShapingError naming the field and index.

Per cycle (joint and Cartesian): clamp into the soft joint limits -> first-order low-pass (as
the vendor client; 1000 Hz = off) -> jerk-limited rate limiter -> send.

The low-pass runs BEFORE the rate limiter. The limiter is then the last stage, so the limits hold
for exactly what is sent; hold() ends exactly at rest with no filter tail; and smoothing a noisy
stream first keeps more of it in exact pass-through. (Filtering after would be safe too: a
first-order low-pass averages its input with positive weights summing to one, so it never
enlarges a finite difference. test_shaping checks that.)

The rate limiter picks one of three modes every cycle:
- pass:  the target itself is a feasible next command, so it is sent unchanged. That holds when
         every finite difference, the velocity the current acceleration will still add, and
         (joints) the stopping distance to the soft limits are inside the limits, and when the
         offset left behind by switching onto the target fades within the stream's unused
         budget. A smooth, feasible trajectory is not altered at all: no lag, no rounding.
- chase: otherwise Ruckig (online, full limits) drives the command to the target as a point goal.
         It starts from the state that continues the finite differences of the last three
         commands (the parabola through them), so they stay bounded across the switch. A step
         becomes a time-optimal S-curve. Streams that are never feasible (white noise, coarse
         staircases) are chased the same way: safe and without overshoot, but lagging by the
         braking distance.
- merge: once the target has been a feasible *moving* stream for MERGE_AFTER cycles (at most
         RHO_MAX of the limits), the command becomes target + d. Ruckig drives the offset d to
         exactly zero using the part of the budget the stream leaves unused, then pass takes
         over. A point-goal chase would trail a moving target by its braking distance forever.
Pass and merge candidates are checked by finite differences before they are sent. Chase and
hold samples are exact samples of one continuous jerk-limited profile, and on an even spacing
the finite differences of such samples cannot exceed the profile's limits.

Lost states: the controller differentiates over the time between the states the commands
answer ((id - id_prev) x cycle). shape()/hold() therefore take `cycles`, the cycles since the
last command (1 normally; message_id - last answered id after a lost state). The checks use the
controller's own formulas for that spacing, and Ruckig samples its profile that far ahead. For
IRREGULAR cycles afterwards chase samples are verified too (see _project).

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
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pinocchio as pin
from ruckig import ControlInterface, RuckigError, Synchronization

from rci_driver.motion import as_pose, as_vector, joint_limits, make_ruckig, soft_limits
from rci_driver.spec import RobotSpec

__all__ = ["CartesianShaper", "JointShaper", "ShapingConfig", "ShapingError", "TorqueShaper"]

OFF_HZ = 1000.0  # the vendor's "filter off" cut-off
RHO_MAX = 0.75  # merge only while the target stream uses at most this share of the limits
RHO_FLOOR = 0.05  # the share of the budget always left to the stream while merging
RHO_STATIC = 1e-3  # below this the target counts as standing still (chase handles that best)
MERGE_AFTER = 10  # cycles of a feasible moving target before merging
CHART_SLACK = 1e-3  # Cartesian chase: rotation limits kept this much further in (see below)
REBASE = 4096  # cycles between re-basing the Cartesian rotation sums
MAX_CYCLES = 100_000  # cycles one call may cover
IRREGULAR = 30  # cycles after a lost state during which chase/hold samples are verified too
REST = 1e-12  # command change per cycle (rad, m) below which the output is at rest
MODES = ("pass", "merge", "chase", "hold")
FAST_PASS = True  # JointShaper's steady pass on floats (_PassStream); False: numpy path only
_PASS, _MERGE, _CHASE, _HOLD = range(4)
_SQRT3 = math.sqrt(3.0)


class ShapingError(ValueError):
    """A command that cannot be shaped: NaN/inf or a wrong length; the text names field/index."""


@dataclass
class ShapingConfig:
    cutoff_hz: float = 100.0  # first-order low-pass; 1000 = off (as the vendor client)
    margin: float = 0.9  # share of each manual limit that shaping keeps to
    # share of margin x the jerk limit the shaper's own profiles (chase, merge, hold) use, as
    # headroom for a controller that estimates jerk over uneven spacing (a late command it
    # dropped) less exactly than the divided differences the simulator uses
    jerk_share: float = 1.0
    soft_limit_margin_rad: float = math.radians(1.0)  # joints kept to [q_min + m, q_max - m]
    q_min: np.ndarray | None = None  # optional tighter user soft limits (SetJointLimit)
    q_max: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cutoff_hz) and 0.0 < self.cutoff_hz <= OFF_HZ):
            raise ValueError(f"cutoff_hz {self.cutoff_hz!r} is outside (0, {OFF_HZ:g}] Hz")
        if not (math.isfinite(self.margin) and 0.0 < self.margin <= 1.0):
            raise ValueError(f"margin {self.margin!r} is outside (0, 1]")
        if not (math.isfinite(self.jerk_share) and 0.0 < self.jerk_share <= 1.0):
            raise ValueError(f"jerk_share {self.jerk_share!r} is outside (0, 1]")
        if not (math.isfinite(self.soft_limit_margin_rad) and self.soft_limit_margin_rad >= 0):
            raise ValueError(f"soft_limit_margin_rad {self.soft_limit_margin_rad!r} must be >= 0")


def _gain_over(gain: float, cycles: int) -> float:
    """The low-pass gain over `cycles` cycles of an unchanged input."""
    return 1.0 - (1.0 - gain) ** cycles


def _ramp_weights(gain: float, cycles: int) -> tuple[float, float, float]:
    """(w_y, w_r, w_d): the low-pass after `cycles` cycles whose input moved linearly from r to
    r + d (the cycles between lost states) is w_y y + w_r r + w_d d. A moving target then stays
    as smooth through a lost state as without one; with _gain_over's constant input the filter
    lag jumps there, which read as an acceleration and jerk spike and sent the shaper into
    chase and merge for tens of cycles (bench/profile_cycle.py)."""
    a = 1.0 - gain
    ak = a**cycles
    k = cycles
    # sum over j = 1..k of j a^(k-j), in closed form (k may be large)
    s = k * (1.0 - ak) / gain - a * (1.0 - k * a ** (k - 1) + (k - 1) * ak) / (gain * gain)
    return ak, 1.0 - ak, gain * s / k


def lowpass_gain(cutoff_hz: float, dt: float) -> float | None:
    """The vendor's (libfranka's) first-order gain k/(k+1), k = 2 pi f dt; None when off."""
    if cutoff_hz >= OFF_HZ:
        return None
    k = 2.0 * math.pi * cutoff_hz * dt
    return k / (k + 1.0)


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


def _stencils(h: float, k0: int = 1, k1: int = 1, k2: int = 1) -> np.ndarray:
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


def _seeding(h: float, k1: int = 1, k2: int = 1) -> np.ndarray:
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
def _timing(h: float, k0: int, k1: int, k2: int) -> tuple[np.ndarray, np.ndarray]:
    return _stencils(h, k0, k1, k2), _seeding(h, k1, k2)


def check_cycles(cycles) -> int:
    """The cycles since the last command: an int >= 1 (a lost state makes it 2, ...)."""
    k = int(cycles)
    if k != cycles or not 1 <= k <= MAX_CYCLES:
        raise ValueError(f"cycles {cycles!r} must be a whole number in 1..{MAX_CYCLES}")
    return k


class _Usage:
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
        """k: the stencils for the history's spacing (_timing)."""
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


class _FiniteDifferences:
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


class _Machine(_FiniteDifferences):
    """The pass / merge / chase / hold machine (module docstring) on m coordinates.

    A subclass writes the target's coordinates into _xh[3] and the pass candidate into _hist[3],
    then calls _decide(); it supplies the geometry through the _g_* hooks.
    """

    def __init__(self, h: float, m: int, usage: _Usage, rv, ra, rj, hold_sync, vstep,
                 box) -> None:
        self._h, self._m = h, m
        self._box = np.stack([box[0], box[0], box[1], box[2]])  # per coordinate (v, vc, a, j)
        self._stale = False  # the chase profile no longer matches the commands sent
        self._irregular = IRREGULAR  # cycles since the spacing of the commands was uneven
        self._usage = usage
        self._k1 = self._k2 = self._k0 = 1  # cycles between the history rows, and to this one
        self._uniform = self._K, self._E = _timing(h, 1, 1, 1)
        self._rlim = (np.asarray(rv, float), np.asarray(ra, float), np.asarray(rj, float))
        self._chase = make_ruckig(m, h, rv, ra, rj)
        self._merge = make_ruckig(m, h, rv, ra, rj)
        self._hold_sync = hold_sync
        self._hist = np.zeros((4, m))  # coordinates of the commands sent [u3, u2, u1] + candidate
        self._xh = np.zeros((4, m))  # coordinates of the (clamped, filtered) targets
        self._off = np.zeros((6, m))  # offset history [d3, d2, d1, 0, 0, 0]
        self._vstep = np.asarray(vstep, dtype=float)  # per coordinate: at most this per cycle
        self._tmp_m = np.zeros(m)
        self._zero = [0.0] * m
        self._mode = _PASS
        self._synced = 0  # consecutive pass cycles (3 or more: commands == targets)
        self._feasible = 0  # consecutive cycles the target was a feasible moving stream
        self._rho_allowed = RHO_MAX
        self._ready = False

    @property
    def mode(self) -> str:
        """How the last command was made: 'pass', 'merge', 'chase' or 'hold'."""
        return MODES[self._mode]

    def _restart(self) -> None:
        for otg, _, _ in (self._chase, self._merge):
            otg.reset()
        self._mode, self._feasible, self._synced, self._ready = _PASS, 0, 3, True
        self._k0 = self._k1 = self._k2 = 1
        self._K, self._E = self._uniform
        self._stale, self._irregular = False, IRREGULAR

    def _begin(self, cycles: int) -> None:
        """This command comes `cycles` after the last: pick the stencils for that spacing."""
        k0 = self._k0 = cycles if cycles == 1 else check_cycles(cycles)
        if k0 == 1 and self._k1 == 1 and self._k2 == 1:
            self._K, self._E = self._uniform
            self._irregular += 1
        else:
            self._K, self._E = _timing(self._h, k0, self._k1, self._k2)
            self._irregular = 0

    def at_rest(self) -> bool:
        """True when the last three commands were the same (zero velocity and acceleration, to
        1e-12 per cycle), as a motion must end."""
        hist = self._hist
        return (float(np.abs(hist[2] - hist[1]).max()) <= REST
                and float(np.abs(hist[1] - hist[0]).max()) <= REST)

    def _check_ready(self, what: str) -> None:
        if not self._ready:
            raise RuntimeError(f"{type(self).__name__}.{what}() before reset()")

    # --- the machine ------------------------------------------------------------------------
    def _decide(self) -> None:
        synced = self._synced
        self._synced = 0
        if self._could_pass() and self._ok() and (synced >= 3 or self._joins()):
            self._mode = _PASS
            self._synced = synced + 1
        elif not self._merge_step():
            if self._mode == _MERGE:
                self._feasible = 0
            self._chase_step()
        self._commit()

    def _hold(self) -> None:
        otg, inp, out = self._chase
        if self._mode not in (_CHASE, _HOLD) or self._stale:
            self._g_chase_seed(inp)
        if self._mode != _HOLD:
            self._brake(inp)
        self._run(otg, inp, out)
        self._mode, self._feasible, self._synced = _HOLD, 0, 0
        self._commit()

    def _commit(self) -> None:
        self._g_output()
        self._hist[:3] = self._hist[1:]
        self._k2, self._k1 = self._k1, self._k0
        self._g_shifted()

    def _could_pass(self) -> bool:
        """Cheap necessary condition for pass: the target is within one full-speed cycle of the
        last command (saves the full check while chase or merge is still far from it)."""
        if self._mode == _PASS:
            return True
        t = self._tmp_m
        np.subtract(self._hist[3], self._hist[2], out=t)
        np.abs(t, out=t)
        if self._k0 != 1:
            t /= self._k0
        return bool((t <= self._vstep).all())

    def _ok(self) -> bool:
        """Is _hist[3] a safe next command (its finite differences)?"""
        return self._usage(self._hist, self._K) <= 1.0

    def _joins(self) -> bool:
        """May the output switch to (or stay on) the target? Only if the offset left behind
        (output history minus target history) fades within the budget the stream leaves over
        the next three cycles. Otherwise the jump is feasible now but leaves a state the stream
        cannot continue from, and the modes would flip-flop."""
        off = self._off
        if not self._g_offsets(off[:3]):
            return True  # in sync: the last three commands were these targets
        k = self._K
        budget = 1.0 - self._usage(self._xh, k)
        return all(self._usage(off[i:i + 4], k) <= budget for i in range(3))

    def _seed(self, inp, rows: np.ndarray) -> None:
        """Ruckig state continuing the samples rows = [p3, p2, p1] (the parabola through them)."""
        s = self._E @ rows
        inp.current_position = s[0].tolist()
        inp.current_velocity = s[1].tolist()
        inp.current_acceleration = s[2].tolist()

    def _brake(self, inp) -> None:
        """Switch inp to a stop: velocity 0 as fast as the limits allow."""
        inp.control_interface = ControlInterface.Velocity
        inp.synchronization = self._hold_sync
        inp.target_velocity = self._zero
        inp.target_acceleration = self._zero

    def _update(self, otg, inp, out) -> None:
        """otg.update, sampling the profile _k0 cycles ahead."""
        if self._k0 == 1:
            otg.update(inp, out)
            return
        otg.delta_time = self._k0 * self._h
        try:
            otg.update(inp, out)
        finally:
            otg.delta_time = self._h

    def _run(self, otg, inp, out) -> None:
        """One chase/hold cycle into _hist[3]; on a Ruckig error brake, failing that stay put."""
        try:
            self._update(otg, inp, out)
        except RuckigError:
            try:
                self._brake(inp)
                self._update(otg, inp, out)
            except RuckigError:
                self._g_stay()
                return
        out.pass_to_input(inp)
        self._g_chase_sample(inp, out)
        self._stale = False
        if self._irregular < IRREGULAR and self._usage(self._hist, self._K) > 1.0:
            self._project()

    def _project(self) -> None:
        """Move _hist[3] into the box where every finite difference is inside its limit.

        A safeguard after lost states (checked for IRREGULAR cycles after one): the divided
        differences of exact samples of one profile stay inside its limits over any spacing,
        but a chase re-seeded across a gap starts from the parabola through uneven points.
        Each difference is affine in the new sample, so each limit is an interval per
        coordinate; they are intersected in the order jerk, acceleration, the
        velocity still to come (|vc| + |a| a_max/2j, a linear bound of |vc| + a^2/2j), vc, v,
        skipping any that no longer fits. The chase profile restarts from the commands."""
        k, hist, box = self._K, self._hist, self._box
        f = k @ hist  # rows v, vc, a, j at the current candidate p
        p = hist[3]
        c = self._box[2] / (2.0 * self._rlim[2])  # a_max / 2 j (the profiles' braking jerk)
        rows = ((f[3], k[3, 3], box[3]), (f[2], k[2, 3], box[2]),
                (f[1] + c * f[2], k[1, 3] + c * k[2, 3], box[0]),
                (f[1] - c * f[2], k[1, 3] - c * k[2, 3], box[0]),
                (f[1], k[1, 3], box[0]), (f[0], k[0, 3], box[0]))
        lo = np.full_like(p, -np.inf)
        hi = np.full_like(p, np.inf)
        for value, slope, limit in rows:  # |value + slope (x - p)| <= limit
            with np.errstate(divide="ignore", invalid="ignore"):
                e1 = p + (-limit - value) / slope
                e2 = p + (limit - value) / slope
            r_lo, r_hi = np.minimum(e1, e2), np.maximum(e1, e2)
            flat = np.abs(slope) < 1e-12  # this limit does not depend on x here
            r_lo = np.where(flat, -np.inf, r_lo)
            r_hi = np.where(flat, np.inf, r_hi)
            n_lo, n_hi = np.maximum(lo, r_lo), np.minimum(hi, r_hi)
            fits = n_lo <= n_hi
            lo = np.where(fits, n_lo, lo)
            hi = np.where(fits, n_hi, hi)
        np.minimum(np.maximum(p, lo, out=p), hi, out=p)
        self._g_moved()
        self._stale = True

    def _chase_step(self) -> None:
        otg, inp, out = self._chase
        if self._mode not in (_CHASE, _HOLD) or self._stale:
            self._g_chase_seed(inp)
        if inp.control_interface != ControlInterface.Position:
            inp.control_interface = ControlInterface.Position
            inp.synchronization = Synchronization.Phase
            inp.target_velocity = self._zero
            inp.target_acceleration = self._zero
        self._g_chase_target(inp)
        self._run(otg, inp, out)
        self._mode = _CHASE

    def _merge_step(self) -> bool:
        """Try target + d, d -> 0 within the budget the stream leaves; True if that was safe."""
        rho = self._usage(self._xh, self._K)
        if RHO_STATIC <= rho <= RHO_MAX:
            self._feasible += 1
        elif rho > RHO_MAX:
            self._feasible = 0
        otg, inp, out = self._merge
        want = max(RHO_FLOOR, 2.0 * rho)
        if self._mode == _MERGE and rho <= self._rho_allowed:
            if want <= self._rho_allowed / 2.0:  # the stream slowed down: give d more budget
                self._set_budget(inp, want)
        elif self._mode != _MERGE and self._feasible >= MERGE_AFTER:
            self._set_budget(inp, min(RHO_MAX, want))
            self._g_offsets(self._off[:3])
            self._seed(inp, self._off[:3])
            inp.target_position = self._zero
        else:
            return False
        try:
            self._update(otg, inp, out)
        except RuckigError:
            return False
        out.pass_to_input(inp)
        self._g_merge_candidate(out.new_position)
        if self._ok():
            self._mode = _MERGE
            return True
        self._feasible = 0  # wait for another run of feasible cycles before trying again
        return False

    def _set_budget(self, inp, rho_allowed: float) -> None:
        self._rho_allowed = rho_allowed
        k = 1.0 - rho_allowed
        inp.max_velocity = (self._rlim[0] * k).tolist()
        inp.max_acceleration = (self._rlim[1] * k).tolist()
        inp.max_jerk = (self._rlim[2] * k).tolist()

    # --- geometry hooks ---------------------------------------------------------------------
    def _g_output(self) -> None:
        raise NotImplementedError

    def _g_shifted(self) -> None:
        pass

    def _g_offsets(self, out: np.ndarray) -> bool:
        raise NotImplementedError

    def _g_merge_candidate(self, d) -> None:
        raise NotImplementedError

    def _g_chase_seed(self, inp) -> None:
        self._seed(inp, self._hist[:3])

    def _g_chase_target(self, inp) -> None:
        raise NotImplementedError

    def _g_chase_sample(self, inp, out) -> None:
        self._hist[3] = out.new_position

    def _g_stay(self) -> None:
        self._hist[3] = self._hist[2]

    def _g_moved(self) -> None:
        """_hist[3] was changed in coordinates (by _project)."""


class _PassStream:
    """JointShaper's steady state in plain floats: while a stream passes unchanged every cycle,
    clamp, low-pass and the finite-difference check of _Usage run here on Python lists. On a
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


class JointShaper(_Machine):
    """Clamp, low-pass and jerk-limit joint position commands (see the module docstring)."""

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
        super().__init__(h, n, _Usage(h, v, a, j, n, brake_jerk=jp), v, a, jp,
                         Synchronization.No, v * h, (v, a, j))
        self._gain = lowpass_gain(config.cutoff_hz, h)
        reach = stop_offset(v, a, a, jp) + v * h  # farther from a limit: always stoppable
        self._check = _Usage(h, v, a, j, n, near=((lo + hi) / 2.0, (hi - lo) / 2.0 - reach),
                             brake_jerk=jp)
        self._xf = np.zeros(n)  # low-pass state
        self._xr = np.zeros(n)  # the low-pass's last input (the clamped target)
        self._tmp = np.zeros(n)
        self._out = np.zeros(n)
        self._fast = _PassStream(self)

    def reset(self, q) -> None:
        """Seed with the measured position: at rest there, target there, filter there."""
        q = as_vector(q, self._n, "q", ShapingError)
        self._fast.rows = None
        self._hist[:] = q
        self._xh[:] = q
        self._xf[:] = q
        self._xr[:] = q
        self._out[:] = q
        self._restart()

    def _flush(self) -> None:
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
        self._flush()
        return super().at_rest()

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
            fast.step(fast.rows[3], commit=False)

    def _fast_step(self, q_target, cycles: int) -> list[float] | None:
        if cycles == 1 and self._mode == _PASS and self._synced >= 3 and self._k1 == 1 \
                and self._k2 == 1 and FAST_PASS and self._ready:
            fast = self._fast
            if fast.rows is None:
                fast.start(self._xh)
            c = fast.step(q_target)
            if c is not None:
                self._synced += 1
                self._irregular += 1
            return c
        return None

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
                wy, wr, wd = _ramp_weights(self._gain, self._k0)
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


def _log3(r: np.ndarray) -> np.ndarray:
    return pin.log3(r)


class CartesianShaper(_Machine):
    """Low-pass and jerk-limit TCP pose commands (4x4), translation and rotation (see module)."""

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
        usage = _Usage(h, self.max_velocity, self.max_acceleration, self.max_jerk, 6, block=3,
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
            g = self._gain if cycles == 1 else _gain_over(self._gain, self._k0)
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


class TorqueShaper(_FiniteDifferences):
    """Low-pass, clamp to tau_max*margin, rate-limit to dtau_max*margin per cycle.

    The torques are the ones sent (the robot adds gravity compensation itself), so hold()
    ramps them to zero at the rate limit.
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
            self._xf += (self._gain if k == 1 else _gain_over(self._gain, k)) * (x - self._xf)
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
