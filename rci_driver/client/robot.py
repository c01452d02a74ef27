"""The Robot API: every RCI command as a typed method, over link (sockets) and wire (bytes).

Arguments are checked against the model's ranges before anything is sent (validate.py) and
refused with an ArgumentError; the vendor client silently clamps them instead. Joint arrays are
n long (6 or 7, from the model) here and packed to the wire's 7 slots by wire.JointPacking.
Enums are the wire's 0-based ones (wire.ControllerMode, ...); their plain ints are accepted too.

read_state() and start_move() read the UDP stream; once a real-time loop owns the UdpLink
(robot.udp), take states from the loop instead.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import NamedTuple, Self

import numpy as np

from rci_driver import protocol as wire
from rci_driver.client import validate
from rci_driver.client.link import TcpLink, UdpLink, UdpStats
from rci_driver.errors import (
    ArgumentError,
    CommandRejected,
    CommandTimeout,
    NotConnected,
    ProtocolError,
    RciError,
)
from rci_driver.spec import MODELS, WIRE_WIDTH, RobotSpec, load_spec

C = wire.Command


class JointLimits(NamedTuple):
    """Soft joint limits (rad). `auto_limit` is client-side only: it asks the command shaping to
    keep joint commands inside [lower + 1 deg, upper - 1 deg]; it is not sent."""

    upper: np.ndarray
    lower: np.ndarray
    auto_limit: bool


class Robot:
    """A connection to one xMate controller: TCP for commands, UDP for the 1 kHz state.

    The constructor connects, binds, and waits for the first RobotState, so a Robot that exists
    is talking to a controller. Use as a context manager, or call close().
    """

    def __init__(self, address: str = "192.168.0.160", port: int = 1337,
                 local_address: str = "0.0.0.0", local_port: int = 1337,
                 model: str = "xMatePro7", tcp_timeout: float = 2.0, state_timeout: float = 1.0,
                 controller_udp_port: int | None = None,
                 state_source: Callable[[], wire.RobotState | None] | None = None,
                 wait_for_controller: bool = True) -> None:
        """`state_source`: when given (the owner of the UDP link, e.g. RealtimeProcess.state), no
        UDP socket is bound here and read_state()/start_move() poll it every 1 ms instead.
        `wait_for_controller=False` (with a state_source): do not require the controller to be
        there yet; commands raise NotConnected until `reconnect()` succeeds (a node that starts
        before its robot)."""
        if model not in MODELS:
            raise ArgumentError("model", model, ", ".join(MODELS), problem="is not a known model")
        self.spec: RobotSpec = load_spec(model)
        self.packing = wire.JointPacking(self.spec.wire_slots)
        self.state_timeout = float(state_timeout)
        self._state = wire.new_state()
        self._joint_limits = JointLimits(self.spec.q_max.copy(), self.spec.q_min.copy(), False)
        self._udp: UdpLink | None = None
        self._state_source = state_source
        self._model = None
        self._motion_started = False  # a StartMove of ours that no StopMove has ended yet
        lenient = state_source is not None and not wait_for_controller
        self._tcp = TcpLink(address, port, tcp_timeout, connect=not lenient)
        if lenient:
            try:
                self._tcp.connect()
            except NotConnected:
                pass  # the owner retries with reconnect()
            return
        try:
            if state_source is not None:
                if not self._recv(self._state, self.state_timeout):
                    raise NotConnected(self._no_state_message("arrived"))
                return
            udp_port = port if controller_udp_port is None else controller_udp_port
            self._udp = UdpLink(local_address, local_port, address, udp_port)
            if not self._udp.recv_latest(self._state, self.state_timeout):
                raise NotConnected(self._no_state_message("arrived"))
        except BaseException:
            self.close()
            raise

    # -----------------------------------------------------------------------------------------
    # Connection and state

    @property
    def model_name(self) -> str:
        return self.spec.model

    @property
    def model(self):
        """The arm's kinematics and dynamics (model.RobotModel) with the TCP and load this Robot
        last set, as the SDK's Model is; built on first use (Pinocchio is not needed before)."""
        if self._model is None:
            from rci_driver.kinematics import RobotModel

            self._model = RobotModel(self.spec)
        return self._model

    @property
    def tcp(self) -> TcpLink:
        return self._tcp

    @property
    def udp(self) -> UdpLink:
        """The UDP link, for the real-time loop (which then owns it)."""
        if self._udp is None:
            raise NotConnected("the robot is closed")
        return self._udp

    @property
    def udp_stats(self) -> UdpStats:
        return self.udp.stats

    @property
    def joint_limits(self) -> JointLimits:
        """The soft limits last set by set_joint_limit (before: the model's, auto_limit off)."""
        return self._joint_limits

    def _recv(self, rec, timeout: float) -> bool:
        """The next state into `rec`: from UDP, or a newer one from state_source (polled 1 ms)."""
        if self._state_source is None:
            return self.udp.recv_state(rec, timeout)
        deadline = time.monotonic() + timeout
        last = int(rec["message_id"])
        while True:
            s = self._state_source()
            if s is not None and int(s.record["message_id"]) != last:
                rec[...] = s.record
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.001)

    def _no_state_message(self, what: str) -> str:
        if self._udp is None and self._state_source is not None:
            return (f"no RobotState {what} from the state source within {self.state_timeout:g} s; "
                    f"the controller streams states to the PC address and port entered on the "
                    f"HMI, so check them, and that RCI is enabled")
        udp = self.udp
        local = f"{udp.local[0]}:{udp.local[1]}"
        msg = (f"no RobotState from the controller {udp.controller_ip} {what} on UDP {local} "
               f"within {self.state_timeout:g} s; the controller streams states to the PC address "
               f"and port entered on the HMI, so check that they are this PC's address and port "
               f"{udp.local[1]}, and that RCI is enabled")
        s = udp.stats
        if s.rejected_sources:
            msg += (f"; {s.rejected_sources} datagram(s) from other sources were dropped "
                    f"(last from {s.last_rejected_source[0]}:{s.last_rejected_source[1]}: is the "
                    f"controller address right?)")
        if s.malformed:
            msg += f"; {s.malformed} malformed datagram(s) dropped (last: {s.last_malformed})"
        return msg

    def read_state(self) -> wire.RobotState:
        """The newest RobotState (queued states are skipped), as a copy with n-joint arrays.
        Waits up to state_timeout for one if none is queued."""
        if self._state_source is not None:
            s = self._state_source()
            if s is None and not self._recv(self._state, self.state_timeout):
                raise NotConnected(self._no_state_message("came"))
            if s is not None:
                self._state[...] = s.record
        elif not self.udp.recv_latest(self._state, self.state_timeout):
            raise NotConnected(self._no_state_message("came"))
        return wire.RobotState(self._state.copy(), self.packing)

    def reconnect(self) -> None:
        """A new TCP connection to the same controller (after it closed the old one, e.g. on a
        reboot); raises NotConnected while it does not answer."""
        self._tcp.close()
        self._tcp.connect()

    def close(self) -> None:
        if self._udp is not None:
            self._udp.close()
            self._udp = None
        self._tcp.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        """Leaving the block, normally or by an exception, ends a motion this client started:
        the next program then finds the controller idle, not in a motion nobody commands."""
        try:
            if self._motion_started and self._tcp.connected:
                self.stop_move()
        except RciError:
            pass  # the exception that left the block (if any) is the one to report
        finally:
            self.close()

    # -----------------------------------------------------------------------------------------
    # Plumbing

    def _call(self, command: wire.Command, **fields) -> wire.Frame:
        """Send a command; raise CommandRejected unless its status means success."""
        frame = self._tcp.request(command, **fields)
        if command not in wire.VALUE_REPLIES:
            status = frame.fields["status"]
            if status not in wire.SUCCESS_CODES[command]:
                raise CommandRejected(command, status, wire.command_title(command),
                                      wire.status_text(command, status))
        return frame

    def _wide(self, values: np.ndarray) -> np.ndarray:
        w = np.zeros(WIRE_WIDTH)
        self.packing.pack(w, values)
        return w

    @staticmethod
    def _value(frame: wire.Frame, key: str, allowed: int) -> int:
        v = int(frame.fields[key])
        if not 0 <= v < allowed:
            raise ProtocolError(f"{wire.command_title(frame.command)} reply: {key} = {v}, "
                                f"expected 0..{allowed - 1}")
        return v

    # -----------------------------------------------------------------------------------------
    # Power and motion

    def set_motor_power(self, on: bool) -> None:
        self._call(C.SET_MOTOR_POWER, power=int(validate.boolean("on", on)))

    def get_motor_state(self) -> bool:
        """True when the drives are powered."""
        return bool(self._value(self._call(C.GET_MOTOR_STATE), "status", 2))

    def start_move(self, controller_mode: wire.ControllerMode | int,
                   motion_mode: wire.StartMotionMode | int,
                   timeout: float | None = None) -> wire.RobotState:
        """Enter real-time motion, then wait until the state shows the requested modes (the
        state numbers Cartesian position 3, StartMove 2). Returns that first state."""
        allowed = [m for m in wire.ControllerMode if m != wire.ControllerMode.OTHER]
        cm = validate.enum("controller_mode", wire.ControllerMode, controller_mode, allowed)
        mm = validate.enum("motion_mode", wire.StartMotionMode, motion_mode)
        want = wire.START_TO_STATE_MOTION[mm]
        self._call(C.START_MOVE, controller_mode=int(cm), motion_mode=int(mm))
        if self._udp is not None:
            # Every state queued now was sent before the reply, so before the modes could show;
            # one of them may still show the modes of the previous motion (its last cycles).
            self._udp.drain()
        self._motion_started = True
        limit = self.state_timeout if timeout is None else float(timeout)
        deadline = time.monotonic() + limit
        rec = self._state
        seen = False
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            if self._recv(rec, remaining):
                seen = True
                if rec["controller_mode"] == cm and rec["motion_generator_mode"] == want:
                    return wire.RobotState(rec.copy(), self.packing)
        if not seen:
            raise NotConnected(self._no_state_message("came after StartMove"))
        state = wire.RobotState(rec, self.packing)
        errors = state.error_names
        raise CommandTimeout(
            f"StartMove({cm.name}, {mm.name}) was accepted, but within {limit:g} s the state did "
            f"not show controller mode {cm.name} with motion generator mode {want.name}; last "
            f"state: controller {wire.ControllerMode(state.controller_mode).name}, motion "
            f"{wire.MotionGeneratorMode(state.motion_generator_mode).name}, robot "
            f"{wire.RobotMode(state.robot_mode).name}"
            + (f", errors {', '.join(errors)}" if errors else "")
        )

    def stop_move(self) -> None:
        self._call(C.STOP_MOVE)
        self._motion_started = False

    def automatic_error_recovery(self) -> None:
        """Clear a reflex (error bits) so motion can start again."""
        self._call(C.AUTOMATIC_ERROR_RECOVERY)

    def reboot_robot(self) -> None:
        """The controller closes the TCP connection after its reply; so does this side (then
        commands raise NotConnected until reconnect())."""
        self._call(C.REBOOT_ROBOT)
        self._tcp.close()

    def get_safety_stop_state(self) -> wire.SafetyStopState:
        frame = self._call(C.GET_SAFETY_STOP_STATE)
        return wire.SafetyStopState(self._value(frame, "status", len(wire.SafetyStopState)))

    # -----------------------------------------------------------------------------------------
    # Setters

    def set_collision_behavior(self, thresholds) -> None:
        """Per-joint collision torque thresholds, Nm (0..collision_max of the model)."""
        v = validate.collision_thresholds(self.spec, thresholds)
        self._call(C.SET_COLLISION_BEHAVIOR, thresholds=self._wide(v))

    def set_cartesian_limit(self, size, frame, active: bool = True) -> None:
        """A safety box: size (3, m) and the pose of its centre (4x4) in base."""
        s = validate.box_size(size)
        t = validate.pose("frame", frame)
        on = validate.boolean("active", active)
        self._call(C.SET_CARTESIAN_LIMIT, size=s, frame=t.ravel(), activation=int(on))

    def set_joint_limit(self, upper, lower, auto_limit: bool = True) -> None:
        """Soft joint limits in rad (within the model's q_min..q_max, lower < upper).
        `auto_limit` is kept here for the command shaping; it is not sent."""
        up, lo = validate.joint_limits(self.spec, upper, lower)
        auto = validate.boolean("auto_limit", auto_limit)
        self._call(C.SET_JOINT_LIMIT, upper=self._wide(up), lower=self._wide(lo))
        self._joint_limits = JointLimits(up, lo, auto)

    def set_joint_impedance(self, stiffness) -> None:
        """Joint stiffness, Nm/rad (0..joint_impedance_max of the model)."""
        v = validate.joint_impedance(self.spec, stiffness)
        self._call(C.SET_JOINT_IMPEDANCE, stiffness=self._wide(v))

    def set_cartesian_impedance(self, stiffness) -> None:
        """Cartesian stiffness: X Y Z (N/m), then rotations (Nm/rad)."""
        v = validate.cartesian_impedance(self.spec, stiffness)
        self._call(C.SET_CARTESIAN_IMPEDANCE, stiffness=v)

    def set_coor(self, flange_T_tcp) -> None:
        """The tool frame: the TCP's pose relative to the flange (4x4)."""
        t = validate.pose("flange_T_tcp", flange_T_tcp)
        self._call(C.SET_COOR, tcp=t.ravel())
        self.model.set_tcp(t)

    def set_load(self, mass, center, inertia) -> None:
        """Payload: mass (kg), centre of mass (3, m), inertia (3 diagonal or 9 values, kg m^2)."""
        m, c, i = validate.load(self.spec, mass, center, inertia)
        self._call(C.SET_LOAD, mass=m, center=c, inertia=i)
        self.model.set_load(m, c, np.reshape(i, (3, 3)))

    def set_filters(self, joint_position_hz, cartesian_position_hz, torque_hz) -> None:
        """The controller's command low-pass cut-offs, Hz (1000 = off)."""
        self._call(
            C.SET_FILTERS,
            joint_position=validate.frequency(self.spec, "joint_position_hz", joint_position_hz),
            cartesian_position=validate.frequency(self.spec, "cartesian_position_hz",
                                                  cartesian_position_hz),
            torque=validate.frequency(self.spec, "torque_hz", torque_hz),
        )

    def set_torque_filter_cut_off_frequency(self, hz) -> None:
        """The torque sensor filter cut-off, Hz."""
        self._call(C.SET_TORQUE_FILTER_CUT_OFF_FREQUENCY,
                   frequency=validate.frequency(self.spec, "hz", hz))

    def set_cart_imp_desired_tau(self, wrench) -> None:
        """The wrench (N x3, Nm x3) a Cartesian impedance controller should apply."""
        self._call(C.SET_CART_IMP_DESIRED_TAU, wrench=validate.wrench(self.spec, wrench))

    def set_fc_coor(self, frame, fc_type: wire.FcFrameType | int) -> None:
        """The force-control frame (4x4, relative to the flange) and its type (0-based)."""
        t = validate.pose("frame", frame)
        k = validate.enum("fc_type", wire.FcFrameType, fc_type)
        self._call(C.SET_FC_COOR, frame=t.ravel(), type=int(k))

    def enable_virtual_guide(self, enable: bool, stiffness=None) -> None:
        """Switch the virtual guide; stiffness (6, as Cartesian impedance) defaults to zeros
        (v1.3.1 leaves these bytes unset)."""
        on = validate.boolean("enable", enable)
        k = np.zeros(6) if stiffness is None else validate.cartesian_impedance(self.spec, stiffness)
        self._call(C.ENABLE_VIRTUAL_GUIDE, enable=int(on), stiffness=k)

    # -----------------------------------------------------------------------------------------
    # IO, hand guiding, model

    def set_do(self, signal: wire.DigitalOutput | int, state: bool) -> None:
        s = validate.enum("signal", wire.DigitalOutput, signal)
        self._call(C.SET_DO, signal=int(s), state=int(validate.boolean("state", state)))

    def get_di(self, signal: wire.DigitalInput | int) -> bool:
        """True when the input is high."""
        s = validate.enum("signal", wire.DigitalInput, signal)
        return bool(self._value(self._call(C.GET_DI_STATE, signal=int(s)), "level", 2))

    def start_drag(self, space: wire.DragSpace | int, type: wire.DragType | int) -> None:
        """Hand guiding in joint or Cartesian space (wire numbering: 0-based)."""
        sp = validate.enum("space", wire.DragSpace, space)
        ty = validate.enum("type", wire.DragType, type)
        self._call(C.START_DRAG, space=int(sp), type=int(ty))

    def stop_drag(self) -> None:
        self._call(C.STOP_DRAG)

    def load_robot_model(self) -> dict[str, np.ndarray]:
        """The controller's model parameters: dh_param (28), rob_dim (21),
        dynamic_with_friction (66), dynamic_without_friction (45)."""
        frame = self._call(C.LOAD_ROBOT_MODEL)
        return {k: v for k, v in frame.fields.items() if k != "status"}
