"""The simulated controller's state and life, without I/O: motors, motions and hand guiding,
reflexes and stops, settings, and the 1 ms cycle that ties the parts together.

The server calls, once per cycle: `offer_command()` for each datagram that arrived (sim/inbox.py
keeps the one to run), `mark_sent()` once the state went out, the TCP handlers (sim/requests.py)
for each request, then `tick()`, which runs the chosen command (sim/execute.py), counts a
missed cycle (sim/loss.py), checks the measured motion, steps the physics and fills the next
state (sim/report.py). Every policy the protocol leaves open is documented in docs/sim.md and
tunable in SimOptions.
"""

from __future__ import annotations

import sys
from collections import deque

import numpy as np

from rci_driver import protocol as wire
from rci_driver.kinematics import RobotModel
from rci_driver.protocol import (
    ControllerMode,
    DragSpace,
    DragType,
    ErrorBit,
    FcFrameType,
    RobotMode,
    SafetyStopState,
    StartMotionMode,
)
from rci_driver.sim import arguments
from rci_driver.sim.execute import CARTESIAN_MODES, CommandExecutor
from rci_driver.sim.inbox import CommandInbox
from rci_driver.sim.limits import CommandChecks, Violation
from rci_driver.sim.loss import LossCounter
from rci_driver.sim.options import SimOptions, default_initial_q
from rci_driver.sim.physics import Mode, Physics
from rci_driver.sim.report import StateReport
from rci_driver.spec import RobotSpec, load_spec

C = ControllerMode
# the missed cycles by cause, each in the first that applies: the simulator itself woke late
# (this cycle or the one before: the client's answers then straddle its deadlines), which a
# controller that is never late would not have; no command arrived for the cycle (the client sent
# none in time); the commands that arrived could not run (stale, copies, future ids, malformed)
MISS_CAUSES = ("missed_while_late", "missed_silent", "missed_unusable")
COUNTERS = (
    "states_sent", "states_paused", "commands_received", "commands_executed", "stale_commands",
    "duplicate_commands", "future_commands", "idle_commands", "malformed_udp",
    "malformed_tcp", "rejected_sources", "missed_cycles", "longest_miss_run", "tcp_connections",
    "tcp_requests", "reflexes", "overruns", "send_errors",
    # command policy "arrival" (sim/inbox.py): answers to old states skipped at a motion's start,
    # executed commands repeating the previous one's id, commands passed over for a newer
    # arrival in the same cycle
    "stale_at_start", "resends_executed", "superseded",
    *MISS_CAUSES,
    # cycles with no command after a state the simulator itself sent late (its answer had less
    # than a period less 0.5 ms): not missed, as they would not be on a controller never late
    "excused_late_states",
)
# the newest missed cycles kept with their time (sim control `misses`): enough for a minute of a
# client that misses one cycle in a hundred
MISS_LOG = 1000
DI_COUNT = len(wire.DigitalInput)
DO_COUNT = len(wire.DigitalOutput)


