"""A real-time process's code is read in whole and stays in RAM, a data file it maps is not pinned
(scheduling.lock_memory), checked in a process of its own: the lock is taken once per process,
on what it has mapped then."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

# In a fresh interpreter: numpy's core (megabytes of code, most of it never run here) and a 4 MiB
# data file mapped first, then SCHED_FIFO, then the data read through; then each mapping's Size
# and Rss (KiB) and whether it is locked (VmFlags "lo") from smaps. (smaps' "Locked" is
# proportional: shared pages count in part.)
_CHILD = r"""
import json, mmap, os, tempfile, threading
import numpy._core._multiarray_umath as umath
from rci_driver import scheduling
path = os.path.realpath(umath.__file__)
data = tempfile.NamedTemporaryFile()  # a data file mapped before the lock, then read through
data.write(b"x" * (4 << 20)); data.flush()
view = mmap.mmap(data.fileno(), 0, prot=mmap.PROT_READ)
out = {}
def run():
    out["status"] = scheduling.make_realtime(10).as_dict()
    scheduling.make_normal()
t = threading.Thread(target=run); t.start(); t.join()
sum(view[::mmap.PAGESIZE])
data_path = os.path.realpath(data.name)
maps, data_maps, entry = [], [], None
with open("/proc/self/smaps") as f:
    for line in f:
        fields = line.split()
        if "-" in fields[0] and len(fields) >= 5:
            entry = {"perms": fields[1]} if fields[-1] in (path, data_path) else None
            if entry is not None:
                (maps if fields[-1] == path else data_maps).append(entry)
        elif entry is not None and fields[0] in ("Size:", "Rss:"):
            entry[fields[0][:-1]] = int(fields[1])
        elif entry is not None and fields[0] == "VmFlags:":
            entry["locked"] = "lo" in fields[1:]
out["maps"], out["data"] = maps, data_maps
print(json.dumps(out))
"""


def test_a_realtime_process_has_all_of_its_code_in_ram_and_no_data_file_pinned():
    """Locked as touched only, a code page first run after the lock could still be one the
    kernel had reclaimed, read from disk inside a cycle; so every page of each library is read
    in when the lock is taken: numpy's core, mostly never run, is all resident and locked. A
    data file the process had mapped is not locked: reading a large one would pin it all."""
    done = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.splitlines()[-1])
    status = out["status"]
    if not status["fifo"]:
        pytest.skip("SCHED_FIFO is not granted here")
    if not status["memory_locked"]:
        pytest.skip(f"memory locking refused here: {status['problem']}")
    code = [m for m in out["maps"] if m["perms"] == "r-xp"]
    assert code and code[0]["Size"] > 1024, out["maps"]  # megabytes of code
    readable = [m for m in out["maps"] if m["perms"][0] == "r"]
    assert all(m["locked"] and m["Rss"] == m["Size"] for m in readable), out["maps"]
    assert out["data"] and out["data"][0]["Rss"] >= 4096, out["data"]  # read through
    assert not any(m["locked"] for m in out["data"]), out["data"]
