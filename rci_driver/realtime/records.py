"""The records the real-time child and the node share through shared memory (realtime.shm):
the status snapshot, the setpoint snapshot and the log ring's cycle record, with the byte
offsets the child's per-cycle publishing copies into; and a controller's view of the setpoint.
"""

from __future__ import annotations

import struct

import numpy as np

from rci_driver import protocol as wire
from rci_driver.realtime.shm import Snapshot

SETPOINT_WIDTH = 64

STATUS_DTYPE = np.dtype([
    ("state", wire.STATE_DTYPE),
    ("t_state", "<f8"),  # time.time() when the state arrived
    ("connected", "u1"),  # a state arrived within lost_timeout
    ("moving", "u1"),  # a controller is running
    ("controller", "S64"),
    ("fault", "S256"),  # the last controller fault or loop error, in words
    ("cycles", "<u8"),
    ("resends", "<u8"),
    ("controller_errors", "<u8"),
    ("late", "<u8"),
    ("refused", "<u8"),
    ("stale", "<u8"),  # duplicated or reordered states the loop did not answer
    ("skipped", "<u8"),  # queued states passed over for a newer one (the loop was behind)
    ("response", "<f8", (4,)),  # p50, p99, p99.9, max of the last window (s)
    ("udp_received", "<u8"),
    ("udp_rejected", "<u8"),
    ("udp_malformed", "<u8"),
    ("fifo", "u1"),
    ("priority", "<i4"),
])
SETPOINT_DTYPE = np.dtype([("values", "<f8", (SETPOINT_WIDTH,)), ("count", "<u4")])
LOG_DTYPE = np.dtype([
    ("t_recv", "<f8"),  # time.time() of the state
    ("response_ns", "<i8"),  # state received -> command sent; -1 when no command was sent
    ("state", wire.STATE_DTYPE),
    ("command", wire.COMMAND_DTYPE),
])
STATS_WINDOW = 1000  # cycles per published response-time window
# Byte offsets for the per-cycle publishing: memoryview copies, not numpy field assignments.
LOG_HEAD = struct.Struct("<dq")  # t_recv, response_ns: the first fields of LOG_DTYPE
assert LOG_DTYPE.fields["response_ns"][1] == 8
LOG_STATE_AT, LOG_CMD_AT = LOG_DTYPE.fields["state"][1], LOG_DTYPE.fields["command"][1]
STATUS_STATE_AT = STATUS_DTYPE.fields["state"][1]
STATUS_T_AT = STATUS_DTYPE.fields["t_state"][1]
STATUS_CONNECTED_AT = STATUS_DTYPE.fields["connected"][1]
F64 = struct.Struct("<d")


class SetpointReader:
    """A controller's view of the setpoint the node last wrote (no lock, no allocation)."""

    def __init__(self, snapshot: Snapshot | None) -> None:
        self._snap = snapshot
        self._rec = np.zeros((), SETPOINT_DTYPE)
        self._seen = -1
        self.values = np.zeros(0)

    def poll(self) -> bool:
        """True when a new setpoint arrived since the last poll (then `values` holds it)."""
        if self._snap is None or self._snap.seq == self._seen:
            return False
        self._seen = self._snap.read(self._rec)
        self.values = self._rec["values"][: int(self._rec["count"])].copy()
        return self._seen >= 0
