"""Loss counting in a motion: did a command run this cycle? It gives the state's
control_command_success_rate (the share over a sliding window) and the instability reflex (bit
19) after more than `loss_threshold` missed cycles in a row.

Counting is armed at the motion's first executed command, or `arm_timeout` after StartMove if
none comes: the vendor client sleeps a second after StartMove before it answers any state.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from rci_driver.protocol import ErrorBit
from rci_driver.sim.limits import Violation
from rci_driver.sim.options import SimOptions


class LossCounter:
    def __init__(self, options: SimOptions, counters: dict[str, int]) -> None:
        self.counters = counters
        self.h = options.cycle_time
        self.arm_timeout = options.arm_timeout
        self.threshold = options.loss_threshold
        self._ring = np.ones(options.success_window, dtype=bool)
        self._ring_i = 0
        self._ring_count = 0
        self._ring_sum = 0
        self._start_cycle = 0
        self.armed = False
        self.misses = 0  # consecutive missed cycles
        self.success_rate = 1.0
        self.recent_misses: deque[int] = deque(maxlen=64)  # the cycles of the last misses

    def start(self, cycle: int) -> None:
        """StartMove in `cycle`: a new window, not armed yet."""
        self._start_cycle = cycle
        self.armed = False
        self.misses = 0
        self._ring_count = self._ring_sum = self._ring_i = 0
        self.success_rate = 1.0

    def account(self, answered: bool, cycle: int) -> Violation | None:
        """One cycle of the motion; a Violation when the misses in a row pass the threshold."""
        if not self.armed:
            waited = (cycle - self._start_cycle) * self.h
            if answered or waited >= self.arm_timeout:
                self.armed = True
            else:
                return None
        ring, i = self._ring, self._ring_i
        if self._ring_count == len(ring):
            self._ring_sum -= int(ring[i])
        else:
            self._ring_count += 1
        ring[i] = answered
        self._ring_sum += int(answered)
        self._ring_i = (i + 1) % len(ring)
        self.success_rate = self._ring_sum / self._ring_count
        if answered:
            self.misses = 0
            return None
        c = self.counters
        self.misses += 1
        self.recent_misses.append(cycle)
        c["missed_cycles"] += 1
        if self.misses > c["longest_miss_run"]:
            c["longest_miss_run"] = self.misses
        if self.misses > self.threshold:
            return Violation(ErrorBit.INSTABILITY,
                             f"{self.misses} consecutive cycles without a valid command "
                             f"(threshold {self.threshold})")
        return None
