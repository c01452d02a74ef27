"""make_realtime's memory lock is taken before the thread is raised to SCHED_FIFO, checked in a
process of its own: the lock is taken once per process. (The collector's full pass before the
raise: test_control.py, test_the_collectors_full_pass_runs_before_the_loop_is_raised_to_realtime.)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

# In a fresh interpreter: the scheduling policy of the calling thread when the memory lock does
# its work (lock_memory, watched and called through) and at any full collection (gc.callbacks:
# none, make_realtime leaves the collector alone), while make_realtime(10) runs in a thread; then
# the policy it leaves.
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


def test_the_memory_lock_is_taken_before_the_priority_is_raised():
    """At SCHED_FIFO the 35-50 ms memory lock would hold its core from every other loop and
    simulator on it (two arms: both simulators woken 28 ms late); so it runs at the thread's
    own priority, and the thread ends at SCHED_FIFO. make_realtime does not collect: a freeze
    without its unfreeze would keep what became garbage later (a test's sockets) for good."""
    done = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout.splitlines()[-1])
    if not seen["status"]["fifo"]:
        pytest.skip("SCHED_FIFO is not granted here")
    assert seen["after"] == os.SCHED_FIFO
    assert seen["collections"] == [], seen
    assert seen["lock"] == [os.SCHED_OTHER], seen