class SimRobot:
    def __init__(self, options: SimOptions) -> None:
        self.options = options
        self.spec: RobotSpec = load_spec(options.model)
        spec, n = self.spec, self.spec.n
        self.n = n
        self.h = options.cycle_time
        self.packing = wire.JointPacking(spec.wire_slots)
        self.model = RobotModel(spec)
        q0 = self._initial_q()
        self.physics = Physics(spec, self.model, options, q0)
        self.checks = CommandChecks(spec, options.cycle_time, options.limit_margin,
                                    options.start_tolerance, options.strict_start)
        self.counters = dict.fromkeys(COUNTERS, 0)
        self.inbox = CommandInbox(options.command_policy == "arrival", self.counters)
        # offer_command(data, late=False): a datagram arrived (late: after this cycle's deadline,
        # so it belongs to the next); bound straight to the inbox, as it runs once per datagram
        self.offer_command = self.inbox.offer
        self.loss = LossCounter(options, self.counters)
        self.executor = CommandExecutor(self.model, self.physics, self.checks, self.packing,
                                        options, q0)
        self.errors = np.zeros(wire.N_ERRORS, dtype=np.uint8)
        self.last_error: dict | None = None
        self.last_rejection: dict | None = None
        self.di = [0] * DI_COUNT
        self.estop = SafetyStopState.NONE
        self.motor_on = False
        self.moving = False
        self.dragging = False
        self.ctrl: ControllerMode | None = None
        self.motion: StartMotionMode | None = None
        self.rebooting = False
        self.cycle = 0
        self.message_id = 0  # id of the state being prepared / just sent
        self.hold_id = False  # set by the server while a state hiccup keeps the state back
        self.woke_late = 0  # set by the server: the last two wake-ups' lateness, bit 0 this one
        self.wake = 0.0  # set by the server: this cycle's wake-up (time.monotonic())
        # set by the server: the state this cycle's commands answer went out too late to leave
        # its answer a period (less 0.5 ms) before this cycle's deadline
        self.short_window = False
        # (wake, index in MISS_CAUSES) of the newest missed cycles: when they fell, to set beside
        # what else happened on the machine then (bench/host_freezes.py)
        self.miss_log: deque[tuple[float, int]] = deque(maxlen=MISS_LOG)
        self.report = StateReport(self)
        self.state = self.report.state
        self._reset_settings()
        if options.motors_on:
            self.set_motor_power(True)
        self.report.fill(self)

    def _initial_q(self) -> np.ndarray:
        if self.options.initial_q is None:
            return default_initial_q(self.spec)
        return arguments.joint_positions("initial_q", self.options.initial_q, self.spec)

    def joints(self, values) -> np.ndarray:
        """The model's joints out of a 7-wide protocol array."""
        return np.array(self.packing.unpack(np.asarray(values, dtype=float)))

    # -- settings (a reboot restores these) ----------------------------------------------------

    def _reset_settings(self) -> None:
        spec, ph = self.spec, self.physics
        self.model.set_tcp(np.eye(4))
        self.model.set_load(0.0, np.zeros(3), np.zeros((3, 3)))
        self.collision_thresholds = np.array(spec.collision_max, dtype=float)
        ph.K_joint[:] = spec.joint_impedance_max
        ph.K_cart[:] = spec.cartesian_impedance_max
        ph.F_desired[:] = 0.0
        ph.fc_frame = np.eye(4)
        ph.fc_type = FcFrameType.WORLD
        ph.set_sensor_filter(self.options.torque_sensor_hz)
        self.filter_hz = {"joint_position": 1000.0, "cartesian_position": 1000.0, "torque": 1000.0,
                          "torque_sensor": self.options.torque_sensor_hz}
        self.executor.reset_filters()
        self.checks.set_soft_limits(spec.q_min, spec.q_max)
        self.checks.box.active = False
        self.do = [0] * DO_COUNT
        self.virtual_guide = False
        ph.update_kinematics()

    # -- the real-time path ---------------------------------------------------------------------

    def mark_sent(self) -> None:
        """The state now in `self.state` has gone out (or been lost on the way): commands may
        answer it from now on."""
        self.inbox.last_sent_id = self.message_id

    def tick(self) -> None:
        """One cycle after the drain: run the chosen command, safety, physics, next state."""
        self.cycle += 1
        inbox = self.inbox
        if self.moving:
            answered = inbox.has_candidate
            if answered:
                first = inbox.executed == 0
                stamp = inbox.take()
                v = self.executor.run(self.ctrl, inbox.candidate, inbox.candidate_id, stamp,
                                      first)
                if v is not None:
                    self.reflex(v)
            if self.moving:
                if not answered:
                    self.executor.coast(self.ctrl)
                if not answered and self.short_window and inbox.late_arrivals \
                        and self.loss.armed:
                    # the client's answer came, after a deadline that left it less than its
                    # period: a controller that is never late would have run it, so not a miss
                    # (nor a sample of the success rate, nor a step of a miss run). A command
                    # lost on the way, or a client that sent none, still misses.
                    self.counters["excused_late_states"] += 1
                else:
                    v = self.loss.account(answered, self.cycle)
                    if not answered and self.loss.armed:
                        self._count_miss(inbox.arrived)
                    if v is not None:
                        self.reflex(v)
        inbox.next_cycle()
        ph = self.physics
        if self.moving or self.dragging:
            # TCP velocity is bounded for Cartesian-space motion only: joint modes are held to
            # joint limits, so a fast joint move is not a TCP violation.
            cartesian = self.ctrl in CARTESIAN_MODES
            v = self.checks.measured(ph.q, ph.dq, ph.v_tcp if cartesian else None)
            if v is None and self.checks.box.active:
                v = self.checks.box_position(ph.T[:3, 3], ErrorBit.ACTUAL_CARTESIAN_POSITION,
                                             "measured")
            if v is not None:
                self.reflex(v)
        if self.motor_on and not self.dragging:
            over = np.abs(ph.tau_ext) > self.collision_thresholds
            if np.count_nonzero(over):
                i = int(np.flatnonzero(over)[0])
                self.reflex(Violation(
                    ErrorBit.COLLISION, f"external torque on joint {i + 1} is "
                    f"{ph.tau_ext[i]:.4g} Nm, over the collision threshold "
                    f"{self.collision_thresholds[i]:.4g} Nm"))
        if not self.moving and not self.dragging:
            self.executor.idle()
        elif self.ctrl in (C.TORQUE, C.CARTESIAN_IMPEDANCE):
            self.executor.q_c[:] = ph.q  # these modes command no joints: report the measured
        ph.step()
        if not self.hold_id:
            self.message_id += 1
        self.report.fill(self)

    def _count_miss(self, arrived: int) -> None:
        cause = 0 if self.woke_late else 1 if arrived == 0 else 2
        self.counters[MISS_CAUSES[cause]] += 1
        self.miss_log.append((self.wake, cause))

    # -- motions ---------------------------------------------------------------------------------

    def set_motor_power(self, on: bool) -> None:
        if on and not self.motor_on:
            self.motor_on = True
            self.physics.hold()
        elif not on:
            self._end_motion()
            self._power_off()

    def start_motion(self, ctrl: ControllerMode, motion: StartMotionMode, mode: Mode) -> None:
        """StartMove (its arguments and the robot's readiness checked by the caller)."""
        ph = self.physics
        self.moving = True
        self.ctrl = ctrl
        self.motion = motion
        self.checks.start(ph.q, ph.T)
        ph.start(mode)
        self.executor.start()
        self.loss.start(self.cycle)
        self.inbox.start_motion()

    def start_drag(self, space: DragSpace, kind: DragType) -> None:
        self.dragging = True
        self.physics.start_drag(space, kind)

    def stop(self) -> None:
        """StopMove / StopDrag: end the motion or guiding and hold where the arm is."""
        self._end_motion()
        self.physics.hold()

    @property
    def robot_mode(self) -> RobotMode:
        if self.estop != SafetyStopState.NONE:
            return RobotMode.USER_STOPPED
        if np.count_nonzero(self.errors):
            return RobotMode.REFLEX
        if self.moving:
            return RobotMode.MOVE
        if self.dragging:
            return RobotMode.GUIDING
        return RobotMode.IDLE

    @property
    def modes(self) -> tuple[int, int]:
        """(motion_generator_mode, controller_mode) as the state numbers them."""
        if self.moving:
            return int(wire.START_TO_STATE_MOTION[self.motion]), int(self.ctrl)
        return int(wire.MotionGeneratorMode.IDLE), int(ControllerMode.OTHER)

    # -- stops ---------------------------------------------------------------------------------

    def reflex(self, v: Violation) -> None:
        """An error: set its bit, end the motion or guiding, hold (collision: power off)."""
        self.errors[v.bit] = 1
        self.counters["reflexes"] += 1
        self.last_error = {"bit": int(v.bit), "name": v.name, "detail": v.detail,
                           "message_id": int(self.message_id)}
        print(f"rci_driver.sim: error bit {int(v.bit)} {v.name}: {v.detail}", file=sys.stderr)
        self._end_motion()
        if v.bit == ErrorBit.COLLISION:
            self._power_off()
        elif self.motor_on:
            self.physics.hold()

    def _end_motion(self) -> None:
        self.moving = False
        self.dragging = False
        self.ctrl = None
        self.motion = None
        self.inbox.close()
        self.executor.end()

    def _power_off(self) -> None:
        self.motor_on = False
        self.physics.power_off()

    def emergency_stop(self, kind: SafetyStopState) -> None:
        """E-stop / guard stop pressed: power off; during a motion or guiding also bit 15."""
        if kind == SafetyStopState.NONE:
            raise ValueError("emergency_stop needs ESTOP or GSTOP")
        self.estop = kind
        if self.moving or self.dragging:
            self.reflex(Violation(ErrorBit.COLLISION, f"{kind.name} pressed during "
                                  f"{'a motion' if self.moving else 'hand guiding'}"))
        self._end_motion()
        self._power_off()

    def release_emergency_stop(self) -> None:
        self.estop = SafetyStopState.NONE

    # -- the control interface's aids --------------------------------------------------------------

    def set_external_wrench(self, wrench) -> None:
        w = np.asarray(wrench, dtype=float)
        if w.shape != (6,) or not np.isfinite(w).all():
            raise ValueError(f"wrench must be 6 finite values (N x3, Nm x3), got {wrench!r}")
        self.physics.set_external_wrench(w)

    def set_joint_positions(self, q) -> None:
        if self.moving or self.dragging:
            raise ValueError("set_joint_positions: not while a motion or hand guiding runs")
        q = arguments.joint_positions("q", q, self.spec)
        self.physics.teleport(q)
        self.executor.moved_to(q)

    def reset(self, motors_on: bool = False) -> None:
        """Back to the start-up state: no motion, no errors, default settings, initial pose
        (so tests can share one simulator)."""
        self._end_motion()
        self._power_off()
        self.errors[:] = 0
        self.estop = SafetyStopState.NONE
        self.last_error = self.last_rejection = None
        self.di = [0] * DI_COUNT
        self.physics.set_external_wrench(np.zeros(6))
        self.physics.f_est[:] = 0.0
        self._reset_settings()
        self.set_joint_positions(self._initial_q())
        for k in self.counters:
            self.counters[k] = 0
        if motors_on:
            self.set_motor_power(True)

    def reboot_begin(self) -> None:
        self.rebooting = True
        self._end_motion()
        self._power_off()

    def reboot_end(self) -> None:
        self.rebooting = False
        self.errors[:] = 0
        self._reset_settings()
        if self.options.reboot_resets_id:
            self.message_id = 0
            self.inbox.restart_ids()
