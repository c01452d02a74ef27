"""The simulated controller's behaviour, without I/O: TCP command semantics, the real-time command
path (which command runs, limits, loss counting), safety, and the RobotState it reports.

The server (server.py) calls, once per 1 ms cycle: `mark_sent()` after the state went out,
`offer_command()` for each datagram that arrived, `handle_request()` for each TCP request, then
`tick()`, which executes the chosen command, steps the physics and fills the next state.
Every policy the spec leaves open is documented in docs/sim.md and tunable in SimOptions.
"""

from __future__ import annotations

import math
import sys
import traceback

import numpy as np
import pinocchio as pin

from rci_driver import protocol as wire
from rci_driver.client import validate
from rci_driver.errors import ArgumentError
from rci_driver.kinematics import IKError, RobotModel
from rci_driver.protocol import (
    Command,
    ControllerMode,
    DragSpace,
    DragType,
    ErrorBit,
    FcFrameType,
    RobotMode,
    SafetyStopState,
    StartMotionMode,
)
from rci_driver.sim.limits import CommandChecks, Violation, pose_problem_fast
from rci_driver.sim.options import SimOptions, default_initial_q
from rci_driver.sim.physics import Mode, Physics, lowpass_alpha
from rci_driver.spec import RobotSpec, load_spec

C = ControllerMode
# The vendor header's five combinations (robot.h: startMove); anything else is "invalid argument".
VALID_MODES = {
    (C.JOINT_POSITION, StartMotionMode.JOINT_POSITION): Mode.SERVO,
    (C.JOINT_IMPEDANCE, StartMotionMode.JOINT_POSITION): Mode.JOINT_IMPEDANCE,
    (C.CARTESIAN_POSITION, StartMotionMode.CARTESIAN_POSITION): Mode.SERVO,
    (C.CARTESIAN_IMPEDANCE, StartMotionMode.CARTESIAN_POSITION): Mode.CARTESIAN_IMPEDANCE,
    (C.TORQUE, StartMotionMode.IDLE): Mode.TORQUE,
}
# Setters refused (status 1, "command not possible") while a motion or hand guiding runs.
_NOT_DURING_MOTION = frozenset((
    Command.SET_MOTOR_POWER, Command.SET_CARTESIAN_LIMIT, Command.SET_JOINT_LIMIT,
    Command.SET_COOR, Command.SET_LOAD, Command.SET_FC_COOR, Command.START_DRAG,
    Command.REBOOT_ROBOT,
))
_COUNTERS = (
    "states_sent", "states_paused", "commands_received", "commands_executed", "stale_commands",
    "duplicate_commands", "future_commands", "idle_commands", "malformed_udp",
    "malformed_tcp", "rejected_sources", "missed_cycles", "longest_miss_run", "tcp_connections",
    "tcp_requests", "reflexes", "overruns", "send_errors",
    # command policy "arrival" (rci-wire.md 6.7): answers to old states skipped at a motion's
    # start, executed commands repeating the previous one's id, commands passed over for a newer
    # arrival in the same cycle
    "stale_at_start", "resends_executed", "superseded",
)
_DI_COUNT = len(wire.DigitalInput)
_DO_COUNT = len(wire.DigitalOutput)


class LowPass:
    """First-order low-pass on a vector (alpha 1 = pass through)."""

    def __init__(self, size: int) -> None:
        self.y = np.zeros(size)
        self.alpha = 1.0

    def reset(self, x) -> None:
        self.y[:] = x

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if self.alpha >= 1.0:
            self.y[:] = x
        else:
            self.y += self.alpha * (x - self.y)
        return self.y


