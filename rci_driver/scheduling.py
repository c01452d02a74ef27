"""Real-time scheduling for the 1 kHz thread, and a report of what the OS allowed.

The robot's manual asks for a PREEMPT_RT kernel and real-time priority; we try, never require,
and say exactly what we got so diagnostics can show it.
"""

from __future__ import annotations

import ctypes
import fcntl
import gc
import os
import platform
import tempfile
from contextlib import contextmanager
from dataclasses import asdict, dataclass


@dataclass
class RealtimeStatus:
    kernel_realtime: bool  # /sys/kernel/realtime reads 1 (PREEMPT_RT)
    kernel_preempt: str  # PREEMPT_RT / PREEMPT / none, from uname
    fifo: bool  # SCHED_FIFO granted to the loop thread
    priority: int
    cpu: int | None  # the core the loop is pinned to, if any
    problem: str  # empty, or why something was not granted
    memory_locked: bool = False  # the process's mapped pages kept in RAM (lock_memory)

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> RealtimeStatus:
        """Back from as_dict() (the loop's process reports it so)."""
        return cls(**d)

    def granted(self) -> str:
        """What the loop got: its scheduling, the kernel, the pinning, the memory lock."""
        s = f"SCHED_FIFO {self.priority}" if self.fifo else "normal scheduling"
        s += f", kernel {'PREEMPT_RT' if self.kernel_realtime else self.kernel_preempt}"
        if self.cpu is not None:
            s += f", pinned to CPU {self.cpu}"
        if self.memory_locked:
            s += ", memory locked"
        return s

    def summary(self) -> str:
        return self.granted() + (f" ({self.problem})" if self.problem else "")


def _kernel() -> tuple[bool, str, str]:
    """(PREEMPT_RT, the kernel's preemption as the status says it, its mode: none, voluntary,
    full, lazy or unknown; "none" for a kernel built without preemption)."""
    try:
        with open("/sys/kernel/realtime") as f:
            rt = f.read().strip() == "1"
    except OSError:
        rt = False
    version = platform.version()
    if "PREEMPT_DYNAMIC" in version and not rt:
        mode, source = preempt_mode(_read("/sys/kernel/debug/sched/preempt"),
                                    _read("/proc/cmdline") or "")
        return rt, f"PREEMPT_DYNAMIC, mode {mode}{source}", mode
    preempt = next((p for p in ("PREEMPT_RT", "PREEMPT") if p in version), "none")
    return rt, preempt, "none" if preempt == "none" else "full"


def _read(path: str) -> str | None:
    try:
        with open(path) as f:
            return f.read()
    except OSError:
        return None


def preempt_mode(debugfs: str | None, cmdline: str) -> tuple[str, str]:
    """A PREEMPT_DYNAMIC kernel's mode (none/voluntary/full/lazy) and where it was read: the one
    in parentheses in debugfs (`debugfs`, often not readable), else the boot's `preempt=`
    (`cmdline`), else unknown (the build's default)."""
    if debugfs is not None:
        return next((m.strip("()") for m in debugfs.split() if m.startswith("(")), "unknown"), ""
    arg = next((a for a in cmdline.split() if a.startswith("preempt=")), None)
    if arg is not None:
        return arg.partition("=")[2], f" ({arg} on the kernel command line)"
    return "unknown", (" (/sys/kernel/debug/sched/preempt not readable; see dmesg "
                       "'Dynamic Preempt')")


def preemption_problem(mode: str) -> str:
    """Why kernel code can hold the loop's core, or "": without kernel preemption (mode "none"
    or "voluntary") a thread woken at real-time priority waits for whatever kernel code runs
    there to yield (perf sched on the 2-core VM, preempt=none: DAMON's kdamond every 0.5 s,
    0.3-1 ms, the commonest late wake-up of a loop or simulator)."""
    if mode not in ("none", "voluntary"):
        return ""
    return (f"kernel preemption {mode}: kernel code on the loop's core keeps it until it "
            "yields; boot with preempt=full or a PREEMPT_RT kernel")


