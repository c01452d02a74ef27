"""rci_driver.realtime.idle_poll: one poller per CPU at SCHED_IDLE, pinned, always runnable,
giving way to a normal task on its CPU, and gone with stop() or with its parent."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

from helpers import poll_until, process_ended

from rci_driver.realtime.idle_poll import IdlePoll

HERE = os.path.dirname(os.path.abspath(__file__))


def _stat(pid: int) -> list[str] | None:
    """/proc/<pid>/stat's fields from the state on (fields[0] is the state), or None."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rpartition(")")[2].split()
    except (FileNotFoundError, ProcessLookupError):
        return None


def _cpu_ticks(pid: int) -> int:
    s = _stat(pid)
    return int(s[11]) + int(s[12])  # utime + stime


def _polling(pid: int, cpu: int) -> bool:
    """Its policy and pinning set (the poller sets both itself, right after it starts)."""
    try:
        return (os.sched_getscheduler(pid) == os.SCHED_IDLE
                and os.sched_getaffinity(pid) == {cpu})
    except ProcessLookupError:
        return False


def test_one_sched_idle_poller_per_cpu_always_runnable_and_gone_after_stop():
    cpus = os.sched_getaffinity(0)
    poll = IdlePoll().start()
    try:
        assert poll.cpus == sorted(cpus) and len(poll.pids) == len(cpus)
        for pid, cpu in zip(poll.pids, poll.cpus, strict=True):
            poll_until(lambda pid=pid, cpu=cpu: _polling(pid, cpu), 10.0,
                   f"poller {pid} at SCHED_IDLE on CPU {cpu}")
            assert _stat(pid)[0] == "R"  # it never sleeps: the CPU never halts
        pids = poll.pids
        poll.start()  # a second start keeps the same pollers
        assert poll.pids == pids
    finally:
        poll.stop()
    assert poll.pids == []
    assert all(process_ended(pid) for pid in pids)


def test_pollers_started_from_a_thread_outlive_it():
    """They follow the process, not the thread that started them (a death signal would end
    them with that thread): the thread lives until they poll, then ends."""
    poll = IdlePoll()

    def starter() -> None:
        poll.start()
        for pid, cpu in zip(poll.pids, poll.cpus, strict=True):
            poll_until(lambda pid=pid, cpu=cpu: _polling(pid, cpu), 10.0,
                       f"poller {pid} at SCHED_IDLE on CPU {cpu}")

    thread = threading.Thread(target=starter)
    thread.start()
    thread.join()
    try:
        assert len(poll.pids) == len(poll.cpus)
        time.sleep(0.2)  # a thread-bound death signal would have ended them by now
        assert [_stat(pid)[0] for pid in poll.pids] == ["R"] * len(poll.pids)
    finally:
        poll.stop()


def test_a_poller_gives_way_to_a_normal_task_on_its_cpu():
    """Pinned to the same CPU for a second, a normal busy process gets nearly all of it: the
    poller takes idle time only (SCHED_IDLE's weight is 3 against a normal task's 1024)."""
    cpu = min(os.sched_getaffinity(0))
    with IdlePoll({cpu}) as poll:
        (pid,) = poll.pids
        poll_until(lambda: _polling(pid, cpu), 10.0, "the poller at SCHED_IDLE")
        busy = subprocess.Popen([sys.executable, "-S", "-c", "while True: pass"],
                                preexec_fn=lambda: os.sched_setaffinity(0, {cpu}))
        try:
            p0, b0 = _cpu_ticks(pid), _cpu_ticks(busy.pid)
            time.sleep(1.0)
            polled, worked = _cpu_ticks(pid) - p0, _cpu_ticks(busy.pid) - b0
        finally:
            busy.kill()
            busy.wait()
    assert worked > 0, "the busy process got no CPU at all"
    assert polled * 10 < worked, (polled, worked)


_PARENT = r"""
import sys, time
sys.path.insert(0, sys.argv[1])
from rci_driver.realtime.idle_poll import IdlePoll
poll = IdlePoll().start()
print(" ".join(map(str, poll.pids)), flush=True)
time.sleep(60)
"""


def test_the_pollers_end_with_a_parent_that_is_killed():
    """A driver killed with SIGKILL runs no cleanup: its pollers must not outlive it."""
    root = os.path.dirname(os.path.dirname(HERE))
    parent = subprocess.Popen([sys.executable, "-c", _PARENT, root], stdout=subprocess.PIPE,
                              text=True)
    try:
        pids = [int(p) for p in parent.stdout.readline().split()]
        assert len(pids) == len(os.sched_getaffinity(0))
        for pid in pids:
            poll_until(lambda pid=pid: os.sched_getscheduler(pid) == os.SCHED_IDLE, 10.0,
                   f"poller {pid} started")
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
    poll_until(lambda: all(process_ended(pid) for pid in pids), 10.0,
               f"pollers {pids} ended with their parent")
