"""The host's vCPU freezes: when the hypervisor stops a CPU of this VM, and for how long; and how
many of a run's missed cycles fell at one.

A spinner per CPU (a `python -S` process pinned to it, normal priority) reads the clock in a tight
loop. A gap over GAP_US in which its own wait on the guest's run queue (/proc/self/schedstat)
grew by less than half the gap was not the guest's scheduling: the vCPU itself did not run (the
hypervisor's; /proc/stat counts it as steal). What it found here (session 25, idle machine, 30 s
on both CPUs): 21 freezes over 300 µs, every one 1.19-1.22 ms long, each on one CPU (9 and 12),
all at the same place of a 100 ms grid (76.9-77.0 ms, drifting by about 0.35 ms a minute against
this machine's clock), in 21 of its 300 slots; everything else the spinners saw under 300 µs.
Longer ones (2.2-11 ms) end where those end; a busy host adds others off the grid. A
client whose CPU freezes for 1.2 ms while a state waits for its answer misses that cycle, and so
does the simulator when its own CPU freezes at its tick; the echo baseline as much as the loop.
Whether a freeze costs a cycle depends on where the simulator's 1 ms ticks fall against the
freeze (one run's ticks keep their place: it varies from run to run, not within one). Three
series of every bench (session 25): 217 of the node's 227 missed cycles fell at a slot, 298 of
the echo baselines' 477, where 4 % would by chance.

`probe()` measures; `at_freezes()` counts the missed cycles (the simulator's `misses` log, on the
same monotonic clock) that fell within WINDOW_S of a slot's end, the grid's place taken from a
probe before and one after the run and drifting linearly in between; each bench prints its
probes and logs as one data line, which `--reanalyze` reads back.

    .venv/bin/python bench/host_freezes.py [--seconds 30]
    .venv/bin/python bench/host_freezes.py --reanalyze <a bench's output>
"""

from __future__ import annotations

import argparse
import cmath
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

GAP_US = 300.0  # a clock gap this long is a stall (the guest's or the host's)
FREEZE_US = 1000.0  # a host stall this long costs a 1 ms cycle
GRID_S = 0.1  # the freezes' period measured here
GRID_AGREE_S = 0.0003  # freezes whose ends are this close keep one place in the grid
# a missed cycle whose wake-up is this far from a slot's end fell at its freeze: a client frozen
# while a state waits misses at a tick inside the freeze; a simulator frozen at its tick misses
# at the late tick or the one after
WINDOW_S = (-0.0025, 0.0015)

_SPIN = r"""
import os, sys, time, json
cpu, seconds, gap = int(sys.argv[1]), float(sys.argv[2]), int(float(sys.argv[3]) * 1000)
os.sched_setaffinity(0, {cpu})
fd = os.open("/proc/self/schedstat", os.O_RDONLY)
def waited():
    return int(os.pread(fd, 100, 0).split()[1])
now = time.monotonic_ns
t = now()
end = t + int(seconds * 1e9)
w0 = waited()
out = []
while t < end:
    u = now()
    if u - t > gap:
        w = waited()
        out.append((t, u - t, w - w0))
        w0 = w
        u = now()
    t = u
print(json.dumps(out))
"""


@dataclass
class Probe:
    start: float  # time.monotonic()
    end: float
    freezes: list[tuple[int, float, float]] = field(default_factory=list)  # (cpu, t, s): host
    guest_stalls: int = 0  # gaps the spinner spent on the guest's run queue (other tasks)
    cpus: tuple[int, ...] = ()

    def long(self) -> list[tuple[int, float, float]]:
        return [f for f in self.freezes if f[2] * 1e6 >= FREEZE_US]

    def grid_phase(self) -> float | None:
        """Where the freezes end in the GRID_S grid (s, 0..GRID_S), when they keep one place:
        the ends (a 2.2 ms freeze starts a ms before a 1.2 ms one and ends with it) of at least
        three over FREEZE_US and a third of them, or of four, within GRID_AGREE_S of each other
        (a busy host adds freezes off the grid), their circular mean; else None."""
        ends = [(t + d) % GRID_S for _, t, d in self.long()]

        def apart(a: float, b: float) -> float:
            return abs((a - b + GRID_S / 2) % GRID_S - GRID_S / 2)

        best: list[float] = []
        for e in ends:  # the largest group that agrees
            group = [x for x in ends if apart(x, e) <= GRID_AGREE_S]
            if len(group) > len(best):
                best = group
        if len(best) < 3 or (len(best) < len(ends) / 3 and len(best) < 4):
            return None  # (four random ones within 0.6 ms of 100: under 1 % for 23 of them)
        mean = sum(cmath.exp(2j * math.pi * x / GRID_S) for x in best)
        return (cmath.phase(mean) / (2 * math.pi) % 1.0) * GRID_S

    def summary(self) -> str:
        secs = self.end - self.start
        lg = self.long()
        per = {c: sum(1 for f in lg if f[0] == c) for c in self.cpus}
        ms = sorted(f[2] * 1e3 for f in lg)
        size = f"{ms[0]:.2f}-{ms[-1]:.2f} ms" if ms else "-"
        ph = self.grid_phase()
        where = (f"ending every {GRID_S * 1e3:.0f} ms at {ph * 1e3:.1f} ms of the grid"
                 if ph is not None else "no common grid")
        short = len(self.freezes) - len(lg)
        return (f"{len(lg)} vCPU freezes >= {FREEZE_US / 1e3:.0f} ms in {secs:.0f} s "
                f"({', '.join(f'cpu{c} {n}' for c, n in per.items())}), {size}, {where}; "
                f"{short} shorter ones over {GAP_US:.0f} us; {self.guest_stalls} stalls of the "
                f"guest's own scheduling")


