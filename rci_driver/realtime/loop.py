"""The 1 kHz cycle: receive a state, ask the controller, shape the answer, send it.

Semantics follow the vendor client (rci-wire.md section 6) where they are safe, and are stricter
where they are not:
* every command carries the message_id of the state it answers;
* no state within the timeout: nothing is sent (counted as `resends`, the vendor client's name
  for it). The vendor client sends its next sample with the same id instead, and re-sending the
  last command would be worse: a controller timing commands by arrival (rci-wire.md 6.7) runs
  that as a cycle without motion, then a double step. With nothing sent, both rules the
  controller may have (arrival, or first command per id) see the answer to the next state as
  the right number of samples on: the shaper steps by the message_id difference, which is the
  time that passed when the state was late or lost on the way (tests: test_control.py under
  both simulator policies with state stalls);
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
  are handed to `on_unanswered` (so a recorder still sees every state);
* the robot ends the motion itself (robot mode no longer MOVE without an error bit: motors
  powered off from outside, a StopMove from elsewhere): MotionEnded;
* a finished motion is brought to rest by the shaper before the loop returns (the manual requires
  zero velocity and acceleration at the end), then the caller sends StopMove.
The cycle, from the datagram's arrival: header checks on the record's bytes, the controller,
the shaper, the command packed into its bytes, the send; only then statistics, the log of the
last cycles and the host's hook (snapshot, recording). Joint outputs in the steady pass go
through on Python floats and struct (no numpy call between arrival and send). While the next
state is due the loop busy-polls (`LoopConfig.spin`) and warms that path (a dry run of the
shaper and the packing, every link.WARM_EVERY), so the cycle does not start on cold caches.
At real-time priority it spins only with one of the machine's spin slots (rt.SpinClaim: one core
fewer than there are, shared by every loop on the machine), yields on every poll of the spin to
tasks of the same priority, and never spins past the state's deadline: a late state is waited
for asleep. Nothing here logs, locks or allocates per cycle beyond small numpy temporaries in
the non-steady shaping paths.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from rci_driver import protocol as wire
from rci_driver.errors import ControlError, NotConnected
from rci_driver.scheduling import SpinClaim, at_realtime_priority
from rci_driver.shaping import (
    CartesianShaper,
    JointShaper,
    ShapingConfig,
    ShapingError,
    TorqueShaper,
)
from rci_driver.spec import RobotSpec


class OutputKind(Enum):
    JOINT = "joint"  # n joint positions (joint position and joint impedance control)
    CARTESIAN = "cartesian"  # a 4x4 TCP pose, optionally with an elbow angle
    TORQUE = "torque"  # n joint torques on top of the robot's gravity compensation


KIND_OF_CONTROLLER = {
    wire.ControllerMode.JOINT_POSITION: OutputKind.JOINT,
    wire.ControllerMode.JOINT_IMPEDANCE: OutputKind.JOINT,
    wire.ControllerMode.CARTESIAN_POSITION: OutputKind.CARTESIAN,
    wire.ControllerMode.CARTESIAN_IMPEDANCE: OutputKind.CARTESIAN,
    wire.ControllerMode.TORQUE: OutputKind.TORQUE,
}


class MotionFinished:
    """Wrap a callback's last output to end the motion (the SDK's MotionFinished)."""

    __slots__ = ("output",)

    def __init__(self, output) -> None:
        self.output = output


class Controller:
    """What the loop runs each cycle. Subclass, or use `CallbackController` for a function.

    `update` returns joint positions (n), a 4x4 pose or (pose, psi), or joint torques (n), by
    `kind`; or MotionFinished(output) to end the motion.
    """

    name = "controller"
    kind = OutputKind.JOINT

    def start(self, state: wire.RobotState) -> None:
        """Called once with the first state, before the first update."""

    def update(self, state: wire.RobotState, dt: float):
        raise NotImplementedError


class CallbackController(Controller):
    """A plain function `callback(state, dt) -> output` as a Controller."""

    def __init__(self, callback: Callable, kind: OutputKind, name: str = "callback") -> None:
        self.callback = callback
        self.kind = kind
        self.name = name

    def update(self, state, dt):
        return self.callback(state, dt)


class MotionEnded(ControlError):
    """The robot left MOVE during control without an error bit (e.g. motors off from outside)."""


class LoopPolicy(Enum):
    STOP = "stop"  # a controller fault brings the arm to rest, then the loop raises
    HOLD = "hold"  # a controller fault holds this cycle; the loop goes on calling it


@dataclass
class LoopConfig:
    shaping: ShapingConfig = field(default_factory=ShapingConfig)
    state_timeout: float = 0.001  # s without a state: counted (nothing is sent); receive again
    lost_timeout: float = 0.1  # s without any state: the link is lost, the loop raises
    late_budget: float = 0.0008  # s a controller may take before the cycle counts as late
    late_limit: int = 20  # consecutive late cycles that make the controller faulty
    late_time_limit: float = 0.015  # s spent in 3+ consecutive late cycles: faulty (slow)
    # s before the next state is due from which the wait busy-polls instead of sleeping (a
    # halted virtual CPU wakes late; 0 = always sleep). Costs about this share of one core. At
    # real-time priority only with a spin slot (rt.SpinClaim), else the loop sleeps.
    spin: float = 0.0003
    on_controller_error: LoopPolicy = LoopPolicy.STOP
    log_length: int = 50
    stats_length: int = 1 << 16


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
        self.last_fault = ""  # what the controller did wrong last (not written per cycle)

    def add(self, ns: int) -> None:
        self.response_ns[self.count % len(self.response_ns)] = ns
        self.count += 1

    def percentiles(self) -> dict:
        """p50/p99/p99.9/max in seconds over the retained window (not for the hot path)."""
        n = min(self.count, len(self.response_ns))
        if n == 0:
            return {"p50": 0.0, "p99": 0.0, "p999": 0.0, "max": 0.0, "samples": 0}
        r = self.response_ns[:n] * 1e-9
        p = np.percentile(r, [50, 99, 99.9])
        return {"p50": p[0], "p99": p[1], "p999": p[2], "max": float(r.max()), "samples": n}

    def summary(self) -> dict:
        return {"cycles": self.count, "resends": self.resends,
                "controller_errors": self.controller_errors, "late": self.late,
                "refused": self.refused, "stale": self.stale, "skipped": self.skipped,
                "last_fault": self.last_fault,
                "response": self.percentiles()}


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
        n = self.config.log_length
        self._state_log = np.zeros(n, dtype=wire.STATE_DTYPE)
        self._cmd_log = np.zeros(n, dtype=wire.COMMAND_DTYPE)
        self._log_count = 0
        self.stop_requested = False
        self.on_cycle = on_cycle
        self.on_unanswered = on_unanswered
        self._spare = wire.new_state()
        self.controller: Controller | None = None
        self._next: Controller | None = None
        self.spinning = False  # the last run busy-polled before states (see LoopConfig.spin)
        # The bytes of the records, for the hot path's struct packing and memoryview copies.
        self._cmd_mv = memoryview(self._cmd.reshape(1).view(np.uint8))
        self._state_mv = memoryview(self._state.reshape(1).view(np.uint8))
        self._state_log_mv = memoryview(self._state_log.view(np.uint8))
        self._cmd_log_mv = memoryview(self._cmd_log.view(np.uint8))
        self._scratch = bytearray(wire.COMMAND_SIZE)  # _warm(): packed, never sent
        self._warm_n = np.zeros(self.packing.n)
        c_at, s_at = wire.COMMAND_DTYPE.fields, wire.STATE_DTYPE.fields
        pose = slice(c_at["toolTobase_pos_c"][1], c_at["toolTobase_pos_c"][1] + 128)
        self._pose_c, self._q_at = pose, c_at["q_c"][1]
        self._pose_m = slice(s_at["toolTobase_pos_m"][1], s_at["toolTobase_pos_m"][1] + 128)
        self._pack_id = struct.Struct(">Q").pack_into
        # n joint positions straight into q_c (slots 0..n-1; the unused slot stays 0)
        self._pack_q = (struct.Struct(f"<{self.packing.n}d").pack_into
                        if self.packing._contiguous else None)

    # -- the log of the last cycles, for ControlError -------------------------------------
    def _log(self) -> None:
        i = self._log_count % len(self._state_log)
        S, C = wire.STATE_SIZE, wire.COMMAND_SIZE
        self._state_log_mv[i * S : i * S + S] = self._state_mv
        self._cmd_log_mv[i * C : i * C + C] = self._cmd_mv
        self._log_count += 1

    def recent(self) -> list[tuple[wire.RobotState, np.ndarray]]:
        """The last states and the commands that answered them, oldest first."""
        n = len(self._state_log)
        count = min(self._log_count, n)
        start = self._log_count - count
        out = []
        for k in range(start, self._log_count):
            i = k % n
            out.append((wire.RobotState(self._state_log[i].copy(), self.packing),
                        self._cmd_log[i].copy()))
        return out

    @property
    def state(self) -> wire.RobotState:
        """The newest state (a view; valid until the next cycle)."""
        return self._view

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
        """Write the shaped output into the command record as rci-wire.md section 5 says."""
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
        """Hand over to `controller` at the next cycle, seeded from the measured state and
        through the same shaper (so no jump). It must produce the same kind of output."""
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
        changing anything: run in the spin just before a state is due."""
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
            self.on_unanswered(rec)

    def _drain(self) -> None:
        """Pass over every queued state (each to on_unanswered)."""
        while self.udp.recv_state(self._spare, 0.0):
            self._unanswered(self._spare)

    def _catch_up(self) -> None:
        """States queued behind the one just received (a late cycle): keep the newest."""
        spare, state = self._spare, self._state
        while self.udp.recv_state(spare, 0.0):
            self.stats.skipped += 1
            if spare["message_id"] > state["message_id"]:
                self._unanswered(state)
                state[...] = spare
            else:
                self._unanswered(spare)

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
        try:
            return self._run(controller)
        finally:
            self._shaper = self._warm_q = None
            if claim is not None:
                claim.release()

    _polite = False
    _shaper = None
    _warm_q = None

    def _run(self, controller: Controller) -> wire.RobotState:
        cfg = self.config
        cycle = self.spec.cycle_time
        self.wait_first_state()
        self._check_errors()
        self._unanswered(self._state)  # the motion starts on the next one
        kind = controller.kind
        shaper = self._shaper = self._make_shaper(kind)
        # joint outputs: the steady pass hands over its floats, packed by struct (_fill)
        joint_fast = kind is OutputKind.JOINT and self._pack_q is not None
        shape = shaper.shape_values if joint_fast else shaper.shape
        self._cmd[...] = 0
        self.controller = controller
        controller.start(self._view)
        self._drain()  # states that queued while start() ran are stale: answer fresh ones
        last_id = int(self._state["message_id"])
        finishing = False
        late_run = 0
        late_ns = 0  # time spent in the present run of late cycles
        seen_move = False
        target = None  # the last output the shaper accepted (a finished motion settles on it)
        failed: BaseException | None = None
        perf = time.perf_counter_ns
        t_state = perf()
        spin_lead = int((cycle - cfg.spin) * 1e9) if self.spinning else None
        late_budget_ns = cfg.late_budget * 1e9
        behind_ns = int(1.5 * cycle * 1e9)  # a later state than this: others may be queued
        probe, move_mode = self._probe, int(wire.RobotMode.MOVE)
        while True:
            spin_after = None if spin_lead is None else (t_state + spin_lead - perf()) * 1e-9
            if spin_after is not None and spin_after < 0:  # the state is late: wait asleep
                spin_after = None
            if not self._receive(cfg.state_timeout, spin_after):
                if perf() - t_state > cfg.lost_timeout * 1e9:
                    raise NotConnected(
                        f"no RobotState for {cfg.lost_timeout * 1000:.0f} ms during control")
                if self.stats.count:  # nothing is sent: see the module docstring
                    self.stats.resends += 1
                if self.on_cycle is not None:
                    self.on_cycle(False)
                continue
            t_prev, t_state = t_state, perf()
            if t_state - t_prev > behind_ns:  # woken late or a slow cycle: answer the newest
                self._catch_up()
            if probe.has_errors():
                self._check_errors()
            mid = probe.message_id()
            if mid <= last_id:  # a duplicated or reordered datagram: never answer the past
                self.stats.stale += 1
                self._unanswered(self._state)
                continue
            if probe.robot_mode() == move_mode:
                seen_move = True
            elif seen_move:
                self._unanswered(self._state)
                self._log()
                mode = wire.RobotMode(int(self._state["robot_mode"])).name
                raise MotionEnded([], self.recent(), message=(
                    f"the robot ended the motion (robot mode {mode}, no error bit): motors "
                    "powered off from outside, or a StopMove from another client"))
            steps = mid - last_id  # > 1 after lost states: the shaper differentiates over them
            dt = steps * cycle
            last_id = mid
            if self._next is not None:
                controller, self._next = self._next, None
                self.controller = controller
                controller.start(self._view)
            psi = None
            if finishing or self.stop_requested:
                resting = failed or self.stop_requested or kind is OutputKind.TORQUE
                shaped = shaper.hold(steps) if resting else shaper.shape(target, steps)
                finishing = True
            else:
                try:
                    out = controller.update(self._view, dt)
                    if isinstance(out, MotionFinished):
                        out = out.output
                        finishing = True
                    if kind is OutputKind.CARTESIAN and isinstance(out, tuple):
                        out, psi = out
                    took = perf() - t_state
                    if took > late_budget_ns:
                        self.stats.late += 1
                        late_run += 1
                        late_ns += took
                        if late_run >= cfg.late_limit or (
                                late_run > 2 and late_ns > cfg.late_time_limit * 1e9):
                            raise TimeoutError(
                                f"{controller.name} took longer than "
                                f"{cfg.late_budget * 1e3:.1f} ms in {late_run} cycles in a row "
                                f"({late_ns * 1e-6:.1f} ms in all; the budget is one cycle)")
                    else:
                        late_run = late_ns = 0
                    shaped = shape(out, steps)
                    target = out
                except ShapingError as e:
                    self.stats.refused += 1
                    self._fault(f"{controller.name}: {e}")
                    shaped = shaper.hold(steps)
                    failed = failed or (e if cfg.on_controller_error is LoopPolicy.STOP else None)
                except Exception as e:  # noqa: BLE001 - a controller fault must not reach the robot
                    self._fault(f"{controller.name} raised {type(e).__name__}: {e}")
                    shaped = shaper.hold(steps)
                    failed = failed or (e if cfg.on_controller_error is LoopPolicy.STOP else None)
                if failed:
                    finishing = True
            self._fill(kind, shaped, psi, mid)
            self.udp.send_command(self._cmd_mv)
            self.stats.add(perf() - t_state)
            if joint_fast:
                self._warm_q = shaped
            self._log()
            if self.on_cycle is not None:
                self.on_cycle(True)
            if finishing and shaper.at_rest():
                break
        if failed is not None:
            raise ControlError([], self.recent(), message=self.stats.last_fault) from failed
        return self._view
