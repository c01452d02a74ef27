"""Reading the real-time process from the node: its status snapshot and its log ring.

Each reader owns its buffer, so threads never share one and a read allocates nothing
(RealtimeProcess.status() allocates a record per call). A snapshot read can collide with the
child's write; it is retried a few times with a short sleep rather than failing (the child's
write of a whole RobotState takes tens of µs).
`LinkMonitor` walks the ring of every cycle the child handled and counts, during motion, the
cycles not answered within a cycle time: message_id gaps and late responses.
"""

from __future__ import annotations

import collections
import threading
import time

import numpy as np

from rci_driver import protocol as wire
from rci_driver.realtime.records import STATUS_DTYPE


class StatusReader:
    """A private copy of the child's status record; thread-safe."""

    def __init__(self, rtp) -> None:
        self._shm = rtp.status_shm
        self._packing = rtp.packing
        self.buf = np.zeros((), STATUS_DTYPE)
        self._lock = threading.Lock()

    def read(self) -> np.ndarray | None:
        """The newest status (this reader's buffer: valid until its next read), or None before
        the child wrote one."""
        with self._lock:
            for _ in range(50):
                try:
                    seq = self._shm.read(self.buf)
                except TimeoutError:
                    time.sleep(0.0001)
                    continue
                return self.buf if seq >= 0 else None
            raise TimeoutError("the real-time status kept changing for 50 reads")

    def state(self) -> wire.RobotState | None:
        """The newest RobotState as a copy (None before the first), for Robot(state_source=)."""
        st = self.read()
        if st is None or not st["t_state"]:
            return None
        return wire.RobotState(st["state"].copy(), self._packing)


class LinkMonitor:
    """Missed cycles during motion, from the child's log ring (call update() a few times/s)."""

    def __init__(self, ring, late_s: float, window_updates: int = 5) -> None:
        """`late_s`: a response later than this (the cycle time) counts as missed."""
        self.ring = ring
        self.late_ns = int(late_s * 1e9)
        self.tail = ring.head
        self.cycles = 0  # motion cycles seen (answered or not)
        self.missed = 0
        self.longest_run = 0
        self.lost_records = 0  # records overwritten before we read them (stats then approximate)
        self._run = 0
        self._last_id: int | None = None
        self._window: collections.deque = collections.deque(maxlen=window_updates)

    @property
    def success_rate(self) -> float | None:
        """Share of motion cycles answered in time over the last updates (None: no motion)."""
        ok = sum(w[0] for w in self._window)
        miss = sum(w[1] for w in self._window)
        return ok / (ok + miss) if ok + miss else None

    def update(self) -> None:
        ring = self.ring
        head = ring.head
        n = head - self.tail
        if n > ring.capacity - 1:
            self.lost_records += n - (ring.capacity - 1)
            self.tail = head - (ring.capacity - 1)
            self._last_id = None
            n = head - self.tail
        if n <= 0:
            self._window.append((0, 0))
            return
        idx = np.arange(self.tail, head) % ring.capacity
        self.tail = head
        ids = ring.records["state"]["message_id"][idx].astype(np.int64).tolist()
        resp = ring.records["response_ns"][idx].tolist()
        modes = ring.records["state"]["robot_mode"][idx].tolist()
        n_ok = n_miss = 0
        move = int(wire.RobotMode.MOVE)
        for mid, r, mode in zip(ids, resp, modes, strict=True):
            if r < 0:  # not answered: within a motion a state passed over, else idle
                if mode != move:
                    self._last_id = None  # the motion ended: the next id gap is no miss
                continue
            if self._last_id is not None and mid <= self._last_id:
                continue
            missed = 0 if self._last_id is None else mid - self._last_id - 1
            late = r > self.late_ns
            self._last_id = mid
            self.cycles += 1 + missed
            n_miss += missed + late
            n_ok += not late
            self._run = self._run + missed + late
            self.longest_run = max(self.longest_run, self._run)
            if not late:
                self._run = 0
        self.missed += n_miss
        self._window.append((n_ok, n_miss))