def probe(seconds: float = 10.0, cpus: tuple[int, ...] | None = None) -> Probe:
    """Spin `seconds` on each CPU of this process's affinity at once (nothing else should run)."""
    cpus = tuple(sorted(os.sched_getaffinity(0))) if cpus is None else cpus
    start = time.monotonic()
    procs = [subprocess.Popen([sys.executable, "-S", "-c", _SPIN, str(c), str(seconds),
                               str(GAP_US)], stdout=subprocess.PIPE, text=True) for c in cpus]
    p = Probe(start, 0.0, cpus=cpus)
    for c, proc in zip(cpus, procs):
        out, _ = proc.communicate(timeout=seconds + 30)
        for t, gap, waited in json.loads(out):
            if waited < gap / 2:
                p.freezes.append((c, t / 1e9, gap / 1e9))
            else:
                p.guest_stalls += 1
    p.end = time.monotonic()
    p.freezes.sort(key=lambda f: f[1])
    return p


def grid(before: Probe, after: Probe) -> Callable[[float], float] | None:
    """The grid's place as a function of time: the two probes' places (each found once), the
    drift between them linear; None when neither found one."""
    a, b = before.grid_phase(), after.grid_phase()
    if a is None or b is None:
        one = a if b is None else b
        return None if one is None else lambda t: one
    ta, tb = (before.start + before.end) / 2, (after.start + after.end) / 2
    drift = (b - a + GRID_S / 2) % GRID_S - GRID_S / 2  # the short way round
    return lambda t: (a + (0.0 if tb == ta else (t - ta) / (tb - ta)) * drift) % GRID_S


def at_freezes(misses: list, before: Probe, after: Probe) -> tuple[int, int] | None:
    """(missed cycles within WINDOW_S of a slot's end in the freeze grid, all missed cycles), or
    None without a grid. By chance (WINDOW_S[1] - WINDOW_S[0]) / GRID_S of them would be."""
    place = grid(before, after)
    if place is None:
        return None
    near = 0
    for t, _cause in misses:
        ph = place(t)
        d = (t - ph + GRID_S / 2) % GRID_S - GRID_S / 2  # from the nearest slot
        near += WINDOW_S[0] <= d <= WINDOW_S[1]
    return near, len(misses)


def chance() -> float:
    return (WINDOW_S[1] - WINDOW_S[0]) / GRID_S


DATA = "host freeze data: "  # the line that carries the probes and the logs (--reanalyze)


def report_lines(runs: list[tuple[str, dict]], before: Probe, after: Probe,
                 data: bool = True) -> list[str]:
    """A line per run ({"misses": the simulator's log, "missed", "armed": cycles counted}): how
    many of its missed cycles fell at a freeze, and its success without them; last (`data`)
    the probes and the logs as one JSON line, to analyse again (--reanalyze)."""
    lines = [f"host before: {before.summary()}", f"host after:  {after.summary()}"]
    window = f"{WINDOW_S[0] * 1e3:+.1f}..{WINDOW_S[1] * 1e3:+.1f} ms"
    for name, fig in runs:
        got = at_freezes(fig["misses"], before, after)
        if got is None:
            lines.append(f"at host freezes, {name}: no freeze grid to set its misses beside")
            continue
        near, logged = got
        armed = max(fig["armed"], 1)
        rest = fig["missed"] - near
        lines.append(f"at host freezes, {name}: {near} of its {fig['missed']} missed cycles "
                     f"({logged} logged) fell within {window} of a freeze slot's end ("
                     f"{chance() * 100:.0f} % would by chance); the other {rest}: success "
                     f"{(1 - rest / armed) * 100:.3f} %")
    if data:
        keep = ("misses", "missed", "armed")
        lines.append(DATA + json.dumps({
            "probes": [asdict(before), asdict(after)],
            "runs": [[name, {k: fig[k] for k in keep}] for name, fig in runs]}))
    return lines


def reanalyze(path: str) -> None:
    """Print the freeze lines again from a bench's output (its DATA lines)."""
    with open(path) as f:
        for line in f:
            if line.startswith(DATA):
                d = json.loads(line[len(DATA):])
                before, after = (Probe(**{**p, "freezes": [tuple(x) for x in p["freezes"]],
                                          "cpus": tuple(p["cpus"])}) for p in d["probes"])
                for out in report_lines([(n, r) for n, r in d["runs"]], before, after, False):
                    print(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--reanalyze", metavar="OUTPUT",
                    help="a bench's output: print its freeze lines again from its data line")
    args = ap.parse_args()
    if args.reanalyze:
        reanalyze(args.reanalyze)
        return
    p = probe(args.seconds)
    print(f"host: {p.summary()}")
    for c, t, s in p.freezes:
        end = (t + s) % GRID_S * 1e3
        print(f"  cpu{c} at {t:.6f} s: {s * 1e6:.0f} us, ending at {end:5.1f} ms of the grid")


if __name__ == "__main__":
    main()
