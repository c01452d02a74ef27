"""Running one accepted real-time command: its limit checks, the controller's input filter, and
the target it gives the physics; and what the state then reports as commanded.

A command that breaks a limit does not run: `run` returns the Violation and the robot raises the
reflex. Cartesian position commands go through IK, whose joints move at most `ik_speed` of
dq_max per cycle (at a singularity the pose lags, then catches up; docs/sim.md).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from rci_driver import protocol as wire
from rci_driver.kinematics import IKError, RobotModel
from rci_driver.numeric import lag_gain
from rci_driver.protocol import ControllerMode, ErrorBit
from rci_driver.sim.limits import CommandChecks, Violation, pose_problem_fast
from rci_driver.sim.options import SimOptions
from rci_driver.sim.physics import Mode, Physics

C = ControllerMode
JOINT_MODES = (C.JOINT_POSITION, C.JOINT_IMPEDANCE)
CARTESIAN_MODES = (C.CARTESIAN_POSITION, C.CARTESIAN_IMPEDANCE)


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


class CommandExecutor:
    def __init__(self, model: RobotModel, physics: Physics, checks: CommandChecks,
                 packing: wire.JointPacking, options: SimOptions, q0: np.ndarray) -> None:
        n = len(q0)
        self.n = n
        self.model = model
        self.physics = physics
        self.checks = checks
        self.packing = packing
        self.options = options
        self.h = options.cycle_time
        self._ik_seed = q0.copy()
        self._ik_step = options.ik_speed * np.asarray(model.spec.dq_max) * options.cycle_time
        self._pose_delta = np.zeros(6)
        # what the state reports as commanded
        self.q_c = q0.copy()
        self.dq_c = np.zeros(n)
        self.ddq_c = np.zeros(n)
        self.T_c = np.eye(4)
        self.vel_c = np.zeros(6)
        self.acc_c = np.zeros(6)
        self.psi_cmd: float | None = None
        self.tau_c = np.zeros(n)
        self._q_target = q0.copy()  # the joint target the last command gave (before coasting)
        self._coasted = 0  # cycles coasted since the last command
        self.reset_filters()

    # -- the controller's input filters (SetFilters) ---------------------------------------------

    def reset_filters(self) -> None:
        n = self.n
        self.joint_filter = LowPass(n)
        self.cart_filter = LowPass(n)  # on the IK joints in Cartesian position mode
        self.torque_filter = LowPass(n)
        self._pose_alpha = 1.0
        self._T_filtered = np.eye(4)

    def set_filters(self, joint_hz: float, cartesian_hz: float, torque_hz: float) -> None:
        h = self.h
        self.joint_filter.alpha = lag_gain(joint_hz, h)
        self.cart_filter.alpha = lag_gain(cartesian_hz, h)
        self._pose_alpha = self.cart_filter.alpha
        self.torque_filter.alpha = lag_gain(torque_hz, h)

    def _filter_pose(self, T: np.ndarray) -> np.ndarray:
        a, Tf = self._pose_alpha, self._T_filtered
        if a >= 1.0:
            Tf[:] = T
        else:
            Tf[:3, 3] += a * (T[:3, 3] - Tf[:3, 3])
            Tf[:3, :3] = pin.exp3(a * pin.log3(T[:3, :3] @ Tf[:3, :3].T)) @ Tf[:3, :3]
        return Tf

    # -- a motion's life -------------------------------------------------------------------------

    def start(self) -> None:
        """StartMove: the filters and the commanded values start where the arm is, at rest."""
        ph = self.physics
        self.joint_filter.reset(ph.q)
        self.cart_filter.reset(ph.q)
        self.torque_filter.reset(0.0)
        self._T_filtered[:] = ph.T
        self._ik_seed[:] = ph.q
        self.q_c[:] = ph.q
        self.dq_c[:] = 0.0
        self.ddq_c[:] = 0.0
        self._q_target[:] = ph.q
        self._coasted = 0
        self.T_c[:] = ph.T
        self.vel_c[:] = 0.0
        self.acc_c[:] = 0.0
        self.tau_c[:] = 0.0

    def end(self) -> None:
        self.tau_c[:] = 0.0
        self.psi_cmd = None

    def moved_to(self, q: np.ndarray) -> None:
        """The arm was put at q outside a motion: IK starts from there."""
        self._ik_seed[:] = q

    def idle(self) -> None:
        """Outside a motion the 'commanded' values are the hold target (or guiding's target)."""
        ph = self.physics
        self.q_c[:] = ph.q_t if ph.mode != Mode.OFF else ph.q
        self.dq_c[:] = ph.dq_t if ph.mode == Mode.DRAG else 0.0
        self.ddq_c[:] = 0.0
        self.psi_cmd = None

    # -- one command -----------------------------------------------------------------------------

    def run(self, ctrl: ControllerMode, rec: np.ndarray, cid: int, stamp: int,
            first: bool) -> Violation | None:
        """Check and run the command `rec` (for state `cid`, at time `stamp` in cycles)."""
        if ctrl in JOINT_MODES:
            return self._joint_command(rec, cid, stamp, first)
        if ctrl in CARTESIAN_MODES:
            return self._cartesian_command(ctrl, rec, cid, stamp, first)
        return self._torque_command(rec, cid, stamp)

    def _joint_command(self, rec, cid: int, stamp: int, first: bool) -> Violation | None:
        ph, chk = self.physics, self.checks
        q = self.packing.unpack(rec["q_c"])
        if first:
            v = chk.joint_start(q, ph.q, ErrorBit.COMMAND_JOINT_POSITION)
            if v is not None:
                return v
        v = chk.joint_motion(q, cid, stamp=stamp)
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
            ph.dq_t[:] = (q_target - self._q_target) / d.dt
        self._q_target[:] = q_target
        ph.q_t[:] = q_target
        self._coasted = 0

    def coast(self, ctrl: ControllerMode) -> None:
        """A cycle without a command in a joint-target mode (joint position or impedance,
        Cartesian position): the target goes on at the last command's velocity for up to
        `coast_cycles` cycles, then stops where it is. A client that was late then answers a
        few samples on without the servo seeing a step (holding the target would give one, and
        a velocity overshoot at speed); one that stopped sending stops the arm. (Franka's FCI
        extrapolates a lost packet with constant acceleration; over tens of cycles an
        acceleration estimated from unevenly timed commands runs away, the velocity does not,
        and its error over an 8-cycle gap is a*t^2/2 = 0.3 mrad at 10 rad/s^2.)"""
        if ctrl == C.CARTESIAN_IMPEDANCE or ctrl == C.TORQUE:
            return
        ph = self.physics
        self._coasted += 1
        if self._coasted > self.options.coast_cycles:
            ph.dq_t[:] = 0.0
            return
        ph.q_t += self.h * ph.dq_t
        np.clip(ph.q_t, self.checks.q_lo, self.checks.q_hi, out=ph.q_t)

    def _cartesian_command(self, ctrl: ControllerMode, rec, cid: int, stamp: int,
                           first: bool) -> Violation | None:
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
        v = chk.pose_motion(T, self._pose_delta, cid, stamp)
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
        if ctrl == C.CARTESIAN_IMPEDANCE:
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
        v = chk.joint_motion(q, cid, full=False, stamp=stamp)
        if v is not None:
            return v
        self._ik_seed[:] = q
        self.q_c[:] = q
        self._commanded_derivatives()
        self._set_joint_target(self.cart_filter(q))
        return None

    def _torque_command(self, rec, cid: int, stamp: int) -> Violation | None:
        tau = self.packing.unpack(rec["tau_c"])
        v = self.checks.torque_command(tau, cid, stamp)
        if v is not None:
            return v
        self.tau_c[:] = tau
        self.physics.tau_t[:] = self.torque_filter(tau)
        return None
