"""What one run of the real-time loop carries from cycle to cycle: the running controller, its
shaper, the id answered last, the late-cycle counters, whether the motion is finishing. Made
once per run; the loop's steps (receive, decide, shape, account) read and update it.
"""

from __future__ import annotations

import time

from rci_driver.realtime.config import LoopConfig
from rci_driver.realtime.controller import Controller, OutputKind


class RunState:
    """What one run carries from cycle to cycle (its steps share it; made once per run)."""

    __slots__ = ("controller", "kind", "shaper", "shape", "joint_fast", "cycle", "spin_lead",
                 "spin_end", "lost_ns", "lost_waits", "waits", "late_budget_ns", "behind_ns",
                 "t_state", "cycle_ns", "t_due", "due_id", "shift_ns", "shifted", "least_late",
                 "last_id", "mid", "steps",
                 "psi", "finishing", "seen_move", "late_run", "late_ns", "target", "failed",
                 "ahead_ok", "ahead", "ready", "max_steps", "coast_ns")

    def __init__(self, controller: Controller, shaper, cfg: LoopConfig, cycle: float,
                 spinning: bool, joints_by_struct: bool, last_id: int) -> None:
        """`joints_by_struct`: joint outputs go into the command by struct (the fast path);
        `last_id`: the message_id of the state the motion starts after."""
        self.controller = controller
        self.kind = controller.kind
        self.shaper = shaper
        # joint outputs: the steady pass hands over its floats, packed by struct
        self.joint_fast = self.kind is OutputKind.JOINT and joints_by_struct
        self.shape = shaper.shape_values if self.joint_fast else shaper.shape
        self.cycle = cycle
        self.spin_lead = int((cycle - cfg.spin) * 1e9) if spinning else None
        self.spin_end = int((cycle + cfg.late_spin) * 1e9)  # a late state: spin until then
        self.lost_ns = cfg.lost_timeout * 1e9
        self.lost_waits = cfg.lost_waits(cfg.state_timeout)
        self.waits = 0  # empty waits for a state since the last one
        self.late_budget_ns = cfg.late_budget * 1e9
        self.behind_ns = int(1.5 * cycle * 1e9)  # a later state than this: others may be queued
        self.max_steps = cfg.coast_cycles + 1  # more ids from one answer to the next: a gap
        self.coast_ns = cfg.coast_cycles * cycle * 1e9  # a later answer: a gap as well
        self.t_state = time.perf_counter_ns()
        self.cycle_ns = int(cycle * 1e9)
        # the states' arrival grid: when the state due_id arrived or would have on time (kept
        # by RealtimeLoop._account); the spin starts `spin` before the next state's place
        self.t_due = self.t_state
        self.due_id = -1  # none yet: the first state sets the grid
        self.shift_ns = self.cycle_ns >> 2  # later than this on the grid: maybe a moved stream
        self.shifted = 0  # states in a row later than shift_ns
        self.least_late = 0  # the least lateness among them
        self.last_id = last_id
        self.mid = self.last_id
        self.steps = 0
        self.psi = None  # the Cartesian output's elbow angle this cycle, if it has one
        self.finishing = False
        self.seen_move = False
        self.late_run = 0
        self.late_ns = 0  # time spent in the present run of late cycles
        self.target = None  # the last output the shaper accepted (a finished motion settles on it)
        self.failed: BaseException | None = None
        self.ahead_ok = False  # the controller runs a cycle ahead (set by ahead_for)
        self.ahead = NOTHING  # its output for the next cycle (or Raised), computed after the send
        self.ready: list[float] | None = None  # that output shaped (the shaper's proposal)
        self.ahead_for(controller)

    def ahead_for(self, controller: Controller) -> None:
        """Whether `controller` (now the running one) runs a cycle ahead: a joint controller
        that does not read the state (Controller.reads_state), on the struct-packed path."""
        self.ahead_ok = self.joint_fast and not getattr(controller, "reads_state", True)
        self.ahead, self.ready = NOTHING, None


NOTHING = object()  # RunState.ahead when nothing was computed ahead (None is an output too)


class Raised:
    """What a controller raised while it ran ahead: raised again in the cycle it was for."""

    __slots__ = ("error",)

    def __init__(self, error: BaseException) -> None:
        self.error = error