class SimRobot:
    def __init__(self, options: SimOptions) -> None:
        self.options = options
        self.spec: RobotSpec = load_spec(options.model)
        spec, n = self.spec, self.spec.n
        self.n = n
        self.packing = wire.JointPacking(spec.wire_slots)
        self.model = RobotModel(spec)
        q0 = self._initial_q()
        self.physics = Physics(spec, self.model, options, q0)
        self.checks = CommandChecks(spec, options.cycle_time, options.limit_margin,
                                    options.start_tolerance, options.strict_start)
        self.h = options.cycle_time
        self.state = wire.new_state()
        self.counters = dict.fromkeys(_COUNTERS, 0)
        self.errors = np.zeros(wire.N_ERRORS, dtype=np.uint8)
        self.last_error: dict | None = None
        self.last_rejection: dict | None = None
        self.di = [0] * _DI_COUNT
        self.estop = SafetyStopState.NONE
        self.motor_on = False
        self.moving = False
        self.dragging = False
        self.ctrl: ControllerMode | None = None
        self.motion: StartMotionMode | None = None
        self.rebooting = False
        self.cycle = 0
        self.message_id = 0  # id of the state being prepared / just sent
        self._stamp = 0  # time of the command being executed, in cycles (see _execute)
        self._exec_cycle = 0  # the cycle the last command ran in
        self.hold_id = False  # set by the server while a state hiccup keeps the state back
        self.last_sent_id = -1
        self.last_executed_id = -1
        # candidate command of this cycle (double buffer: decode into _incoming, swap when better)
        self._incoming = wire.new_command()
        self._candidate = wire.new_command()
        self._cand_id = -1
        self._has_candidate = False
        # arrival policy: a command that arrived after this cycle's deadline (the loop woke late)
        # belongs to the next cycle; it waits here
        self._arrival = options.command_policy == "arrival"
        self._carry = wire.new_command()
        self._carry_id = -1
        self._has_carry = False
        self._last_bytes = b""  # the last executed command (arrival: copies are duplicates)
        # motion bookkeeping
        self._motion_start_cycle = 0
        self._armed = False
        self._misses = 0
        w = options.success_window
        self._ring = np.ones(w, dtype=bool)
        self._ring_i = 0
        self._ring_count = 0
        self._ring_sum = 0
        self._success_rate = 1.0
        self._ik_seed = q0.copy()
        # the IK joints move at most this far per cycle (a singularity: the pose lags, then
        # catches up; docs/sim.md)
        self._ik_step = options.ik_speed * np.asarray(spec.dq_max) * options.cycle_time
        # what the state reports as commanded
        self.q_c = q0.copy()
        self.dq_c = np.zeros(n)
        self.ddq_c = np.zeros(n)
        self.T_c = np.eye(4)
        self.vel_c = np.zeros(6)
        self.acc_c = np.zeros(6)
        self.psi_cmd: float | None = None
        self._psi_prev = 0.0
        self._psi_vel = 0.0
        self._psi_acc = 0.0
        self.tau_c = np.zeros(n)
        self._tau_c_prev = np.zeros(n)
        self._tau_filtered = np.zeros(n)
        self._motor_filtered = np.zeros(n)
        self._tau_link_prev = np.zeros(n)
        self._stiff = np.zeros(6)
        self._pose_delta = np.zeros(6)
        self._psi_m_q = self._psi_c_q = self._fk_c_q = b""  # caches, keyed by their input bytes
        self._psi_m = self._psi_c = 0.0
        self._fk_c_T = np.eye(4)
        self._state_views()
        self._reset_settings()
        if options.motors_on:
            self.set_motor_power(True)
        self._fill_state()

    def _initial_q(self) -> np.ndarray:
        if self.options.initial_q is None:
            return default_initial_q(self.spec)
        spec = self.spec
        return validate.joints("initial_q", self.options.initial_q, spec, spec.q_min, spec.q_max,
                               "rad")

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
        self.joint_filter = LowPass(self.n)
        self.cart_filter = LowPass(self.n)  # on the IK joints in Cartesian position mode
        self.torque_filter = LowPass(self.n)
        self._pose_alpha = 1.0
        self._T_filtered = np.eye(4)
        self.checks.set_soft_limits(spec.q_min, spec.q_max)
        self.checks.box.active = False
        self.do = [0] * _DO_COUNT
        self.virtual_guide = False
        ph.update_kinematics()

    # -- the real-time path ---------------------------------------------------------------------

    def mark_sent(self) -> None:
        """The state now in `self.state` has gone out (or been lost on the way): commands may
        answer it from now on."""
        self.last_sent_id = self.message_id

    def offer_command(self, data, late: bool = False) -> None:
        """A datagram arrived: keep it if it is the best command for its cycle. `late`: it
        arrived after this cycle's deadline (the loop woke late), so it belongs to the next."""
        c = self.counters
        c["commands_received"] += 1
        if self._arrival and self.moving and self.checks.executed == 0 \
                and len(data) == wire.COMMAND_SIZE \
                and int.from_bytes(data[:8], "big") < self.last_sent_id:
            # the vendor's start burst (~100 answers in one drain): skipped before decoding,
            # so that the cycle stays short
            c["stale_at_start"] += 1
            return
        try:
            wire.decode_command(data, out=self._incoming)
        except wire.WireError:
            c["malformed_udp"] += 1
            return
        if not self.moving:
            c["idle_commands"] += 1
            return
        cid = int(self._incoming["message_id"])
        if self._arrival:
            self._offer_arrival(cid, late)
        else:
            self._offer_first_per_id(cid)

    def _offer_arrival(self, cid: int, late: bool) -> None:
        """rci-wire.md 6.7: the newest arrival runs, whatever its id; at a motion's start only
        an answer to the newest state sent counts, until one has run (the vendor client's
        burst of answers to queued states ends with it: an answer to the state before could
        start the motion with the rest of the burst, several samples, still to come)."""
        c = self.counters
        newest = self.last_sent_id
        if cid > newest:
            c["future_commands"] += 1
            return
        if self.checks.executed == 0:
            if cid < newest:
                c["stale_at_start"] += 1
                return
        elif cid < self.last_executed_id or (cid != self.last_executed_id and cid < newest - 1):
            # older than one already run (reordered on the way), or an answer that came too
            # late (to a state before the last two); a resend repeats the id that ran last
            c["stale_commands"] += 1
            return
        elif cid == self.last_executed_id and self._incoming.tobytes() == self._last_bytes:
            c["duplicate_commands"] += 1  # a copy made on the way (a resend has a new sample)
            return
        if late:
            if self._has_carry:
                if cid < self._carry_id:
                    c["stale_commands"] += 1
                    return
                c["superseded"] += 1
            self._incoming, self._carry = self._carry, self._incoming
            self._carry_id = cid
            self._has_carry = True
            return
        if self._has_candidate:
            if cid < self._cand_id:
                c["stale_commands"] += 1
                return
            if cid == self._cand_id and self._incoming.tobytes() == self._candidate.tobytes():
                c["duplicate_commands"] += 1  # a copy made on the way
                return
            c["superseded"] += 1
        self._incoming, self._candidate = self._candidate, self._incoming
        self._cand_id = cid
        self._has_candidate = True

    def _offer_first_per_id(self, cid: int) -> None:
        """The earlier rule (--command-policy first-per-id): only an answer to the newest state,
        or the one before it, runs; each id runs once."""
        c = self.counters
        newest = self.last_sent_id
        if cid > newest:
            c["future_commands"] += 1
            return
        if cid < newest - 1:
            c["stale_commands"] += 1
            return
        if cid <= self.last_executed_id:
            c["duplicate_commands"] += 1
            return
        if self._has_candidate:
            if cid < self._cand_id:
                c["stale_commands"] += 1
                return
            c["duplicate_commands" if cid == self._cand_id else "stale_commands"] += 1
        self._incoming, self._candidate = self._candidate, self._incoming
        self._cand_id = cid
        self._has_candidate = True

    def _take_carry(self) -> None:
        """The command that arrived after the last deadline is this cycle's first candidate."""
        if self._has_carry:
            self._candidate, self._carry = self._carry, self._candidate
            self._cand_id = self._carry_id
            self._has_candidate = True
            self._has_carry = False
        else:
            self._has_candidate = False

    def tick(self) -> None:
        """One cycle after the drain: run the chosen command, safety, physics, next state."""
        self.cycle += 1
        if self.moving:
            answered = self._has_candidate
            if answered:
                self._execute(self._candidate, self._cand_id)
            if self.moving:
                self._account(answered)
        if self._arrival and self.moving:
            self._take_carry()
        else:
            self._has_candidate = self._has_carry = False
        ph = self.physics
        if self.moving or self.dragging:
            # The manual bounds TCP velocity for Cartesian-space motion only (section 4): joint
            # modes are held to joint limits, so a fast joint move is not a TCP violation.
            cartesian = self.ctrl in (C.CARTESIAN_POSITION, C.CARTESIAN_IMPEDANCE)
            v = self.checks.measured(ph.q, ph.dq, ph.v_tcp if cartesian else None)
            if v is None and self.checks.box.active:
                v = self.checks.box_position(ph.T[:3, 3], ErrorBit.ACTUAL_CARTESIAN_POSITION,
                                             "measured")
            if v is not None:
                self.reflex(v)
        if self.motor_on and not self.dragging:
            over = np.abs(ph.tau_ext) > self.collision_thresholds
            if over.any():
                i = int(np.flatnonzero(over)[0])
                self.reflex(Violation(
                    ErrorBit.COLLISION, f"external torque on joint {i + 1} is "
                    f"{ph.tau_ext[i]:.4g} Nm, over the collision threshold "
                    f"{self.collision_thresholds[i]:.4g} Nm"))
        if not self.moving and not self.dragging:
            self._idle_commanded()
        elif self.ctrl in (C.TORQUE, C.CARTESIAN_IMPEDANCE):
            self.q_c[:] = ph.q  # these modes command no joints: report the measured ones
        ph.step()
        if not self.hold_id:
            self.message_id += 1
        self._fill_state()

    def _account(self, answered: bool) -> None:
        """Loss counting (armed at the first executed command, or arm_timeout after StartMove)."""
        if not self._armed:
            waited = (self.cycle - self._motion_start_cycle) * self.h
            if answered or waited >= self.options.arm_timeout:
                self._armed = True
            else:
                return
        ring, i = self._ring, self._ring_i
        if self._ring_count == len(ring):
            self._ring_sum -= int(ring[i])
        else:
            self._ring_count += 1
        ring[i] = answered
        self._ring_sum += int(answered)
        self._ring_i = (i + 1) % len(ring)
        self._success_rate = self._ring_sum / self._ring_count
        c = self.counters
        if answered:
            self._misses = 0
            return
        self._misses += 1
        c["missed_cycles"] += 1
        if self._misses > c["longest_miss_run"]:
            c["longest_miss_run"] = self._misses
        if self._misses > self.options.loss_threshold:
            self.reflex(Violation(ErrorBit.INSTABILITY,
                                  f"{self._misses} consecutive cycles without a valid command "
                                  f"(threshold {self.options.loss_threshold})"))

    def _execute(self, rec: np.ndarray, cid: int) -> None:
        first = self.checks.executed == 0
        if self._arrival:
            # the time of a command (docs/sim.md): a resend (the id again) takes the cycles that
            # elapsed since the last command ran; an answer to a newer state the states that
            # went out since, which is the client's time when the network or either side
            # jitters, and the same as the cycles when nothing does
            if first:
                self._stamp = 0
            elif cid == self.last_executed_id:
                self.counters["resends_executed"] += 1
                self._stamp += self.cycle - self._exec_cycle
            else:
                self._stamp += cid - self.last_executed_id
            self._exec_cycle = self.cycle
        else:
            self._stamp = cid  # the state it answers (the earlier rule)
        self.last_executed_id = cid
        if self._arrival:
            self._last_bytes = rec.tobytes()  # to tell a copy made on the way from a resend
        self.counters["commands_executed"] += 1
        self.checks.executed += 1
        if self.ctrl in (C.JOINT_POSITION, C.JOINT_IMPEDANCE):
            v = self._joint_command(rec, cid, first)
        elif self.ctrl in (C.CARTESIAN_POSITION, C.CARTESIAN_IMPEDANCE):
            v = self._cartesian_command(rec, cid, first)
        else:
            v = self._torque_command(rec, cid)
        if v is not None:
            self.reflex(v)

    def _joint_command(self, rec, cid: int, first: bool) -> Violation | None:
        ph, chk = self.physics, self.checks
        q = self.packing.unpack(rec["q_c"])
        if first:
            v = chk.joint_start(q, ph.q, ErrorBit.COMMAND_JOINT_POSITION)
            if v is not None:
                return v
        v = chk.joint_motion(q, cid, stamp=self._stamp)
        if v is not None:
            return v
        self.q_c[:] = q
        self._commanded_derivatives()
        self._set_joint_target(self.joint_filter(q))
        return None

    def _commanded_derivatives(self) -> None:
        d = self.checks.joint
        self.dq_c[:] = d.v if d.count >= 2 else 0.0
        self.ddq_c[:] = d.a if d.count >= 3 else 0.0

    def _set_joint_target(self, q_target: np.ndarray) -> None:
        ph, d = self.physics, self.checks.joint
        if d.count >= 2:
            ph.dq_t[:] = (q_target - ph.q_t) / d.dt
        ph.q_t[:] = q_target

    def _cartesian_command(self, rec, cid: int, first: bool) -> Violation | None:
        ph, chk, model = self.physics, self.checks, self.model
        T = rec["toolTobase_pos_c"].reshape(4, 4)
        problem = pose_problem_fast(T)
        if problem is not None:
            return Violation(ErrorBit.INVALID_FRAME,
                             f"commanded TCP pose: {problem} (command for message_id {cid})")
        if first:
            v = chk.pose_start(T, ph.T, model.pose_error(T, ph.T))
            if v is not None:
                return v
        self._pose_delta[:] = model.pose_error(T, chk.last_pose)
        v = chk.pose_motion(T, self._pose_delta, cid, self._stamp)
        if v is None:
            v = chk.box_position(T[:3, 3], ErrorBit.COMMAND_CARTESIAN_POSITION, "commanded")
        psi = None
        if v is None and self.n == 7 and rec["psi_valid"]:
            psi = float(rec["psi_c"])
            v = chk.elbow(psi)
        if v is not None:
            return v
        self.psi_cmd = psi
        self.T_c[:] = T
        d = chk.pose
        self.vel_c[:] = d.v if d.count >= 2 else 0.0
        self.acc_c[:] = d.a if d.count >= 3 else 0.0
        if self.ctrl == C.CARTESIAN_IMPEDANCE:
            ph.T_t[:] = self._filter_pose(T)
            self.q_c[:] = ph.q
            return None
        opts = self.options
        try:
            q = model.ik_track(T, self._ik_seed, psi, tol=opts.ik_tol, max_iter=opts.ik_max_iter,
                               max_step=self._ik_step)
        except (IKError, ValueError) as e:
            bit = ErrorBit.INVALID_FRAME
            if psi is not None:
                try:  # reachable without the elbow angle: the elbow angle is what is wrong
                    model.ik(T, self._ik_seed, tol=opts.ik_tol, max_iter=opts.ik_max_iter)
                    bit = ErrorBit.COMMAND_ELBOW
                except (IKError, ValueError):
                    pass
            return Violation(bit, f"commanded TCP pose (message_id {cid}) has no joint solution: "
                                  f"{e}")
        v = chk.joint_motion(q, cid, full=False, stamp=self._stamp)
        if v is not None:
            return v
        self._ik_seed[:] = q
        self.q_c[:] = q
        self._commanded_derivatives()
        self._set_joint_target(self.cart_filter(q))
        return None

    def _filter_pose(self, T: np.ndarray) -> np.ndarray:
        a, Tf = self._pose_alpha, self._T_filtered
        if a >= 1.0:
            Tf[:] = T
        else:
            Tf[:3, 3] += a * (T[:3, 3] - Tf[:3, 3])
            Tf[:3, :3] = pin.exp3(a * pin.log3(T[:3, :3] @ Tf[:3, :3].T)) @ Tf[:3, :3]
        return Tf

    def _torque_command(self, rec, cid: int) -> Violation | None:
        tau = self.packing.unpack(rec["tau_c"])
        v = self.checks.torque_command(tau, cid, self._stamp)
        if v is not None:
            return v
        self.tau_c[:] = tau
        self.physics.tau_t[:] = self.torque_filter(tau)
        return None

    def _idle_commanded(self) -> None:
        """Outside a motion the 'commanded' values are the hold target (or guiding's target)."""
        ph = self.physics
        self.q_c[:] = ph.q_t if ph.mode != Mode.OFF else ph.q
        self.dq_c[:] = ph.dq_t if ph.mode == Mode.DRAG else 0.0
        self.ddq_c[:] = 0.0
        self.psi_cmd = None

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
        self._has_candidate = self._has_carry = False
        self.tau_c[:] = 0.0
        self.psi_cmd = None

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

    def set_external_wrench(self, wrench) -> None:
        w = np.asarray(wrench, dtype=float)
        if w.shape != (6,) or not np.isfinite(w).all():
            raise ValueError(f"wrench must be 6 finite values (N x3, Nm x3), got {wrench!r}")
        self.physics.set_external_wrench(w)

    def set_joint_positions(self, q) -> None:
        if self.moving or self.dragging:
            raise ValueError("set_joint_positions: not while a motion or hand guiding runs")
        q = validate.joints("q", q, self.spec, self.spec.q_min, self.spec.q_max, "rad")
        self.physics.teleport(q)
        self._ik_seed[:] = q

    def reset(self, motors_on: bool = False) -> None:
        """Back to the start-up state: no motion, no errors, default settings, initial pose
        (a control-interface aid so tests can share one simulator)."""
        self._end_motion()
        self._power_off()
        self.errors[:] = 0
        self.estop = SafetyStopState.NONE
        self.last_error = self.last_rejection = None
        self.di = [0] * _DI_COUNT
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
            self.last_sent_id = -1
            self.last_executed_id = -1

    # -- TCP commands ----------------------------------------------------------------------------

    def handle_request(self, frame: wire.Frame) -> bytes:
        """Execute one TCP request; returns the reply (exactly its size, id and command echoed)."""
        self.counters["tcp_requests"] += 1
        cmd = frame.command
        try:
            fields = self._dispatch(cmd, frame.fields)
        except ArgumentError as e:
            fields = self._refuse(cmd, 2, str(e))
        except Exception as e:  # a bug must not take the controller down: answer "not possible"
            traceback.print_exc()
            fields = self._refuse(cmd, 1, f"internal error: {e!r}")
        for f in wire.COMMANDS[cmd].reply.fields:  # failure replies still carry every field
            if f.name not in fields:
                fields[f.name] = 0 if f.count == 1 else np.zeros(f.count)
        return wire.encode_reply(cmd, frame.command_id, **fields)

    def _rejected(self, cmd: Command, status: int, reason: str) -> None:
        self.last_rejection = {"command": cmd.name, "status": status, "reason": reason}
        print(f"rci_driver.sim: {cmd.name} -> status {status}: {reason}", file=sys.stderr)

    def _refuse(self, cmd: Command, status: int, reason: str) -> dict:
        self._rejected(cmd, status, reason)
        return {"status": status}

    def _joints(self, values) -> np.ndarray:
        return np.array(self.packing.unpack(np.asarray(values, dtype=float)))

    def _dispatch(self, cmd: Command, f: dict) -> dict:
        busy = self.moving or self.dragging
        if cmd in _NOT_DURING_MOTION and busy:
            return self._refuse(cmd, 1, "not possible while a motion or hand guiding runs")
        spec, ph = self.spec, self.physics
        ok = {"status": 0}
        if cmd == Command.CONNECT:
            return ok
        if cmd == Command.SET_MOTOR_POWER:
            if f["power"] > 1:
                return self._refuse(cmd, 2, f"power = {f['power']} is not 0 (off) or 1 (on)")
            if f["power"] and self.estop != SafetyStopState.NONE:
                return self._refuse(cmd, 1, f"{self.estop.name} is held")
            self.set_motor_power(bool(f["power"]))
            return ok
        if cmd == Command.GET_MOTOR_STATE:
            return {"status": int(self.motor_on)}
        if cmd == Command.START_MOVE:
            return self._start_move(f["controller_mode"], f["motion_mode"])
        if cmd == Command.STOP_MOVE:
            if self.moving:
                self._end_motion()
                ph.hold()
            return ok
        if cmd == Command.SET_CARTESIAN_LIMIT:
            size = validate.box_size(f["size"])
            frame = validate.pose("frame", f["frame"])
            if f["activation"] > 1:
                return self._refuse(cmd, 2, f"activation = {f['activation']} is not 0 or 1")
            self.checks.box.set(size, frame, bool(f["activation"]))
            return ok
        if cmd == Command.SET_JOINT_LIMIT:
            up, lo = validate.joint_limits(spec, self._joints(f["upper"]), self._joints(f["lower"]))
            self.checks.set_soft_limits(lo, up)
            return ok
        if cmd == Command.SET_COLLISION_BEHAVIOR:
            self.collision_thresholds = validate.collision_thresholds(
                spec, self._joints(f["thresholds"]))
            return ok
        if cmd == Command.SET_JOINT_IMPEDANCE:
            ph.K_joint[:] = validate.joint_impedance(spec, self._joints(f["stiffness"]))
            return ok
        if cmd == Command.SET_CARTESIAN_IMPEDANCE:
            ph.K_cart[:] = validate.cartesian_impedance(spec, f["stiffness"])
            return ok
        if cmd == Command.SET_COOR:
            self.model.set_tcp(validate.pose("tcp", f["tcp"]))
            ph.update_kinematics()
            return ok
        if cmd == Command.SET_LOAD:
            mass, center, inertia = validate.load(spec, f["mass"], f["center"], f["inertia"])
            try:
                self.model.set_load(mass, center, inertia.reshape(3, 3))
            except ValueError as e:
                return self._refuse(cmd, 2, str(e))
            return ok
        if cmd == Command.SET_CART_IMP_DESIRED_TAU:
            ph.F_desired[:] = validate.wrench(spec, f["wrench"])
            return ok
        if cmd == Command.SET_FILTERS:
            keys = ("joint_position", "cartesian_position", "torque")
            self.filter_hz.update({k: validate.frequency(spec, k, f[k]) for k in keys})
            h = self.h
            self.joint_filter.alpha = lowpass_alpha(self.filter_hz["joint_position"], h)
            self.cart_filter.alpha = lowpass_alpha(self.filter_hz["cartesian_position"], h)
            self._pose_alpha = self.cart_filter.alpha
            self.torque_filter.alpha = lowpass_alpha(self.filter_hz["torque"], h)
            return ok
        if cmd == Command.SET_TORQUE_FILTER_CUT_OFF_FREQUENCY:
            hz = validate.frequency(spec, "frequency", f["frequency"])
            self.filter_hz["torque_sensor"] = hz
            ph.set_sensor_filter(hz)
            return ok
        if cmd == Command.AUTOMATIC_ERROR_RECOVERY:
            if self.estop != SafetyStopState.NONE:
                return self._refuse(cmd, 4, f"{self.estop.name} is held")
            self.errors[:] = 0
            return ok
        if cmd == Command.LOAD_ROBOT_MODEL:
            dh = np.zeros(28)
            dh[7 + spec.wire_slots] = spec.dh_d
            return {"status": 0, "dh_param": dh, "rob_dim": np.zeros(21),
                    "dynamic_with_friction": np.zeros(66), "dynamic_without_friction": np.zeros(45)}
        if cmd == Command.SET_FC_COOR:
            frame = validate.pose("frame", f["frame"])
            kind = validate.enum("type", FcFrameType, f["type"])
            ph.fc_frame = frame.copy()
            ph.fc_type = kind
            return ok
        if cmd == Command.ENABLE_VIRTUAL_GUIDE:
            if f["enable"] > 1:
                return self._refuse(cmd, 1, f"enable = {f['enable']} is not 0 or 1")
            self.virtual_guide = bool(f["enable"])
            return ok
        if cmd == Command.SET_DO:
            signal = validate.enum("signal", wire.DigitalOutput, f["signal"])
            if f["state"] > 1:
                return self._refuse(cmd, 2, f"state = {f['state']} is not 0 (low) or 1 (high)")
            self.do[signal] = int(f["state"])
            return ok
        if cmd == Command.GET_DI_STATE:
            if f["signal"] >= _DI_COUNT:
                return self._refuse(cmd, 1, f"signal = {f['signal']} is not DI0_0..DI1_1 (0..5)")
            return {"status": 0, "level": self.di[f["signal"]]}
        if cmd == Command.START_DRAG:
            return self._start_drag(f["space"], f["type"])
        if cmd == Command.STOP_DRAG:
            if self.dragging:
                self._end_motion()
                ph.hold()
            return ok
        if cmd == Command.GET_SAFETY_STOP_STATE:
            return {"status": int(self.estop)}
        if cmd == Command.REBOOT_ROBOT:
            return ok  # the server drops TCP and pauses the stream after replying
        raise AssertionError(f"unhandled command {cmd!r}")  # pragma: no cover

    def set_motor_power(self, on: bool) -> None:
        if on and not self.motor_on:
            self.motor_on = True
            self.physics.hold()
        elif not on:
            self._end_motion()
            self._power_off()

    def _start_move(self, ctrl: int, motion: int) -> dict:
        cmd = Command.START_MOVE
        if self.estop != SafetyStopState.NONE:
            return self._refuse(cmd, 7, f"{self.estop.name} is held")
        key = (ctrl, motion)
        if ctrl >= len(ControllerMode) or motion >= len(StartMotionMode) or key not in VALID_MODES:
            combos = ", ".join(f"({c.value} {c.name}, {m.value} {m.name})" for c, m in VALID_MODES)
            return self._refuse(cmd, 5, f"controller mode {ctrl} with motion generator mode "
                                        f"{motion} is not one of {combos}")
        if self.errors.any():
            return self._refuse(cmd, 6, "error bits are set: " + ", ".join(
                wire.error_names(self.errors)) + "; send AutomaticErrorRecovery first")
        if not self.motor_on:
            return self._refuse(cmd, 3, "motors are off (SetMotorPower 1 first)")
        if self.moving or self.dragging:
            return self._refuse(cmd, 3, "a motion or hand guiding is already running")
        ph = self.physics
        self.moving = True
        self.ctrl = ControllerMode(ctrl)
        self.motion = StartMotionMode(motion)
        self.checks.start(ph.q, ph.T)
        ph.start(VALID_MODES[key])
        self.joint_filter.reset(ph.q)
        self.cart_filter.reset(ph.q)
        self.torque_filter.reset(0.0)
        self._T_filtered[:] = ph.T
        self._ik_seed[:] = ph.q
        self.q_c[:] = ph.q
        self.dq_c[:] = 0.0
        self.ddq_c[:] = 0.0
        self.T_c[:] = ph.T
        self.vel_c[:] = 0.0
        self.acc_c[:] = 0.0
        self.tau_c[:] = 0.0
        self._motion_start_cycle = self.cycle
        self._armed = False
        self._misses = 0
        self._ring_count = self._ring_sum = self._ring_i = 0
        self._success_rate = 1.0
        self.last_executed_id = self.last_sent_id  # answers to earlier states are stale
        return {"status": 0}

    def _start_drag(self, space: int, kind: int) -> dict:
        cmd = Command.START_DRAG
        sp = validate.enum("space", DragSpace, space)
        ty = validate.enum("type", DragType, kind)
        if sp == DragSpace.JOINT and ty != DragType.FREE:
            return self._refuse(cmd, 2, "joint-space guiding is free only (type 2 FREE)")
        if self.estop != SafetyStopState.NONE:
            return self._refuse(cmd, 1, f"{self.estop.name} is held")
        if self.errors.any():
            return self._refuse(cmd, 1, "error bits are set; send AutomaticErrorRecovery first")
        if not self.motor_on:
            return self._refuse(cmd, 1, "motors are off (SetMotorPower 1 first)")
        self.dragging = True
        self.physics.start_drag(sp, ty)
        return {"status": 0}

    # -- what the state shows --------------------------------------------------------------------

    @property
    def robot_mode(self) -> RobotMode:
        if self.estop != SafetyStopState.NONE:
            return RobotMode.USER_STOPPED
        if self.errors.any():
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

    @property
    def success_rate(self) -> float:
        return self._success_rate

    @property
    def armed(self) -> bool:
        """Whether this motion's loss counting has started."""
        return self._armed

    @property
    def consecutive_misses(self) -> int:
        return self._misses

    def _state_views(self) -> None:
        """Views into the state record, made once: filling a field is then one copy, no lookup."""
        rec, n = self.state, self.n
        contiguous = np.array_equal(self.spec.wire_slots, np.arange(n))
        self._v = {name: rec[name] for name in wire.STATE_DTYPE.names}
        # n-joint views of the 7-wide fields (the unused slot of a 6-joint arm stays 0)
        self._jv = {name: (rec[name][:n] if contiguous else None) for name in wire.JOINT_FIELDS}

    def _put(self, name: str, values) -> None:
        view = self._jv[name]
        if view is None:
            self.packing.pack(self._v[name], values)
        else:
            view[:] = values

    def _fill_state(self) -> None:
        ph, model, h, put, v = self.physics, self.model, self.h, self._put, self._v
        v["message_id"][...] = self.message_id
        put("q", ph.q)
        put("dq_m", ph.dq)
        put("q_c", self.q_c)
        put("dq_c", self.dq_c)
        put("ddq_c", self.ddq_c)
        v["toolTobase_pos_m"][:] = ph.T.ravel()
        if self.moving and self.ctrl in (C.CARTESIAN_POSITION, C.CARTESIAN_IMPEDANCE):
            v["toolTobase_pos_c"][:] = self.T_c.ravel()
            v["toolTobase_vel_c"][:] = self.vel_c
            v["toolTobase_acc_c"][:] = self.acc_c
        else:
            v["toolTobase_pos_c"][:] = self._fk_c().ravel()
            np.dot(ph.J, self.dq_c, out=v["toolTobase_vel_c"])
            np.dot(ph.J, self.ddq_c, out=v["toolTobase_acc_c"])
        if self.n == 7:
            key = ph.q.tobytes()
            if key != self._psi_m_q:
                self._psi_m_q = key
                self._psi_m = model.elbow_angle(ph.q)
            v["psi_m"][...] = self._psi_m
            if self.psi_cmd is not None:
                psi_c = self.psi_cmd
            else:
                key = self.q_c.tobytes()
                if key != self._psi_c_q:
                    self._psi_c_q = key
                    self._psi_c = model.elbow_angle(self.q_c)
                psi_c = self._psi_c
            vel = math.remainder(psi_c - self._psi_prev, 2 * math.pi) / h
            self._psi_acc = (vel - self._psi_vel) / h
            self._psi_vel = vel
            self._psi_prev = psi_c
            v["psi_c"][...] = psi_c
            v["psi_vel_c"][...] = vel
            v["psi_acc_c"][...] = self._psi_acc
        tau = ph.tau_link
        a = ph.sensor_alpha
        self._tau_filtered += a * (tau - self._tau_filtered)
        put("tau_m", tau)
        put("tau_m_filtered", self._tau_filtered)
        tau_c = self.tau_c if self.ctrl == C.TORQUE else ph.tau_ctrl
        put("tau_c", tau_c)
        put("tau_vel_c", (tau_c - self._tau_c_prev) / h)
        self._tau_c_prev[:] = tau_c
        f = ph.f_est
        v["tau_ext_in_base"][:] = f
        R = ph.fc_rotation()
        np.dot(R.T, f[:3], out=self._stiff[:3])
        np.dot(R.T, f[3:], out=self._stiff[3:])
        v["tau_ext_in_stiff"][:] = self._stiff
        ratio, k = self.options.gear_ratio, ph.k_elastic
        put("theta_m", ratio * (ph.q + tau / k))
        put("theta_vel_m", ratio * (ph.dq + (tau - self._tau_link_prev) / (h * k)))
        self._tau_link_prev[:] = tau
        motor = ph.tau_motor / ratio
        self._motor_filtered += a * (motor - self._motor_filtered)
        put("motor_tau", motor)
        put("motor_tau_filtered", self._motor_filtered)
        v["errors"][:] = self.errors
        v["control_command_success_rate"][...] = self._success_rate
        mg, cm = self.modes
        v["motion_generator_mode"][...] = mg
        v["controller_mode"][...] = cm
        v["robot_mode"][...] = int(self.robot_mode)

    def _fk_c(self) -> np.ndarray:
        """FK of the commanded joints, recomputed only when they change."""
        key = self.q_c.tobytes()
        if key != self._fk_c_q:
            self._fk_c_q = key
            self._fk_c_T = self.model.fk(self.q_c)
        return self._fk_c_T