def make_realtime(priority: int = 80, cpu: int | None = None) -> RealtimeStatus:
    """Give the calling thread SCHED_FIFO `priority` (0 = leave it) and pin it to `cpu`.

    The first time in a process, the memory lock (lock_memory, 35-50 ms) is taken at the
    thread's own priority before the raise: at SCHED_FIFO it would hold its core from every
    other loop and simulator there (two arms, perf sched: both simulators woken 28 ms late
    behind one loop's lock while the other arm ran). So is the collector's full pass (10-12 ms):
    a loop enters gc_paused, which collects, before it calls this."""
    rt, preempt, mode = _kernel()
    problems = []
    fifo = False
    if priority > 0:
        try:
            policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            if _memory_lock is None:  # granted: the lock's first time, back at the old priority
                os.sched_setscheduler(0, policy, param)
                lock_memory()
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            fifo = True
        except OSError as e:
            problems.append(_fifo_refused(priority, e))
    pinned = None
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            pinned = cpu
        except (OSError, ValueError) as e:
            problems.append(f"affinity to CPU {cpu} refused: {e}")
    locked = False
    if fifo:
        locked, why = lock_memory()
        if not locked:
            problems.append(why)
    if not rt:
        problems.append("kernel is not PREEMPT_RT (/sys/kernel/realtime is not 1)")
        if kernel_why := preemption_problem(mode):
            problems.append(kernel_why)
    return RealtimeStatus(rt, preempt, fifo, priority if fifo else 0, pinned, "; ".join(problems),
                          locked)


_MCL_CURRENT, _MCL_ONFAULT = 1, 4  # <sys/mman.h> (Linux)
_MADV_POPULATE_READ = 22  # Linux 5.14
_memory_lock: tuple[bool, str] | None = None  # lock_memory's answer, once per process


def lock_memory() -> tuple[bool, str]:
    """Keep this process's code and anonymous memory in RAM: mlockall(MCL_CURRENT |
    MCL_ONFAULT), then every mapping of a loaded executable or library (the code and read-only
    data of Python, numpy, Pinocchio and ours) read in whole, so that none is ever read from
    disk inside a cycle (a major fault in a late answer, bench_loop in session 15: 1.7 and 2.4
    ms, a run of 3 and of 4 missed cycles; this VM pages out cold file pages, a DAMON pageout
    scheme, and a page first touched after the lock had been reclaimed before it). Anonymous
    memory is locked as it is touched, none faulted in ahead; other file mappings (a dataset a
    program has mapped, shared memory) are unlocked again, so touching them never pins
    gigabytes; what is mapped later is not locked (no MCL_FUTURE: no later allocation can fail
    on RLIMIT_MEMLOCK or pay for a lock). Called once per process, after its imports, by the
    first make_realtime that got SCHED_FIFO. (locked, why not); asked again, the first answer."""
    global _memory_lock
    if _memory_lock is None:
        libc = ctypes.CDLL(None, use_errno=True)  # the process's own symbols: libc's among them
        if libc.mlockall(_MCL_CURRENT | _MCL_ONFAULT) == 0:
            _memory_lock = (True, "")
            _code_in_data_out(libc)
        else:
            _memory_lock = (False, f"memory not locked: mlockall: "
                            f"{os.strerror(ctypes.get_errno())}; grant memlock unlimited in "
                            "/etc/security/limits.conf")
    return _memory_lock


def _code_in_data_out(libc) -> None:
    """After mlockall: read in each readable mapping of a file this process also maps
    executable (madvise MADV_POPULATE_READ; locked on fault, its pages then stay; a kernel
    without it leaves them to be locked as they are used), and unlock the mappings of every
    other file (munlock)."""
    madvise, munlock = libc.madvise, libc.munlock
    madvise.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int)
    munlock.argtypes = (ctypes.c_void_p, ctypes.c_size_t)
    with open("/proc/self/maps") as f:
        maps = [line.split(maxsplit=5) for line in f.read().splitlines()]
    files = [m for m in maps if len(m) == 6 and m[5].startswith("/")]
    code = {m[5] for m in files if "x" in m[1]}
    for span, perms, *_, path in files:
        start, end = (int(x, 16) for x in span.split("-"))
        if path not in code:
            munlock(start, end - start)
        elif perms[0] == "r":
            madvise(start, end - start, _MADV_POPULATE_READ)


def raise_thread(priority: int) -> str:
    """SCHED_FIFO `priority` for the calling thread alone: no memory lock, no pinning (for a
    thread of the node's process, e.g. the state publisher, below the loop's priority). Threads
    it starts come back to normal scheduling (SCHED_RESET_ON_FORK). '' when granted, else why
    not."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK,
                              os.sched_param(priority))
    except OSError as e:
        return _fifo_refused(priority, e)
    return ""


def _fifo_refused(priority: int, e: OSError) -> str:
    """Why SCHED_FIFO was not granted, and what grants it (make_realtime, raise_thread)."""
    return (f"SCHED_FIFO {priority} refused: {e.strerror or e}; run as root or grant rtprio in "
            "/etc/security/limits.conf")


def make_normal() -> None:
    """Return the calling thread to normal scheduling (after a loop ends)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError:
        pass


