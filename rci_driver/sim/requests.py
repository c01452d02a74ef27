"""The TCP commands: one handler per command, found in a table, each answering with its reply
fields or refusing with a status and a reason.

Status 2 ("invalid argument") for an argument the controller refuses (sim/arguments.py); the
other statuses as docs/sim.md lists them per command. A refusal is recorded as the robot's
last_rejection and printed; a failure reply still carries every reply field (zeros).
"""

from __future__ import annotations

import sys
import traceback
from collections.abc import Callable

import numpy as np

from rci_driver import protocol as wire
from rci_driver.errors import ArgumentError
from rci_driver.protocol import (
    Command,
    ControllerMode,
    DragSpace,
    DragType,
    FcFrameType,
    SafetyStopState,
    StartMotionMode,
)
from rci_driver.sim import arguments
from rci_driver.sim.physics import Mode
from rci_driver.sim.robot import DI_COUNT, SimRobot

C = ControllerMode
# The five combinations the vendor client's startMove accepts; anything else is status 5.
VALID_MODES = {
    (C.JOINT_POSITION, StartMotionMode.JOINT_POSITION): Mode.SERVO,
    (C.JOINT_IMPEDANCE, StartMotionMode.JOINT_POSITION): Mode.JOINT_IMPEDANCE,
    (C.CARTESIAN_POSITION, StartMotionMode.CARTESIAN_POSITION): Mode.SERVO,
    (C.CARTESIAN_IMPEDANCE, StartMotionMode.CARTESIAN_POSITION): Mode.CARTESIAN_IMPEDANCE,
    (C.TORQUE, StartMotionMode.IDLE): Mode.TORQUE,
}
# Setters refused (status 1, "command not possible") while a motion or hand guiding runs.
NOT_DURING_MOTION = frozenset((
    Command.SET_MOTOR_POWER, Command.SET_CARTESIAN_LIMIT, Command.SET_JOINT_LIMIT,
    Command.SET_COOR, Command.SET_LOAD, Command.SET_FC_COOR, Command.START_DRAG,
    Command.REBOOT_ROBOT,
))
OK = {"status": 0}


class Refused(Exception):
    """The controller answers the request with a failure status."""

    def __init__(self, status: int, reason: str) -> None:
        super().__init__(reason)
        self.status = status
        self.reason = reason


Handler = Callable[[SimRobot, dict], dict]
HANDLERS: dict[Command, Handler] = {}


def handles(cmd: Command) -> Callable[[Handler], Handler]:
    def register(fn: Handler) -> Handler:
        HANDLERS[cmd] = fn
        return fn
    return register


def handle_request(robot: SimRobot, frame: wire.Frame) -> bytes:
    """Execute one TCP request; returns the reply (exactly its size, id and command echoed)."""
    robot.counters["tcp_requests"] += 1
    cmd = frame.command
    try:
        if cmd in NOT_DURING_MOTION and (robot.moving or robot.dragging):
            raise Refused(1, "not possible while a motion or hand guiding runs")
        fields = dict(HANDLERS[cmd](robot, frame.fields))  # a copy: the zeros go in below
    except Refused as e:
        fields = _refuse(robot, cmd, e.status, e.reason)
    except ArgumentError as e:
        fields = _refuse(robot, cmd, 2, str(e))
    except Exception as e:  # a bug must not take the controller down: answer "not possible"
        traceback.print_exc()
        fields = _refuse(robot, cmd, 1, f"internal error: {e!r}")
    for f in wire.COMMANDS[cmd].reply.fields:  # failure replies still carry every field
        if f.name not in fields:
            fields[f.name] = 0 if f.count == 1 else np.zeros(f.count)
    return wire.encode_reply(cmd, frame.command_id, **fields)


def _refuse(robot: SimRobot, cmd: Command, status: int, reason: str) -> dict:
    robot.last_rejection = {"command": cmd.name, "status": status, "reason": reason}
    print(f"rci_driver.sim: {cmd.name} -> status {status}: {reason}", file=sys.stderr)
    return {"status": status}


def _flag(name: str, value: int, status: int, words: str = "0 or 1") -> bool:
    if value > 1:
        raise Refused(status, f"{name} = {value} is not {words}")
    return bool(value)


def _not_held(robot: SimRobot, status: int) -> None:
    if robot.estop != SafetyStopState.NONE:
        raise Refused(status, f"{robot.estop.name} is held")


