"""Lock-free exchange between the real-time process and the node: shared-memory records.

* `Snapshot`: one record that a single writer overwrites and readers copy out, guarded by a
  sequence counter (a seqlock: odd while writing). Neither side ever waits for the other.
* `Ring`: a single-producer ring of records with a monotonically increasing head; a reader keeps
  its own tail and learns how many records it missed when it falls more than a ring behind.

x86-64 keeps stores in order, so the counter written after the payload is seen after it. Records
are numpy structured dtypes; shared memory comes from multiprocessing.shared_memory.
"""

from __future__ import annotations

import time
from multiprocessing import shared_memory

import numpy as np

from rci_driver.numeric import records_copy

_SEQ = np.dtype("<u8")


class _Block:
    def __init__(self, nbytes: int, name: str | None) -> None:
        if name is None:
            self.shm = shared_memory.SharedMemory(create=True, size=nbytes)
            self.owner = True
        else:
            self.shm = shared_memory.SharedMemory(name=name)
            self.owner = False

    @property
    def name(self) -> str:
        return self.shm.name

    raw: memoryview | None = None  # the payload's bytes (set by the subclass)

    def close(self) -> None:
        if self.raw is not None:
            self.raw.release()  # an exported slice would keep the mapping from closing
        self.shm.close()
        if self.owner:
            try:
                self.shm.unlink()
            except FileNotFoundError:
                pass


class Snapshot(_Block):
    """The newest value of one record (state and statistics out, setpoints in)."""

    def __init__(self, dtype: np.dtype, name: str | None = None) -> None:
        self.dtype = np.dtype(dtype)
        super().__init__(8 + self.dtype.itemsize, name)
        buf = self.shm.buf
        self._seq = np.ndarray((), dtype=_SEQ, buffer=buf, offset=0)
        self._rec = np.ndarray((), dtype=self.dtype, buffer=buf, offset=8)
        self.raw = buf[8 : 8 + self.dtype.itemsize]  # for writers that copy bytes in
        if self.owner:
            self._seq[...] = 0
            self._rec[...] = np.zeros((), self.dtype)

    @property
    def seq(self) -> int:
        """How many writes so far (even when no write is in progress)."""
        return int(self._seq) // 2

    def write(self, rec: np.ndarray) -> None:
        self._seq += 1
        self._rec[...] = rec
        self._seq += 1

    def writer_view(self) -> np.ndarray:
        """For writers that fill fields one by one between begin() and end()."""
        return self._rec

    def begin(self) -> None:
        self._seq += 1

    def end(self) -> None:
        self._seq += 1

    def read(self, out: np.ndarray, timeout: float = 0.005) -> int:
        """Copy the record into `out`; returns the write count it belongs to, -1 if none yet.

        Retries while a write is in progress (a write takes tens of µs), for up to `timeout` s;
        the writer is never blocked by a reader.
        """
        deadline = 0.0
        while True:
            s1 = int(self._seq)
            if not s1 & 1:
                out[...] = self._rec
                if int(self._seq) == s1:
                    return s1 // 2 if s1 else -1
            now = time.perf_counter()
            if not deadline:
                deadline = now + timeout
            elif now > deadline:
                raise TimeoutError("shared snapshot kept changing while being read")


class Ring(_Block):
    """Records appended by one writer; readers drain from their own position."""

    def __init__(self, dtype: np.dtype, capacity: int, name: str | None = None) -> None:
        self.dtype = np.dtype(dtype)
        self.capacity = int(capacity)
        super().__init__(8 + self.dtype.itemsize * self.capacity, name)
        buf = self.shm.buf
        self._head = np.ndarray((), dtype=_SEQ, buffer=buf, offset=0)
        self.records = np.ndarray((self.capacity,), dtype=self.dtype, buffer=buf, offset=8)
        # the records' bytes, for a writer that fills a slot with memoryview copies (the
        # real-time loop: no numpy field assignment per cycle); slot k at k * itemsize
        self.raw = buf[8 : 8 + self.dtype.itemsize * self.capacity]
        if self.owner:
            self._head[...] = 0

    @property
    def head(self) -> int:
        return int(self._head)

    def slot(self) -> np.ndarray:
        """The record to fill next (then call commit())."""
        return self.records[int(self._head) % self.capacity]

    def slot_offset(self) -> int:
        """Where the next slot starts in `raw` (then call commit())."""
        return (int(self._head) % self.capacity) * self.dtype.itemsize

    def commit(self) -> None:
        self._head += 1

    def read_since(self, tail: int, max_records: int | None = None) -> tuple[np.ndarray, int, int]:
        """Records from `tail` on: (copies, new tail, how many were lost to overwriting)."""
        head = int(self._head)
        lost = 0
        if head - tail > self.capacity - 1:  # keep one slot margin against the writer
            lost = head - tail - (self.capacity - 1)
            tail += lost
        n = head - tail
        if max_records is not None:
            n = min(n, max_records)
        k, start, raw = self.dtype.itemsize, tail % self.capacity, self.raw
        if start + n <= self.capacity:
            out = records_copy(self.dtype, raw[start * k:(start + n) * k])
        else:  # wrapped around the end of the ring
            out = records_copy(self.dtype, raw[start * k:], raw[:(start + n - self.capacity) * k])
        # A record overwritten while we copied it is counted as lost (cannot be trusted).
        overrun = int(self._head) - (tail + 0) - (self.capacity - 1)
        if overrun > 0:
            out = out[overrun:]
            lost += overrun
        return out, tail + n, lost
