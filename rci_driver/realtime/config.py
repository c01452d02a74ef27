"""How a real-time loop runs: its timeouts, budgets, spinning and fault policy."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from rci_driver.shaping import ShapingConfig


class LoopPolicy(Enum):
    STOP = "stop"  # a controller fault brings the arm to rest, then the loop raises
    HOLD = "hold"  # a controller fault holds this cycle; the loop goes on calling it


@dataclass
class LoopConfig:
    shaping: ShapingConfig = field(default_factory=ShapingConfig)
    state_timeout: float = 0.001  # s without a state: counted (nothing is sent); receive again
    # s without any state, waited for (state_timeout at a time: a process frozen with the
    # simulator by its host waited for none of it): the link is lost, the loop raises
    lost_timeout: float = 0.1
    late_budget: float = 0.0008  # s a controller may take before the cycle counts as late
    late_limit: int = 20  # consecutive late cycles that make the controller faulty
    late_time_limit: float = 0.015  # s spent in 3+ consecutive late cycles: faulty (slow)
    # A gap in the commands (the host stalled the loop, states were lost): the robot goes on at
    # the last command's velocity for `coast_cycles` (the simulator's --coast-cycles), then stops
    # its target. An answer after a longer gap lands that many cycles of motion ahead of it: a
    # step, which the servo turns into a velocity reflex at speed (bench_stalls). Over
    # `max_gap_step` (rad or m, the largest coordinate) the loop sends nothing more and raises
    # LinkGap; StopMove ends the motion. (A robot's lost-command threshold is usually 10-20
    # cycles: there bit 19 comes first.)
    coast_cycles: int = 20
    max_gap_step: float = 0.005
    # s before the next state's place on the arrival grid (RealtimeLoop._receive_next) from
    # which the wait busy-polls instead of sleeping (a halted virtual CPU wakes late; 0 = always
    # sleep). Costs about this share of one core, plus the states' usual lateness: with 300 µs
    # (the default until session 19) the loop's process took 37-40 % of a core while moving,
    # with 150 22 %, the tail no worse in two of three pairs of 30 s runs (bench_loop's wave).
    # At real-time priority only with a spin slot (scheduling.SpinClaim), else the loop sleeps.
    spin: float = 0.00015
    # s the busy-poll goes on past the state's place on the grid when the state is late, before
    # the wait is asleep again. The simulator (and a controller's own jitter) is late by a few
    # hundred µs at times; a loop that slept through it then waited for its halted vCPU to wake
    # (0.4-1.8 ms on the 2-core VM: 6 of the 10 answers later than 300 µs in a traced run of
    # bench_node's node phases came after a spin that had ended). Only ever spent on a late
    # state; at most spin + late_spin of busy-polling per cycle, the late part one under the
    # loop's priority (scheduling.SpinPriority): it yields to a simulator's physics (one under
    # its own) and gives way to every loop and simulator, which may be what makes it late.
    late_spin: float = 0.0004
    # Busy-wait at the lowest real-time priority (scheduling.SpinPriority) instead of the loop's
    # own. Off by default: the kernel wakes a real-time task on its last CPU when what runs
    # there has a lower priority, so a simulator or another loop woken at FIFO 80 preempted a
    # loop spinning at FIFO 1 even with the other CPU idle, and the spinner waited for a halted
    # vCPU (bench_loop --arms 2, idle: the spinner's p99 296-474 µs against 41-71 µs at its own
    # priority); and the two syscalls cost 7-11 µs here, one of them in the response time.
    spin_low: bool = False
    on_controller_error: LoopPolicy = LoopPolicy.STOP
    log_length: int = 50
    stats_length: int = 1 << 16

    def lost_waits(self, wait: float) -> int:
        """Empty waits of `wait` s each that make lost_timeout: the link is lost after as many
        in a row and lost_timeout of wall time (a process its host froze waited for none)."""
        return max(1, math.ceil(self.lost_timeout / wait))
