"""The real-time settings shared by every loop on a machine: spin slots (SpinClaim) and the
priority a loop busy-waits at (SpinPriority). Real syscalls and lock files, no sockets."""

from __future__ import annotations

import os
import threading

import pytest

from rci_driver.scheduling import (
    SPIN_PRIORITY,
    SpinClaim,
    SpinPriority,
    make_normal,
    make_realtime,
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