# -- the controller's life ------------------------------------------------------------------------


@handles(Command.CONNECT)
@handles(Command.REBOOT_ROBOT)  # the server drops TCP and pauses the stream after replying
def _accept(robot: SimRobot, f: dict) -> dict:
    return OK


@handles(Command.SET_MOTOR_POWER)
def _set_motor_power(robot: SimRobot, f: dict) -> dict:
    on = _flag("power", f["power"], 2, "0 (off) or 1 (on)")
    if on:
        _not_held(robot, 1)
    robot.set_motor_power(on)
    return OK


@handles(Command.GET_MOTOR_STATE)
def _get_motor_state(robot: SimRobot, f: dict) -> dict:
    return {"status": int(robot.motor_on)}


@handles(Command.GET_SAFETY_STOP_STATE)
def _get_safety_stop_state(robot: SimRobot, f: dict) -> dict:
    return {"status": int(robot.estop)}


@handles(Command.AUTOMATIC_ERROR_RECOVERY)
def _automatic_error_recovery(robot: SimRobot, f: dict) -> dict:
    _not_held(robot, 4)
    robot.errors[:] = 0
    return OK


@handles(Command.LOAD_ROBOT_MODEL)
def _load_robot_model(robot: SimRobot, f: dict) -> dict:
    dh = np.zeros(28)
    dh[7 + robot.spec.wire_slots] = robot.spec.dh_d
    return {"status": 0, "dh_param": dh, "rob_dim": np.zeros(21),
            "dynamic_with_friction": np.zeros(66), "dynamic_without_friction": np.zeros(45)}


# -- motions ---------------------------------------------------------------------------------------


@handles(Command.START_MOVE)
def _start_move(robot: SimRobot, f: dict) -> dict:
    ctrl, motion = f["controller_mode"], f["motion_mode"]
    _not_held(robot, 7)
    key = (ctrl, motion)
    if ctrl >= len(ControllerMode) or motion >= len(StartMotionMode) or key not in VALID_MODES:
        combos = ", ".join(f"({c.value} {c.name}, {m.value} {m.name})" for c, m in VALID_MODES)
        raise Refused(5, f"controller mode {ctrl} with motion generator mode {motion} is not "
                         f"one of {combos}")
    if robot.errors.any():
        raise Refused(6, "error bits are set: " + ", ".join(wire.error_names(robot.errors))
                      + "; send AutomaticErrorRecovery first")
    if not robot.motor_on:
        raise Refused(3, "motors are off (SetMotorPower 1 first)")
    if robot.moving or robot.dragging:
        raise Refused(3, "a motion or hand guiding is already running")
    robot.start_motion(ControllerMode(ctrl), StartMotionMode(motion), VALID_MODES[key])
    return OK


@handles(Command.STOP_MOVE)
def _stop_move(robot: SimRobot, f: dict) -> dict:
    return _stop(robot, robot.moving)


@handles(Command.START_DRAG)
def _start_drag(robot: SimRobot, f: dict) -> dict:
    space = arguments.member("space", DragSpace, f["space"])
    kind = arguments.member("type", DragType, f["type"])
    if space == DragSpace.JOINT and kind != DragType.FREE:
        raise Refused(2, "joint-space guiding is free only (type 2 FREE)")
    _not_held(robot, 1)
    if robot.errors.any():
        raise Refused(1, "error bits are set; send AutomaticErrorRecovery first")
    if not robot.motor_on:
        raise Refused(1, "motors are off (SetMotorPower 1 first)")
    robot.start_drag(space, kind)
    return OK


@handles(Command.STOP_DRAG)
def _stop_drag(robot: SimRobot, f: dict) -> dict:
    return _stop(robot, robot.dragging)


def _stop(robot: SimRobot, running: bool) -> dict:
    """StopMove / StopDrag end what runs and hold the arm there; with nothing running, success."""
    if running:
        robot.stop()
    return OK


@handles(Command.ENABLE_VIRTUAL_GUIDE)
def _enable_virtual_guide(robot: SimRobot, f: dict) -> dict:
    robot.virtual_guide = _flag("enable", f["enable"], 1)
    return OK


# -- settings --------------------------------------------------------------------------------------


