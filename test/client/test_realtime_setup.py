"""make_realtime's set-up (the collector's full pass, the memory lock) runs before the thread is
raised to SCHED_FIFO, checked in a process of its own: the lock is taken once per process."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

# In a fresh interpreter: the scheduling policy of the calling thread at each full collection
# (gc.callbacks) and when the memory lock does its work (lock_memory, watched and called
# through), while make_realtime(10) runs in a thread; then the policy it leaves.
_CHILD = r"""
import gc, json, os, threading
import numpy
from rci_driver import scheduling
seen = {"collections": [], "lock": []}
def on_gc(phase, info):
    if phase == "start" and info["generation"] == 2:
        seen["collections"].append(os.sched_getscheduler(0))
real_lock = scheduling.lock_memory
def watched_lock():
    if scheduling._memory_lock is None:  # the call that locks, not the answer given again
        seen["lock"].append(os.sched_getscheduler(0))
    return real_lock()
scheduling.lock_memory = watched_lock
def run():
    gc.callbacks.append(on_gc)
    try:
        seen["status"] = scheduling.make_realtime(10).as_dict()
    finally:
        gc.callbacks.remove(on_gc)
    seen["after"] = os.sched_getscheduler(0)
    scheduling.make_normal()
t = threading.Thread(target=run); t.start(); t.join()
print(json.dumps(seen))
"""


def test_the_set_up_of_a_realtime_loop_runs_before_its_priority_is_raised():
    """At SCHED_FIFO, a 10 ms collection or a 35-50 ms memory lock would hold its core from
    every other loop and simulator on it (two arms: both simulators woken 10 and 28 ms late);
    so both run at the thread's own priority, and the thread ends at SCHED_FIFO."""
    done = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout.splitlines()[-1])
    if not seen["status"]["fifo"]:
        pytest.skip("SCHED_FIFO is not granted here")
    assert seen["after"] == os.SCHED_FIFO
    assert seen["collections"] == [os.SCHED_OTHER], seen  # one full pass, before the raise
    assert seen["lock"] == [os.SCHED_OTHER], seen
