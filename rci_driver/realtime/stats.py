"""What a real-time loop counts and keeps: response times and fault counters, and the last
cycles' states and commands (for ControlError). Preallocated; written per cycle."""

from __future__ import annotations

import numpy as np

from rci_driver import protocol as wire
from rci_driver.numeric import latency_percentiles


class CycleStats:
    """Response times (state received -> command sent) and fault counters, preallocated."""

    def __init__(self, length: int) -> None:
        self.response_ns = np.zeros(length, dtype=np.int64)
        self.count = 0
        self.resends = 0
        self.controller_errors = 0
        self.late = 0
        self.refused = 0  # outputs the shaper refused (NaN, wrong length)
        self.stale = 0  # states older than one already answered (duplicated/reordered), skipped
        self.skipped = 0  # queued states passed over for a newer one (the loop was behind)
        self.ahead = 0  # cycles answered with an output computed a cycle ahead (reads_state)
        self.last_fault = ""  # what the controller did wrong last (not written per cycle)

    def add(self, ns: int) -> None:
        self.response_ns[self.count % len(self.response_ns)] = ns
        self.count += 1

    def last_ns(self) -> int:
        """The newest response time (ns; 0 before the first)."""
        return int(self.response_ns[(self.count - 1) % len(self.response_ns)])

    def percentiles(self) -> dict:
        """p50/p99/p99.9/max in seconds over the retained window (not for the hot path)."""
        n = min(self.count, len(self.response_ns))
        if n == 0:
            return {"p50": 0.0, "p99": 0.0, "p999": 0.0, "max": 0.0, "samples": 0}
        p50, p99, p999, worst = latency_percentiles(self.response_ns[:n] * 1e-9)
        return {"p50": p50, "p99": p99, "p999": p999, "max": worst, "samples": n}

    def summary(self) -> dict:
        return {"cycles": self.count, "resends": self.resends,
                "controller_errors": self.controller_errors, "late": self.late,
                "refused": self.refused, "stale": self.stale, "skipped": self.skipped,
                "ahead": self.ahead, "last_fault": self.last_fault,
                "response": self.percentiles()}


class CycleLog:
    """The last `length` cycles' states and commands, copied as bytes from the loop's records."""

    def __init__(self, length: int, packing: wire.JointPacking, state_bytes: memoryview,
                 command_bytes: memoryview) -> None:
        self.packing = packing
        self.states = np.zeros(length, dtype=wire.STATE_DTYPE)
        self.commands = np.zeros(length, dtype=wire.COMMAND_DTYPE)
        self.count = 0
        self._state, self._command = state_bytes, command_bytes
        self._states_mv = memoryview(self.states.view(np.uint8))
        self._commands_mv = memoryview(self.commands.view(np.uint8))

    def add(self) -> None:
        """The loop's state and command records as they are now."""
        i = self.count % len(self.states)
        S, C = wire.STATE_SIZE, wire.COMMAND_SIZE
        self._states_mv[i * S : i * S + S] = self._state
        self._commands_mv[i * C : i * C + C] = self._command
        self.count += 1

    def recent(self) -> list[tuple[wire.RobotState, np.ndarray]]:
        """The states and the commands that answered them, oldest first (copies)."""
        n = len(self.states)
        return [(wire.RobotState(self.states[k % n].copy(), self.packing),
                 self.commands[k % n].copy())
                for k in range(self.count - min(self.count, n), self.count)]
