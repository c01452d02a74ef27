"""Idle time spent polling instead of halting: the guest's `idle=poll`, from user space.

Why: in a virtual machine without a haltpoll cpuidle driver (this one: `cpuidle` driver none), an
idle vCPU executes HLT and the host deschedules it; the interrupt or timer that wakes a loop, a
simulator or an echo then takes 0.3-1.8 ms to reach it (traced with ftrace here). With one poller
per CPU at SCHED_IDLE the vCPUs never halt: any other task preempts a poller at once (it runs
only when nothing else wants the CPU, SCHED_IDLE's weight is 3 against a normal task's 1024),
so it takes nothing but the idle time, and every core reads 100 % busy. What it trades: the host
now sees a VM that never idles and takes its vCPUs away more often (steal 2-3x that of the same
benches without it, here). Measured on this 2-vCPU VM, three series of 60 s phases with it
and three without (the same day): bench_loop's loop answered within 0.31 ms at most in 4 of
its 6 phases against 1 of 6, the two-arm bench met its targets in 8 of 12 loop phases against
1 of 12; the node with a busy process beside it missed as often with it as without. Off by default
(`realtime.idle_poll`): a robot PC with deep C-states or a laptop on battery is the user's call;
on bare metal the same effect is `/dev/cpu_dma_latency` held at 0 or the kernel's `idle=poll`.

Processes, not threads: a spinning thread would hold the GIL of the process it lives in. Each
poller runs this file as a script with `python -S` (no site, nothing of the package imported:
it starts in milliseconds and holds a few MB), pinned to its CPU, and ends within a few ms of
CPU time once its parent is gone (it checks its parent between bursts of polling: a death signal,
PR_SET_PDEATHSIG, would follow the thread that started it, not the process), so a killed driver
leaves no poller behind.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

_BURST = 100_000  # empty loop turns between two checks of the parent (a few ms of CPU)


class IdlePoll:
    """One SCHED_IDLE poller per CPU this process may run on, from start() to stop()."""

    def __init__(self, cpus: set[int] | None = None) -> None:
        self.cpus = sorted(os.sched_getaffinity(0) if cpus is None else cpus)
        self.procs: list[subprocess.Popen] = []

    def start(self) -> IdlePoll:
        if not self.procs:
            parent = str(os.getpid())
            self.procs = [subprocess.Popen([sys.executable, "-S", __file__, str(cpu), parent],
                                           stdin=subprocess.DEVNULL, close_fds=True)
                          for cpu in self.cpus]
        return self

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self.procs]

    def stop(self) -> None:
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait()
        self.procs = []

    def __enter__(self) -> IdlePoll:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def _poll(cpu: int, parent: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C to the group: the parent ends it
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    while os.getppid() == parent:  # reparented once the parent is gone
        for _ in range(_BURST):
            pass


if __name__ == "__main__":
    _poll(int(sys.argv[1]), int(sys.argv[2]))
