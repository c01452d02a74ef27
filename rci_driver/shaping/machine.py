"""The rate limiter both position shapers share: a pass / merge / chase / hold machine.

Per cycle (joint and Cartesian): clamp into the soft joint limits -> first-order low-pass (as
the vendor client; 1000 Hz = off) -> this jerk-limited rate limiter -> send.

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
"""

from __future__ import annotations

import numpy as np
from ruckig import ControlInterface, RuckigError, Synchronization

from rci_driver.motion import make_ruckig
from rci_driver.shaping.differences import FiniteDifferences, LimitUsage, check_cycles, timing

RHO_MAX = 0.75  # merge only while the target stream uses at most this share of the limits
RHO_FLOOR = 0.05  # the share of the budget always left to the stream while merging
RHO_STATIC = 1e-3  # below this the target counts as standing still (chase handles that best)
MERGE_AFTER = 10  # cycles of a feasible moving target before merging
IRREGULAR = 30  # cycles after a lost state during which chase/hold samples are verified too
REST = 1e-12  # command change per cycle (rad, m) below which the output is at rest
MODES = ("pass", "merge", "chase", "hold")
PASS, MERGE, CHASE, HOLD = range(4)  # indices into MODES


class ShapingMachine(FiniteDifferences):
    """The pass / merge / chase / hold machine (the module docstring) on m coordinates.

    A subclass writes the target's coordinates into _xh[3] and the pass candidate into _hist[3],
    then calls _decide(); it supplies the geometry through the _g_* hooks.
    """

    def __init__(self, h: float, m: int, usage: LimitUsage, rv, ra, rj, hold_sync, vstep,
                 box) -> None:
        self._h, self._m = h, m
        self._box = np.stack([box[0], box[0], box[1], box[2]])  # per coordinate (v, vc, a, j)
        self._stale = False  # the chase profile no longer matches the commands sent
        self._irregular = IRREGULAR  # cycles since the spacing of the commands was uneven
        self._usage = usage
        self._k1 = self._k2 = self._k0 = 1  # cycles between the history rows, and to this one
        self._uniform = self._K, self._E = timing(h, 1, 1, 1)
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
        self._mode = PASS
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
        self._mode, self._feasible, self._synced, self._ready = PASS, 0, 3, True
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
            self._K, self._E = timing(self._h, k0, self._k1, self._k2)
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
            self._mode = PASS
            self._synced = synced + 1
        elif not self._merge_step():
            if self._mode == MERGE:
                self._feasible = 0
            self._chase_step()
        self._commit()

    def _hold(self) -> None:
        otg, inp, out = self._chase
        if self._mode not in (CHASE, HOLD) or self._stale:
            self._g_chase_seed(inp)
        if self._mode != HOLD:
            self._brake(inp)
        self._run(otg, inp, out)
        self._mode, self._feasible, self._synced = HOLD, 0, 0
        self._commit()

    def _commit(self) -> None:
        self._g_output()
        self._hist[:3] = self._hist[1:]
        self._k2, self._k1 = self._k1, self._k0
        self._g_shifted()

    def _could_pass(self) -> bool:
        """Cheap necessary condition for pass: the target is within one full-speed cycle of the
        last command (saves the full check while chase or merge is still far from it)."""
        if self._mode == PASS:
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
        if self._mode not in (CHASE, HOLD) or self._stale:
            self._g_chase_seed(inp)
        if inp.control_interface != ControlInterface.Position:
            inp.control_interface = ControlInterface.Position
            inp.synchronization = Synchronization.Phase
            inp.target_velocity = self._zero
            inp.target_acceleration = self._zero
        self._g_chase_target(inp)
        self._run(otg, inp, out)
        self._mode = CHASE

    def _merge_step(self) -> bool:
        """Try target + d, d -> 0 within the budget the stream leaves; True if that was safe."""
        rho = self._usage(self._xh, self._K)
        if RHO_STATIC <= rho <= RHO_MAX:
            self._feasible += 1
        elif rho > RHO_MAX:
            self._feasible = 0
        otg, inp, out = self._merge
        want = max(RHO_FLOOR, 2.0 * rho)
        if self._mode == MERGE and rho <= self._rho_allowed:
            if want <= self._rho_allowed / 2.0:  # the stream slowed down: give d more budget
                self._set_budget(inp, want)
        elif self._mode != MERGE and self._feasible >= MERGE_AFTER:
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
            self._mode = MERGE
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