@contextmanager
def gc_paused():
    """Collect once, then keep the collector off the hot path until the block ends. Entered
    before make_realtime: the full pass (10-12 ms with numpy, Pinocchio and rclpy loaded) at
    SCHED_FIFO would hold its core from every other loop and simulator there (perf sched, two
    arms: both simulators woken 9.7 ms late behind one loop's collection)."""
    was = gc.isenabled()
    gc_settled()
    gc.disable()
    try:
        yield
    finally:
        gc.unfreeze()
        if was:
            gc.enable()


def gc_settled() -> None:
    """For a long-running process once it is set up (the node): collect, then move what is
    alive into the collector's permanent generation. A full collection then walks only what was
    made since, not rclpy's, numpy's and Pinocchio's objects (12 ms measured in the node, the
    GIL held, behind the 1 kHz publisher). The collector stays on."""
    gc.collect()
    gc.freeze()


SPIN_DIR = "/dev/shm" if os.path.isdir("/dev/shm") else tempfile.gettempdir()


def spin_slots() -> int:
    """How many loops on this machine may busy-wait at real-time priority at once: one core
    fewer than there are, so a core always stays free of spins for the simulators, the other
    loops (which then sleep) and everything else."""
    return max(0, (os.cpu_count() or 1) - 1)


class SpinClaim:
    """One of the machine's spin_slots(), held by a loop at real-time priority while it runs.

    A slot is an flock on a file in SPIN_DIR shared by every process of this machine; the
    kernel releases it when the holder closes it or dies, so a crashed loop never keeps one."""

    def __init__(self) -> None:
        self._fd: int | None = None
        self.slots = spin_slots()
        for k in range(self.slots):
            path = os.path.join(SPIN_DIR, f"rci_driver-spin-{k}.lock")
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
            except OSError:
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                continue
            self._fd = fd
            break

    @property
    def granted(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)  # closing the only descriptor drops the lock


SPIN_PRIORITY = 1  # the real-time priority a loop busy-waits at (SpinPriority)


class SpinPriority:
    """The loop's priority while it busy-waits: for a late state (LoopConfig.late_spin) one
    under its own (`below` 1); in every spin with LoopConfig.spin_low (off by default) the
    lowest real-time one (`below` None). Its own again once its state has arrived, or when it
    waits asleep. Why spin_low is off: the kernel puts a woken real-time task on another core
    only where a task of lower priority runs, so a loop woken while another spins may take the
    spinner's core; but a task woken on the spinner's core then preempts it even with the
    other core idle, and the spinner waits for that core to wake (bench_loop --arms 2, idle:
    its p99 296-474 µs). A late state's spin only waits for what is late already."""

    __slots__ = ("low", "_policy", "_work", "_spin")

    def __init__(self, below: int | None = None) -> None:
        self._policy = os.sched_getscheduler(0)
        work = os.sched_getparam(0).sched_priority
        self._work = os.sched_param(work)
        spin = SPIN_PRIORITY if below is None else max(work - below, SPIN_PRIORITY)
        self._spin = os.sched_param(spin) if work > spin else None
        self.low = False

    def lower(self) -> None:
        """At the start of a spin (a syscall, 7-11 µs on the 2-core VM: before the state)."""
        if not self.low and self._spin is not None:
            try:
                os.sched_setscheduler(0, self._policy, self._spin)
            except OSError:
                return
            self.low = True

    def restore(self) -> None:
        """Once the state is there: the loop's own priority for the cycle's work and its sleep
        (a microsecond more in the response, so that nothing of lower priority than the loop's
        own can delay the send)."""
        if self.low:
            self.low = False
            try:
                os.sched_setscheduler(0, self._policy, self._work)
            except OSError:
                pass


def host_steal_s() -> float:
    """Time the hypervisor ran something else while this VM wanted a CPU (/proc/stat steal):
    what benchmarks and timing-sensitive tests report, or discount, as the host's."""
    try:
        with open("/proc/stat") as f:
            return int(f.readline().split()[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def at_realtime_priority() -> bool:
    """The calling thread runs SCHED_FIFO or SCHED_RR (a busy-wait there starves others)."""
    return os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR)
