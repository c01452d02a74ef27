"""The 1 kHz cycle: receive a state, ask the controller, shape the answer, send it.

Semantics follow the vendor client where they are safe, and are stricter where they are not:
* every command carries the message_id of the state it answers;
* no state within the timeout: nothing is sent (counted as `resends`, the vendor client's name
  for it). The vendor client sends its next sample with the same id instead, and re-sending the
  last command would be worse: a controller timing commands by arrival (each command is the
  next cycle's, whatever its id) runs that as a cycle without motion, then a double step. With
  nothing sent, both rules the controller may have (arrival, or first command per id) see the
  answer to the next state as the right number of samples on: the shaper steps by the
  message_id difference, which is the time that passed when the state was late or lost on the
  way (tested under both simulator policies with state stalls);
* any error bit: the loop stops and raises ControlError with the bits by name and the last 50
  states and commands;
* every output is shaped (NaN refused, soft limits, velocity/acceleration/jerk, low-pass) so it
  cannot trip a limit reflex; a callback that raises or returns garbage is replaced by the
  shaper's `hold()` (a jerk-limited stop), and by policy either stops the loop or goes on; one
  that overruns its budget is counted (its output still goes out: an OS preemption is not its
  fault), and one that overruns `late_limit` cycles in a row, or for `late_time_limit` s in a
  row (from the third late cycle: a slow plugin, before the robot counts its commands lost), is
  treated as a fault;
* behind after a slow cycle (states queued): only the newest state is answered, the older ones
  are handed to `on_unanswered` after its send (so a recorder still sees every state, in order);
* the robot ends the motion itself (robot mode no longer MOVE without an error bit: motors
  powered off from outside, a StopMove from elsewhere): MotionEnded;
* a finished motion is brought to rest by the shaper before the loop returns (the robot requires
  zero velocity and acceleration at the end of a motion), then the caller sends StopMove.
The cycle, in the named steps of `RealtimeLoop._run`: receive (the datagram), decide (header
checks on the record's bytes: errors, stale ids, the robot mode), shape (the controller, the
shaper), fill (the command packed into its bytes), send; only then account (statistics, the log
of the last cycles and the host's hook: snapshot, recording). Joint outputs in the steady pass go
through on Python floats and struct (no numpy call between arrival and send). While the next
state is due (from `LoopConfig.spin` before its place on the grid the states arrive on: the
earliest arrivals, kept in `_account`) the loop busy-polls and warms that path (a dry run of the
shaper and the packing, every link.WARM_EVERY), so the cycle does not start on cold caches; a
late state is busy-polled for up to LoopConfig.late_spin past its place, one under the loop's
priority (a halted CPU would wake late for it too).
A controller that does not read the state (Controller.reads_state = False: a trajectory in time)
runs a cycle ahead: right after a send it is asked for the next cycle's output and the shaper
proposes that output's command (JointShaper.propose); the state's arrival then only adds the
id and the measured pose and sends, and the shaper keeps the proposal (accept). Anything else
(lost states in between, a hand-over, a proposal the steady pass could not make) falls back to
the cycle above, with the controller asked once more for the rest of the time. Its way to rest
after MotionFinished (the shaper settling on its last output) is proposed ahead the same way.
At real-time priority it spins only with one of the machine's spin slots (SpinClaim: one core
fewer than there are, shared by every loop on the machine), at its own priority (or, with
LoopConfig.spin_low, at the lowest real-time one until its state arrives: SpinPriority),
yields on every poll of the spin to tasks of the same priority, and never spins more than
late_spin past the state's place: a later or lost state is waited for asleep. Nothing here
logs, locks or allocates per cycle beyond small numpy temporaries in the non-steady shaping
paths.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable

import numpy as np

from rci_driver import protocol as wire
from rci_driver.errors import ControlError, LinkGap, MotionEnded, NotConnected
from rci_driver.realtime.config import LoopConfig, LoopPolicy
from rci_driver.realtime.controller import (
    KIND_OF_CONTROLLER,
    CallbackController,
    CartesianTarget,
    Controller,
    MotionFinished,
    OutputKind,
)
from rci_driver.realtime.run_state import NOTHING, Raised, RunState
from rci_driver.realtime.stats import CycleLog, CycleStats
from rci_driver.scheduling import SpinClaim, SpinPriority, at_realtime_priority
from rci_driver.shaping import (
    CartesianShaper,
    JointShaper,
    ShapingError,
    TorqueShaper,
)
from rci_driver.spec import RobotSpec

__all__ = ["KIND_OF_CONTROLLER", "CallbackController", "CartesianTarget", "Controller",
           "CycleStats", "LoopConfig", "LoopPolicy", "MotionFinished", "OutputKind", "RealtimeLoop"]


SHIFT_STATES = 4  # states in a row later than a quarter period that move the arrival grid
PASSED_OVER = 4  # states a late cycle's catch-up keeps for on_unanswered until after its send


class RealtimeLoop:
    """Runs one motion: `run(controller)` returns when it finished, or raises."""

    def __init__(self, udp, spec: RobotSpec, config: LoopConfig | None = None,
                 on_cycle: Callable[[bool], None] | None = None,
                 on_unanswered: Callable[[np.ndarray], None] | None = None) -> None:
        """`on_cycle(sent)` runs after each cycle's send (sent=False on a state timeout): the
        hook through which a host publishes snapshots; it must be as cheap as the cycle.
        `on_unanswered(record)` gets each state received but not answered (drained at the
        start, passed over when behind, duplicated or reordered), for a complete recording."""
        self.udp = udp
        self.spec = spec
        self.config = config or LoopConfig()
        self.packing = wire.JointPacking(spec.wire_slots)
        self.stats = CycleStats(self.config.stats_length)
        self._state = wire.new_state()
        self._view = wire.RobotState(self._state, self.packing)
        self._probe = wire.StateProbe(self._state)
        self._cmd = wire.new_command()
        # field views made once: a field lookup per cycle costs microseconds on a cold cache
        self._cmd_id, self._cmd_q = self._cmd["message_id"], self._cmd["q_c"]
        self._cmd_pose = self._cmd["toolTobase_pos_c"]
        self._state_pose = self._state["toolTobase_pos_m"]
        self.stop_requested = False
        self.on_cycle = on_cycle
        self.on_unanswered = on_unanswered
        self._spare = wire.new_state()
        self._spare_mv = memoryview(self._spare.reshape(1).view(np.uint8))
        self._spare_probe = wire.StateProbe(self._spare)
        # the states a catch-up passed over, kept for on_unanswered until after its send
        self._passed = [wire.new_state() for _ in range(PASSED_OVER)]
        self._passed_mv = [memoryview(r.reshape(1).view(np.uint8)) for r in self._passed]
        self._n_passed = 0
        self.controller: Controller | None = None
        self._next: Controller | None = None
        self.spinning = False  # the last run busy-polled before states (see LoopConfig.spin)
        # The bytes of the records, for the hot path's struct packing and memoryview copies.
        self._cmd_mv = memoryview(self._cmd.reshape(1).view(np.uint8))
        self._state_mv = memoryview(self._state.reshape(1).view(np.uint8))
        self._history = CycleLog(self.config.log_length, self.packing, self._state_mv,
                                 self._cmd_mv)
        self._log = self._history.add  # the state and command of this cycle, into the log
        self._scratch = bytearray(wire.COMMAND_SIZE)  # _warm(): packed, never sent
        self._ahead_mv = memoryview(bytearray(wire.COMMAND_SIZE))  # the command run ahead
        self._warm_n = np.zeros(self.packing.n)
        c_at, s_at = wire.COMMAND_DTYPE.fields, wire.STATE_DTYPE.fields
        pose = slice(c_at["toolTobase_pos_c"][1], c_at["toolTobase_pos_c"][1] + 128)
        self._pose_c, self._q_at = pose, c_at["q_c"][1]
        self._pose_m = slice(s_at["toolTobase_pos_m"][1], s_at["toolTobase_pos_m"][1] + 128)
        self._pack_id = struct.Struct(">Q").pack_into
        # n joint positions straight into q_c (slots 0..n-1; the unused slot stays 0)
        n = self.packing.n
        contiguous = bool(np.array_equal(self.packing.slots, np.arange(n)))
        self._pack_q = struct.Struct(f"<{n}d").pack_into if contiguous else None

    def recent(self) -> list[tuple[wire.RobotState, np.ndarray]]:
        """The last states and the commands that answered them, oldest first."""
        return self._history.recent()

    @property
    def state(self) -> wire.RobotState:
        """The newest state (a view; valid until the next cycle)."""
        return self._view

    @property
    def state_record(self) -> np.ndarray:
        """The newest state's record (wire.STATE_DTYPE; the next cycle overwrites it)."""
        return self._state

    @property
    def command_record(self) -> np.ndarray:
        """The last command sent (wire.COMMAND_DTYPE; the next cycle overwrites it)."""
        return self._cmd

    @property
    def packs_joints_by_struct(self) -> bool:
        """Joint outputs go into the command by struct (the joints fill slots 0..n-1)."""
        return self._pack_q is not None

    # -- shaping per kind -------------------------------------------------------------------
    def _make_shaper(self, kind: OutputKind):
        cfg = self.config.shaping
        if kind is OutputKind.JOINT:
            s = JointShaper(self.spec, cfg)
            s.reset(self._view.q.copy())
        elif kind is OutputKind.CARTESIAN:
            s = CartesianShaper(self.spec, cfg)
            s.reset(self._view.toolTobase_pos_m.copy())
        else:
            s = TorqueShaper(self.spec, cfg)
            s.reset()
        return s

    def _fill(self, kind: OutputKind, shaped, psi, mid: int) -> None:
        """Write the shaped output into the fields the controller mode reads (q_c; the TCP pose
        and elbow angle; tau_c); a position mode's other target carries the measured value."""
        cmd = self._cmd
        if kind is OutputKind.JOINT and self._pack_q is not None:  # the hot path: struct only
            mv = self._cmd_mv
            self._pack_id(mv, 0, mid)
            self._pack_q(mv, self._q_at, *shaped)
            mv[self._pose_c] = self._state_mv[self._pose_m]
            return
        self._cmd_id[...] = mid
        if kind is OutputKind.JOINT:
            self.packing.pack(self._cmd_q, shaped)
            np.copyto(self._cmd_pose, self._state_pose)
        elif kind is OutputKind.CARTESIAN:
            cmd["q_c"] = self._state["q"]
            cmd["toolTobase_pos_c"] = np.ravel(shaped)
            if psi is None:
                cmd["psi_valid"] = 0
                cmd["psi_c"] = 0.0
            else:
                cmd["psi_valid"] = 1
                cmd["psi_c"] = psi
        else:
            self.packing.pack(cmd["tau_c"], shaped)

    def replace(self, controller: Controller) -> None:
        """Hand over to `controller` after the next send: started with the state that send
        answered, it answers the ones after, through the same shaper (so no jump). It must
        produce the same kind of output."""
        if self.controller is not None and controller.kind is not self.controller.kind:
            raise ValueError(f"{controller.name} outputs {controller.kind.value}, the running "
                             f"{self.controller.name} outputs {self.controller.kind.value}")
        self._next = controller

    def _fault(self, what: str) -> None:
        self.stats.controller_errors += 1
        self.stats.last_fault = what

    # -- the cycle --------------------------------------------------------------------------
    def _receive(self, timeout: float, spin_after: float | None = None) -> bool:
        return self.udp.recv_state(self._state, timeout, spin_after, self._warm, self._polite)

    def _warm(self) -> None:
        """Touch what the next cycle uses (header probe, shaper's steady pass, packing) without
        changing anything: run in the spin just before a state is due (which it starts, with
        LoopConfig.spin_low, at the lowest real-time priority: scheduling.SpinPriority)."""
        if self._spin_priority is not None:
            self._spin_priority.lower()
        probe = self._probe
        probe.has_errors()
        mid = probe.message_id()
        probe.robot_mode()
        np.add(self._view.q, 0.0, out=self._warm_n)  # what a controller reads first, and numpy
        shaper = self._shaper
        if shaper is None:
            return
        warm = getattr(shaper, "warm", None)
        if warm is not None:
            warm()
        if self._warm_q is not None:  # joint outputs packed by struct
            mv = self._scratch
            self._pack_id(mv, 0, mid)
            self._pack_q(mv, self._q_at, *self._warm_q)
            mv[self._pose_c] = self._state_mv[self._pose_m]

    def _unanswered(self, rec: np.ndarray) -> None:
        if self.on_unanswered is not None:
            if self._n_passed:
                self._hand_passed()  # the host sees the states in the order they came
            self.on_unanswered(rec)

    def _pass_over(self, rec_bytes: memoryview) -> None:
        """A state a catch-up passes over: its bytes kept for on_unanswered after the send
        (_hand_passed), so that the late cycle's answer waits only on the receives."""
        if self.on_unanswered is None:
            return
        if self._n_passed == PASSED_OVER:
            self._hand_passed()
        self._passed_mv[self._n_passed][:] = rec_bytes
        self._n_passed += 1

    def _hand_passed(self) -> None:
        n, self._n_passed = self._n_passed, 0
        for rec in self._passed[:n]:
            self.on_unanswered(rec)

    def _drain(self) -> int | None:
        """Pass over every queued state (each to on_unanswered); the newest one's id, if any."""
        newest = None
        while self.udp.recv_state(self._spare, 0.0):
            self._unanswered(self._spare)
            newest = max(int(self._spare["message_id"]), newest or 0)
        return newest

    def _catch_up(self) -> None:
        """States queued behind the one just received (a late cycle): keep the newest. On the
        records' bytes, the others handed to on_unanswered after the send: before, this was
        numpy record copies and the host's publishing of each state passed over, between the
        late cycle's state and its answer."""
        spare, probe, spare_probe = self._spare, self._probe, self._spare_probe
        state_mv, spare_mv = self._state_mv, self._spare_mv
        while self.udp.recv_state(spare, 0.0):
            self.stats.skipped += 1
            if spare_probe.message_id() > probe.message_id():
                self._pass_over(state_mv)
                state_mv[:] = spare_mv
            else:
                self._pass_over(spare_mv)

    def wait_first_state(self) -> wire.RobotState:
        """Discard queued states and wait for a fresh one (avoids the vendor's stale burst)."""
        self._drain()
        if not self._receive(self.config.lost_timeout * 10):
            raise NotConnected("no RobotState from the controller while starting control")
        return self._view

    def _check_errors(self) -> None:
        if self._probe.has_errors():
            errors = self._state["errors"]
            self._unanswered(self._state)  # recorded too: it shows the fault
            self._log()  # the last entry is the state that carried the error
            raise ControlError(wire.error_names(errors), self.recent())

    def run(self, controller: Controller) -> wire.RobotState:
        """Run `controller` until it finishes, `stop_requested` is set, or an error stops it."""
        self._polite = at_realtime_priority()
        claim = SpinClaim() if self._polite and self.config.spin > 0 else None
        self.spinning = self.config.spin > 0 and (claim is None or claim.granted)
        slot = claim is not None and claim.granted
        self._spin_priority = SpinPriority() if slot and self.config.spin_low else None
        # a late state's spin: one under the loop's own priority, level with a simulator's
        # physics (which it yields to), above the state publisher and every normal process
        self._late_priority = SpinPriority(below=1) if slot else None
        try:
            return self._run(controller)
        finally:
            if self._n_passed:
                self._hand_passed()
            for priority in (self._spin_priority, self._late_priority):
                if priority is not None:
                    priority.restore()
            self._spin_priority = self._late_priority = None
            self._shaper = self._warm_q = None
            if claim is not None:
                claim.release()

    _polite = False
    _spin_priority: SpinPriority | None = None  # LoopConfig.spin_low, with a spin slot
    _late_priority: SpinPriority | None = None  # a late state's spin, with a spin slot
    _shaper = None
    _warm_q = None

    def _run(self, controller: Controller) -> wire.RobotState:
        """The cycles, each in the steps receive, decide, shape, fill, send, account; a
        controller that does not read the state is run and shaped a cycle ahead (ahead), so
        that its cycle after decide is only the send."""
        m = self._begin(controller)
        receive, decide, shape, fill, account, ahead = (
            self._receive_next, self._decide, self._shape_output, self._fill, self._account,
            self._run_ahead)
        send, command = self.udp.send_command, self._cmd_mv
        shaper = m.shaper
        pack_id, pose_c, pose_m = self._pack_id, self._pose_c, self._pose_m
        state_mv, early, stats = self._state_mv, self._ahead_mv, self.stats
        while True:
            if not receive(m) or not decide(m):
                continue
            shaped = m.ready
            if shaped is not None and m.steps == 1 and shaper.proposal is shaped:
                pack_id(early, 0, m.mid)  # its joints were packed after the last send
                early[pose_c] = state_mv[pose_m]
                send(early)
                shaper.accept()
                command[:] = early  # the command record is the one sent
                target, m.ahead, m.ready = m.ahead, NOTHING, None
                if type(target) is MotionFinished:  # its last output: on to rest from here
                    target, m.finishing = target.output, True
                m.target = target
                stats.ahead += 1
            else:
                shaped = shape(m)
                fill(m.kind, shaped, m.psi, m.mid)
                send(command)
            account(m, shaped)
            if self._next is not None:
                self._hand_over(m)
            if m.finishing:
                if shaper.at_rest():
                    break
                if m.ahead_ok and m.failed is None and not self.stop_requested:
                    self._settle_ahead(m)
            elif m.ahead_ok and not self.stop_requested:
                ahead(m)
        if m.failed is not None:
            raise ControlError([], self.recent(), message=self.stats.last_fault) from m.failed
        return self._view

    def _begin(self, controller: Controller) -> RunState:
        """A fresh state without errors, the shaper seeded from it, the controller started."""
        self.wait_first_state()
        self._check_errors()
        self._unanswered(self._state)  # the motion starts on the next one
        kind = controller.kind
        shaper = self._shaper = self._make_shaper(kind)
        self._cmd[...] = 0
        self._ahead_mv[:] = self._cmd_mv
        self.controller = controller
        controller.start(self._view)
        m = RunState(controller, shaper, self.config, self.spec.cycle_time, self.spinning,
                     self.packs_joints_by_struct, int(self._state["message_id"]))
        if m.ahead_ok:
            self._run_ahead(m)  # the first cycle's output, too
        newest = self._drain()  # states that queued while start() ran are stale: answer fresh ones
        if newest is not None and newest > m.last_id:
            # and the motion starts after the newest of them: nothing was commanded yet, the arm
            # is where the shaper was seeded, so the first answer is one cycle's step (not a
            # step over the states passed over, which took the general path of the shaper,
            # ~150-350 µs, for the first three cycles instead of the output computed ahead)
            m.last_id = m.mid = newest
        return m

    def _receive_next(self, m: RunState) -> bool:
        """Wait for the next state (busy-polling from shortly before it is due); False when
        none came within the state timeout (counted; nothing is sent: see the module
        docstring). Behind after a slow cycle: keep only the newest of the queued states."""
        perf = time.perf_counter_ns
        spin_after = spin_until = None
        warm, late = self._warm, self._late_priority
        # The spin is timed by the arrival grid (_account), not by the last state's arrival:
        # then the spin after a late state started late by as much, and the next state, on
        # time, woke a halted CPU; and each spin lasted `spin` plus the states' usual lateness.
        # A late state is spun for (at once, without the warm-up) up to late_spin past its
        # place, one under the loop's priority (a simulator's physics on this core, maybe what
        # makes it late, goes first); later than that, or lost, it is waited for asleep, at
        # the loop's own priority from the next receive on.
        if m.spin_lead is not None:
            now = perf()
            spin_until = (m.t_due + m.spin_end - now) * 1e-9
            if spin_until <= 0:
                spin_until = None
            else:
                spin_after = (m.t_due + m.spin_lead - now) * 1e-9
                if spin_after < 0:
                    spin_after, warm = 0.0, None
                    if late is not None:
                        late.lower()
        # self._receive(), one call less: this runs every cycle
        received = self.udp.recv_state(self._state, self.config.state_timeout, spin_after, warm,
                                       self._polite, spin_until)
        # the cycle's work, or a timeout's, at the loop's own priority (in its time)
        if late is not None and late.low:
            late.restore()
        if not received:
            m.waits += 1
            if m.waits >= m.lost_waits and perf() - m.t_state > m.lost_ns:
                raise NotConnected(f"no RobotState for {self.config.lost_timeout * 1000:.0f} ms "
                                   "during control")
            if self.stats.count:
                self.stats.resends += 1
            if self.on_cycle is not None:
                self.on_cycle(False)
            return False
        t_prev = m.t_state
        m.t_state = perf()
        m.waits = 0
        spin_priority = self._spin_priority
        if spin_priority is not None and spin_priority.low:
            spin_priority.restore()
        if m.t_state - t_prev > m.behind_ns:  # woken late or a slow cycle: answer the newest
            self._catch_up()
        return True

    def _decide(self, m: RunState) -> bool:
        """Whether the state just received is answered: an error bit raises ControlError, a
        duplicated or reordered one is passed over, the robot leaving MOVE raises MotionEnded.
        Sets the cycle's id and steps."""
        probe = self._probe
        if probe.has_errors():
            self._check_errors()
        mid = probe.message_id()
        if mid <= m.last_id:  # never answer the past
            self.stats.stale += 1
            self._unanswered(self._state)
            return False
        if probe.robot_mode() == _MOVE:
            m.seen_move = True
        elif m.seen_move:
            self._motion_ended()
        m.steps = mid - m.last_id  # > 1 after lost states: the shaper differentiates over them
        if m.steps > m.max_steps and m.target is not None:  # past the coast, after commands
            self._gap(m, mid - m.last_id - 1, f"states {m.last_id + 1}..{mid - 1} unanswered")
        m.mid = m.last_id = mid
        return True

    def _hand_over(self, m: RunState) -> None:
        """After a send: the replacing controller takes over, started with the state just
        answered (as the first one is started with a state it does not answer), so that each
        update's dt is the time since the state the last output answered, or since start."""
        m.controller, self._next = self._next, None
        self.controller = m.controller
        m.ahead_for(m.controller)  # what the last one computed ahead is not this one's
        m.controller.start(self._view)

    def _gap(self, m: RunState, gap: int, what: str) -> None:
        """After `gap` cycles without a command, past the robot's coast: raise LinkGap if the
        answer would be a step (the cycles past the coast at the last command's velocity) over
        max_gap_step. `what` says where the gap was."""
        velocity = getattr(m.shaper, "velocity", None)  # torque commands: none
        if velocity is None:
            return
        cfg = self.config
        step = (gap - cfg.coast_cycles) * m.cycle * float(np.abs(velocity).max())
        if step <= cfg.max_gap_step:
            return
        self._unanswered(self._state)
        self._log()
        raise LinkGap([], self.recent(), message=(
            f"no command reached the robot for {gap} cycles ({what}: the host stalled this "
            "process, or the states were lost); past its "
            f"coast of {cfg.coast_cycles} cycles the robot has stopped its target, and an answer "
            f"would be a step of {step * 1e3:.1f} mm or mrad, over max_gap_step "
            f"{cfg.max_gap_step * 1e3:.1f}: the motion is stopped (StopMove)"))

    def _motion_ended(self) -> None:
        self._unanswered(self._state)
        self._log()
        mode = wire.RobotMode(int(self._state["robot_mode"])).name
        raise MotionEnded([], self.recent(), message=(
            f"the robot ended the motion (robot mode {mode}, no error bit): motors "
            "powered off from outside, or a StopMove from another client"))

    def _shape_output(self, m: RunState):
        """This cycle's output through the shaper: the controller's, or once the motion is
        finishing the way to rest. A controller fault is held (and, by policy, finishes)."""
        steps = m.steps
        m.psi = None
        m.ready = None
        if m.finishing or self.stop_requested:
            m.finishing, m.ahead = True, NOTHING
            if m.failed or self.stop_requested or m.kind is OutputKind.TORQUE:
                return m.shaper.hold(steps)
            return m.shaper.shape(m.target, steps)
        controller = m.controller
        try:
            now = m.ahead is NOTHING  # else the controller ran ahead (timed then)
            out = (controller.update(self._view, steps * m.cycle) if now
                   else self._ahead_output(m, steps))
            if isinstance(out, MotionFinished):
                out = out.output
                m.finishing = True
            if m.kind is OutputKind.CARTESIAN and isinstance(out, tuple):
                if type(out) is not CartesianTarget:
                    raise TypeError("a Cartesian output is a 4x4 pose or CartesianTarget(pose, "
                                    f"elbow), not a {type(out).__name__}")
                out, m.psi = out
            if now:  # the answer waited on the controller: a stall here is a gap in the commands
                took = time.perf_counter_ns() - m.t_state
                if took > m.coast_ns:
                    self._gap(m, int(took * 1e-9 / m.cycle), f"the answer to state {m.mid} not "
                              f"ready until {took * 1e-6:.1f} ms after it")
                self._timed(m, took)
            shaped = m.shape(out, steps)
            m.target = out
            return shaped
        except LinkGap:
            raise
        except ShapingError as e:
            self.stats.refused += 1
            return self._hold_fault(m, e, f"{controller.name}: {e}")
        except Exception as e:  # noqa: BLE001 - a controller fault must not reach the robot
            return self._hold_fault(m, e, f"{controller.name} raised {type(e).__name__}: {e}")

    def _ahead_output(self, m: RunState, steps: int):
        """The output the controller gave a cycle ahead, when it was not sent as proposed:
        `steps` - 1 more cycles of it after lost states (its dts add up to the time between
        the states), or what it raised."""
        out, m.ahead = m.ahead, NOTHING
        if type(out) is Raised:
            raise out.error
        if steps > 1 and not isinstance(out, MotionFinished):
            out = m.controller.update(self._view, (steps - 1) * m.cycle)
        return out

    def _run_ahead(self, m: RunState) -> None:
        """Right after a send: the controller's output for the next cycle (it does not read
        the state), shaped as the shaper's proposal and packed into the command, so that the
        next cycle only adds its id and sends. A fault is kept for that cycle to handle."""
        perf = time.perf_counter_ns
        t0 = perf()
        try:
            out = m.controller.update(self._view, m.cycle)
            self._timed(m, perf() - t0)
        except Exception as e:  # noqa: BLE001 - handled in the cycle it was for
            m.ahead = Raised(e)
            return
        m.ahead = out
        self._propose(m, out.output if type(out) is MotionFinished else out)

    def _settle_ahead(self, m: RunState) -> None:
        """Right after a send of a finishing motion: the next cycle's way to rest (the shaper
        settling on the last output) proposed now, as _run_ahead does for a running controller:
        the dozens of cycles of a move's low-pass tail were otherwise shaped between a state's
        arrival and its answer (session 17's demo: 40-70 µs a cycle against 20 ahead, the
        slowest cycles of every move)."""
        m.ahead = m.target
        self._propose(m, m.target)

    def _propose(self, m: RunState, out) -> None:
        """`out` shaped as the shaper's proposal for the next cycle, packed into the command
        run ahead (m.ready: None when the shaper is not in its steady pass)."""
        ready = m.ready = m.shaper.propose(out)
        if ready is not None:
            self._pack_q(self._ahead_mv, self._q_at, *ready)

    def _timed(self, m: RunState, took: int) -> None:
        """One controller call took `took` ns: late beyond the budget, else the late run ends."""
        if took > m.late_budget_ns:
            self._late(m, took)
        elif m.late_run:
            m.late_run = m.late_ns = 0

    def _late(self, m: RunState, took: int) -> None:
        """Count a controller that overran its budget; raise when it keeps doing so."""
        cfg = self.config
        self.stats.late += 1
        m.late_run += 1
        m.late_ns += took
        if m.late_run >= cfg.late_limit or (
                m.late_run > 2 and m.late_ns > cfg.late_time_limit * 1e9):
            raise TimeoutError(
                f"{m.controller.name} took longer than {cfg.late_budget * 1e3:.1f} ms in "
                f"{m.late_run} cycles in a row ({m.late_ns * 1e-6:.1f} ms in all; the budget "
                "is one cycle)")

    def _hold_fault(self, m: RunState, error: BaseException, what: str):
        """The shaper's hold for a faulty cycle; by policy the motion then finishes."""
        self._fault(what)
        if self.config.on_controller_error is LoopPolicy.STOP:
            m.failed = error
            m.finishing = True
        return m.shaper.hold(m.steps)

    def _account(self, m: RunState, shaped) -> None:
        """After the send: the response time, the warm-up's values, the log, the host's hook."""
        self.stats.add(time.perf_counter_ns() - m.t_state)
        # the arrival grid the spin is timed by (RealtimeLoop._receive_next): a state that came
        # before its place on it moves it there, a later one by 1/64 of its lateness (so a
        # controller whose clock runs slow is followed, and one late state hardly counts);
        # SHIFT_STATES in a row later than a quarter period: the stream has moved (a
        # controller that skipped periods, as the simulator does when its host froze it), and
        # the grid moves by the least lateness among them (a receipt is late by the wake-up
        # too: the least late is the nearest to the arrivals)
        due = m.t_due + (m.mid - m.due_id) * m.cycle_ns
        late = m.t_state - due
        if late < 0 or m.due_id < 0:
            m.t_due, m.shifted = m.t_state, 0
        elif late > m.shift_ns:
            m.least_late = late if m.shifted == 0 else min(late, m.least_late)
            m.shifted += 1
            if m.shifted < SHIFT_STATES:
                m.t_due = due + (late >> 6)
            else:
                m.t_due, m.shifted = due + m.least_late, 0
        else:
            m.t_due, m.shifted = due + (late >> 6), 0
        m.due_id = m.mid
        if m.joint_fast:
            self._warm_q = shaped
        self._log()
        if self._n_passed:
            self._hand_passed()
        if self.on_cycle is not None:
            self.on_cycle(True)


_MOVE = int(wire.RobotMode.MOVE)
