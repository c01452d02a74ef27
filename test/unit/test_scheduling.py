"""The real-time settings shared by every loop on a machine: spin slots (SpinClaim) and the
priority a loop busy-waits at (SpinPriority). Real syscalls and lock files, no sockets."""

from __future__ import annotations

import mmap
import os
import resource
import threading

import pytest

from rci_driver.scheduling import (
    SPIN_PRIORITY,
    RealtimeStatus,
    SpinClaim,
    SpinPriority,
    make_normal,
    make_realtime,
    preempt_mode,
    preemption_problem,
    spin_slots,
)

pytestmark = pytest.mark.unit


def in_thread(fn):
    """Run fn in a thread of its own (scheduling changes stay there); its result or error."""
    out: dict = {}

    def run():
        try:
            out["value"] = fn()
        except BaseException as e:  # noqa: BLE001 - handed to the test
            out["error"] = e

    t = threading.Thread(target=run)
    t.start()
    t.join(10.0)
    if "error" in out:
        raise out["error"]
    return out["value"]


def test_a_spinning_loop_runs_at_the_lowest_realtime_priority_until_its_state_arrives():
    def run():
        status = make_realtime(40)
        if not status.fifo:
            return None
        try:
            sp = SpinPriority()
            seen = [os.sched_getparam(0).sched_priority]
            sp.lower()
            sp.lower()  # once per spin, however often the warm-up asks
            seen.append(os.sched_getparam(0).sched_priority)
            low = sp.low
            sp.restore()
            seen.append(os.sched_getparam(0).sched_priority)
            sp.restore()  # nothing to restore
            seen.append(os.sched_getparam(0).sched_priority)
            return seen, low, os.sched_getscheduler(0) == os.SCHED_FIFO
        finally:
            make_normal()

    got = in_thread(run)
    if got is None:
        pytest.skip("SCHED_FIFO is not granted here")
    seen, low, fifo = got
    assert seen == [40, SPIN_PRIORITY, 40, 40] and low and fifo


def test_a_loop_at_the_spin_priority_or_below_is_left_as_it_is():
    def run():
        if not make_realtime(SPIN_PRIORITY).fifo:
            return None
        try:
            sp = SpinPriority()
            sp.lower()
            return sp.low, os.sched_getparam(0).sched_priority
        finally:
            make_normal()

    got = in_thread(run)
    if got is None:
        pytest.skip("SCHED_FIFO is not granted here")
    assert got == (False, SPIN_PRIORITY)


def test_spin_slots_are_one_fewer_than_the_cores_and_held_once_each():
    claims = [SpinClaim() for _ in range(spin_slots() + 1)]
    try:
        granted = [c.granted for c in claims]
        assert granted.count(True) <= spin_slots() == max(0, (os.cpu_count() or 1) - 1)
        assert not granted[-1]  # one more than there are slots: refused
        held = next((c for c in claims if c.granted), None)
        if held is not None:
            held.release()
            again = SpinClaim()  # a released slot is free for the next loop
            assert again.granted
            again.release()
    finally:
        for c in claims:
            c.release()


def locked_kib() -> int:
    with open("/proc/self/status") as f:
        return int(next(line for line in f if line.startswith("VmLck:")).split()[1])


def may_lock_memory() -> bool:
    """RLIMIT_MEMLOCK unlimited, or CAP_IPC_LOCK (root): mlockall cannot be refused."""
    if resource.getrlimit(resource.RLIMIT_MEMLOCK)[0] == resource.RLIM_INFINITY:
        return True
    with open("/proc/self/status") as f:
        caps = next(line for line in f if line.startswith("CapEff:"))
    return bool(int(caps.split()[1], 16) >> 14 & 1)  # CAP_IPC_LOCK


def test_a_realtime_process_keeps_what_it_has_mapped_in_ram_and_nothing_mapped_later():
    """make_realtime, granted SCHED_FIFO, locks what the process has mapped (MCL_CURRENT; its
    code read in whole and data files left out: test/client/test_memory_lock.py), and not what
    it maps later (no MCL_FUTURE: no later allocation can fail on the lock limit); refused, its
    status says why."""
    def run():
        try:
            return make_realtime(10)
        finally:
            make_normal()

    status = in_thread(run)
    if not status.fifo:
        pytest.skip("SCHED_FIFO is not granted here")
    if not may_lock_memory():
        assert not status.memory_locked and "memory not locked: mlockall" in status.problem
        return
    assert status.memory_locked and "memory locked" in status.summary(), status.problem
    before = locked_kib()
    assert before > 0
    later = mmap.mmap(-1, 64 << 20)  # 64 MiB mapped after the lock
    try:
        later[:: mmap.PAGESIZE] = b"x" * (len(later) // mmap.PAGESIZE)  # and touched
        assert locked_kib() - before < 1024
    finally:
        later.close()


def test_the_kernels_preemption_mode_is_read_from_debugfs_else_from_the_boot_command_line():
    """Without preemption a loop woken at real-time priority waits for kernel code on its core
    to yield (0.3-1 ms behind kdamond here): the status names the mode, where it was read, and
    what to boot instead; a preemptible kernel is no problem."""
    assert preempt_mode("none voluntary (full) lazy\n", "preempt=none") == ("full", "")
    mode, source = preempt_mode(None, "console=ttyS0 quiet preempt=none rdinit=/init")
    assert (mode, source) == ("none", " (preempt=none on the kernel command line)")
    mode, source = preempt_mode(None, "console=ttyS0 quiet")
    assert mode == "unknown" and "not readable" in source
    assert "kernel preemption none" in preemption_problem("none")
    assert "preempt=full or a PREEMPT_RT kernel" in preemption_problem("voluntary")
    assert preemption_problem("full") == preemption_problem("lazy") == ""
    assert preemption_problem("unknown") == ""


def test_a_realtime_status_reads_the_same_after_a_trip_through_its_dict():
    """The loop's process reports its status as a dict (Ready); the node's log and diagnostics
    read it back and say what the Python API's summary() says, memory lock included."""
    st = RealtimeStatus(False, "PREEMPT", True, 80, 1, "kernel is not PREEMPT_RT", True)
    back = RealtimeStatus.from_dict(st.as_dict())
    assert back == st
    assert back.granted() == "SCHED_FIFO 80, kernel PREEMPT, pinned to CPU 1, memory locked"
    assert back.summary() == back.granted() + " (kernel is not PREEMPT_RT)"