@handles(Command.SET_CARTESIAN_LIMIT)
def _set_cartesian_limit(robot: SimRobot, f: dict) -> dict:
    size = arguments.box_size(f["size"])
    frame = arguments.pose("frame", f["frame"])
    active = _flag("activation", f["activation"], 2)
    robot.checks.box.set(size, frame, active)
    return OK


@handles(Command.SET_JOINT_LIMIT)
def _set_joint_limit(robot: SimRobot, f: dict) -> dict:
    up, lo = arguments.soft_limits(robot.spec, robot.joints(f["upper"]), robot.joints(f["lower"]))
    robot.checks.set_soft_limits(lo, up)
    return OK


@handles(Command.SET_COLLISION_BEHAVIOR)
def _set_collision_behavior(robot: SimRobot, f: dict) -> dict:
    robot.collision_thresholds = arguments.within(
        "thresholds", robot.joints(f["thresholds"]), 0.0, robot.spec.collision_max, "Nm")
    return OK


@handles(Command.SET_JOINT_IMPEDANCE)
def _set_joint_impedance(robot: SimRobot, f: dict) -> dict:
    robot.physics.K_joint[:] = arguments.within(
        "stiffness", robot.joints(f["stiffness"]), 0.0, robot.spec.joint_impedance_max, "Nm/rad")
    return OK


@handles(Command.SET_CARTESIAN_IMPEDANCE)
def _set_cartesian_impedance(robot: SimRobot, f: dict) -> dict:
    robot.physics.K_cart[:] = arguments.within(
        "stiffness", f["stiffness"], 0.0, robot.spec.cartesian_impedance_max,
        "(N/m x3, Nm/rad x3)")
    return OK


@handles(Command.SET_COOR)
def _set_coor(robot: SimRobot, f: dict) -> dict:
    robot.model.set_tcp(arguments.pose("tcp", f["tcp"]))
    robot.physics.update_kinematics()
    return OK


@handles(Command.SET_LOAD)
def _set_load(robot: SimRobot, f: dict) -> dict:
    mass, center, inertia = arguments.payload(robot.spec, f["mass"], f["center"], f["inertia"])
    try:
        robot.model.set_load(mass, center, inertia)
    except ValueError as e:
        raise Refused(2, str(e)) from None
    return OK


@handles(Command.SET_CART_IMP_DESIRED_TAU)
def _set_cart_imp_desired_tau(robot: SimRobot, f: dict) -> dict:
    most = robot.spec.wrench_max
    robot.physics.F_desired[:] = arguments.within("wrench", f["wrench"], -most, most,
                                                  "(N x3, Nm x3)")
    return OK


@handles(Command.SET_FILTERS)
def _set_filters(robot: SimRobot, f: dict) -> dict:
    keys = ("joint_position", "cartesian_position", "torque")
    robot.filter_hz.update({k: arguments.cut_off(robot.spec, k, f[k]) for k in keys})
    robot.executor.set_filters(*(robot.filter_hz[k] for k in keys))
    return OK


@handles(Command.SET_TORQUE_FILTER_CUT_OFF_FREQUENCY)
def _set_torque_filter_cut_off_frequency(robot: SimRobot, f: dict) -> dict:
    hz = arguments.cut_off(robot.spec, "frequency", f["frequency"])
    robot.filter_hz["torque_sensor"] = hz
    robot.physics.set_sensor_filter(hz)
    return OK


@handles(Command.SET_FC_COOR)
def _set_fc_coor(robot: SimRobot, f: dict) -> dict:
    frame = arguments.pose("frame", f["frame"])
    kind = arguments.member("type", FcFrameType, f["type"])
    robot.physics.fc_frame = frame.copy()
    robot.physics.fc_type = kind
    return OK


# -- I/O -------------------------------------------------------------------------------------------


@handles(Command.SET_DO)
def _set_do(robot: SimRobot, f: dict) -> dict:
    signal = arguments.member("signal", wire.DigitalOutput, f["signal"])
    robot.do[signal] = int(_flag("state", f["state"], 2, "0 (low) or 1 (high)"))
    return OK


@handles(Command.GET_DI_STATE)
def _get_di_state(robot: SimRobot, f: dict) -> dict:
    if f["signal"] >= DI_COUNT:
        raise Refused(1, f"signal = {f['signal']} is not DI0_0..DI1_1 (0..5)")
    return {"status": 0, "level": robot.di[f["signal"]]}

