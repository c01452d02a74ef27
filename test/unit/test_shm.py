"""The shared-memory blocks of realtime/shm.py in one process: a Snapshot's seqlock and a Ring's
head and tails, written, read, attached by name and closed.

POSIX shared memory is a file under /dev/shm: no socket, no process. Python would start its
resource-tracker process to unlink blocks a crashed process leaves; here that bookkeeping is
left out, and every block is closed (the owner unlinks it) by the test itself.
"""

from __future__ import annotations

from multiprocessing import resource_tracker, shared_memory

import numpy as np
import pytest

from rci_driver.realtime.shm import Ring, Snapshot

pytestmark = pytest.mark.unit

REC = np.dtype([("id", "<u8"), ("values", "<f8", (3,))])


@pytest.fixture(autouse=True)
def no_tracker_process(monkeypatch) -> None:
    """Creating or attaching a block would start the resource tracker's process."""
    monkeypatch.setattr(resource_tracker, "register", lambda name, rtype: None)
    monkeypatch.setattr(resource_tracker, "unregister", lambda name, rtype: None)


def record(i: int) -> np.ndarray:
    r = np.zeros((), REC)
    r["id"] = i
    r["values"] = (i, i + 0.5, -i)
    return r


# -- Snapshot -----------------------------------------------------------------------------------


def test_snapshot_reads_none_before_the_first_write_then_the_newest():
    snap = Snapshot(REC)
    try:
        out = np.zeros((), REC)
        assert snap.read(out) == -1 and snap.seq == 0
        snap.write(record(1))
        snap.write(record(2))
        assert snap.read(out) == 2 and snap.seq == 2
        assert out["id"] == 2 and out["values"].tolist() == [2.0, 2.5, -2.0]
    finally:
        snap.close()


def test_snapshot_field_by_field_writes_count_once():
    snap = Snapshot(REC)
    try:
        view = snap.writer_view()
        snap.begin()
        view["id"] = 7
        view["values"][1] = 3.0
        snap.end()
        out = np.zeros((), REC)
        assert snap.read(out) == 1
        assert out["id"] == 7 and out["values"][1] == 3.0
    finally:
        snap.close()


def test_snapshot_read_during_a_write_times_out_without_blocking_the_writer():
    snap = Snapshot(REC)
    try:
        snap.begin()  # a write in progress that never ends (a writer killed mid-write)
        with pytest.raises(TimeoutError):
            snap.read(np.zeros((), REC), timeout=0.001)
        snap.end()
        assert snap.read(np.zeros((), REC)) == 1
    finally:
        snap.close()


def test_snapshot_raw_bytes_are_the_record():
    snap = Snapshot(REC)
    try:
        src = record(5)
        snap.begin()
        snap.raw[:] = memoryview(src.reshape(1).view(np.uint8))  # the child's byte copies
        snap.end()
        out = np.zeros((), REC)
        snap.read(out)
        assert out == src
    finally:
        snap.close()


def test_a_snapshot_attached_by_name_shares_the_record_and_leaves_the_block():
    owner = Snapshot(REC)
    name = owner.name
    reader = Snapshot(REC, name)
    try:
        assert not reader.owner and owner.owner
        owner.write(record(3))
        out = np.zeros((), REC)
        assert reader.read(out) == 1 and out["id"] == 3
        reader.write(record(4))  # the setpoint direction: the node writes, the child reads
        assert owner.read(out) == 2 and out["id"] == 4
    finally:
        reader.close()
    # the reader's close does not remove the block: the owner still reads it
    assert owner.read(np.zeros((), REC)) == 2
    owner.close()
    with pytest.raises(FileNotFoundError):  # the owner's close unlinked it
        shared_memory.SharedMemory(name=name)


def test_close_releases_the_raw_view_and_is_safe_after_an_unlink():
    snap = Snapshot(REC)
    raw = snap.raw
    shared_memory.SharedMemory(name=snap.name).unlink()  # removed from elsewhere first
    snap.close()  # no FileNotFoundError, no BufferError from the exported view
    with pytest.raises(ValueError):
        raw[0]


# -- Ring ---------------------------------------------------------------------------------------


def fill(ring: Ring, start: int, n: int) -> None:
    for i in range(start, start + n):
        slot = ring.slot()  # a view of the next record, field by field
        slot["id"], slot["values"] = i, (i, i + 0.5, -i)
        ring.commit()


def test_ring_reads_what_was_committed_from_the_reader_s_tail():
    ring = Ring(REC, 8)
    try:
        records, tail, lost = ring.read_since(0)
        assert len(records) == 0 and tail == 0 and lost == 0
        fill(ring, 0, 5)
        records, tail, lost = ring.read_since(0, max_records=3)
        assert records["id"].tolist() == [0, 1, 2] and tail == 3 and lost == 0
        records, tail, lost = ring.read_since(tail)
        assert records["id"].tolist() == [3, 4] and tail == 5 and ring.head == 5
    finally:
        ring.close()


def test_ring_counts_what_a_slow_reader_lost_and_keeps_one_slot_margin():
    ring = Ring(REC, 8)
    try:
        fill(ring, 0, 20)
        records, tail, lost = ring.read_since(0)
        assert lost == 20 - 7  # capacity - 1 records are kept readable
        assert records["id"].tolist() == list(range(13, 20)) and tail == 20
        records[0]["id"] = 99  # copies: the ring is not changed through them
        assert ring.records["id"].max() < 99
    finally:
        ring.close()


def test_ring_slot_offset_is_where_slot_writes_go():
    ring = Ring(REC, 4)
    try:
        fill(ring, 0, 5)  # the head wrapped once
        at = ring.slot_offset()
        src = record(42)
        ring.raw[at : at + REC.itemsize] = memoryview(src.reshape(1).view(np.uint8))
        ring.commit()
        records, _tail, _lost = ring.read_since(5)
        assert records["id"].tolist() == [42]
    finally:
        ring.close()


def test_a_ring_attached_by_name_sees_the_writer_s_records():
    writer = Ring(REC, 16)
    reader = Ring(REC, 16, writer.name)
    try:
        fill(writer, 0, 3)
        records, tail, lost = reader.read_since(0)
        assert records["id"].tolist() == [0, 1, 2] and tail == 3 and not lost
    finally:
        reader.close()
        writer.close()
