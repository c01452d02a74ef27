"""Bad input at the node: every service and both actions with wrong lengths, NaN/inf, values out
of range and calls in the wrong state; parameters bad at start and at run time; spoofed states
reported. Each refusal must say `success: false` with the field and its limit, and send nothing
that changes the robot (the simulator counts every TCP request, by command).

test_node.py has one bad request per field kind; this file is the systematic table: a test
checks that the tables name every service the node offers.
"""

from __future__ import annotations

import math
import socket
import subprocess
import sys

import numpy as np
import pytest
from helpers import loopback_address, poll_until
from node_harness import format_param, rig_fixture

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import Pose  # noqa: E402
from node_calls import action, status  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from rci_driver import protocol as wire  # noqa: E402
from rci_driver.controllers.registry import discover  # noqa: E402
from rci_driver.node import params as P  # noqa: E402
from rci_driver.spec import load_spec  # noqa: E402
from rci_msgs import msg as M  # noqa: E402
from rci_msgs import srv as S  # noqa: E402
from rci_msgs.action import MoveCartesian, MoveJoints  # noqa: E402

SPEC = load_spec("xMatePro7")
NAN, INF = math.nan, math.inf
READ_ONLY = {"GET_MOTOR_STATE", "GET_SAFETY_STOP_STATE", "GET_DI_STATE"}


# io_rate 0: no TCP polling, so the simulator only counts what a service sends
rig = rig_fixture(params={"realtime.priority": 70, "io_rate": 0.0, "diagnostics_rate": 5.0},
                  plugins=False, loss_threshold=500)  # a busy machine must not end the motion


def pose(xyz=(0.0, 0.0, 0.0), quat=(0.0, 0.0, 0.0, 1.0)) -> Pose:
    p = Pose()
    p.position.x, p.position.y, p.position.z = xyz
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = quat
    return p


def lim(values, unit: str) -> str:
    """How validate.py words a range, e.g. '0..75 Nm'."""
    lo, hi = values
    return f"{lo:g}..{hi:g} {unit}".rstrip()


N = SPEC.n
OK_Q = [0.0] * N
OK_POSE = pose()
COLL = lim((0, SPEC.collision_max[0]), "Nm")
JIMP = lim((0, SPEC.joint_impedance_max[0]), "Nm/rad")
CIMP = lim((0, SPEC.cartesian_impedance_max[5]), "(N/m x3, Nm/rad x3)")
WR = lim((-SPEC.wrench_max[0], SPEC.wrench_max[0]), "(N x3, Nm x3)")
HZ = lim(SPEC.filter_range, "Hz")
Q1 = lim((SPEC.q_min[1], SPEC.q_max[1]), "rad")
QUAT = "a unit quaternion"
N_VALUES = f"{N} values (one per joint"

# (service, type, request fields, words the message must hold: the field, then its limit)
BAD = [
    ("set_collision_behavior", S.SetCollisionBehavior, dict(thresholds=[10.0] * 3),
     ("thresholds has 3 values", N_VALUES)),
    ("set_collision_behavior", S.SetCollisionBehavior, dict(thresholds=[10.0] * 8),
     ("thresholds has 8 values", N_VALUES)),
    ("set_collision_behavior", S.SetCollisionBehavior, dict(thresholds=[]),
     ("thresholds has 0 values", N_VALUES)),
    ("set_collision_behavior", S.SetCollisionBehavior, dict(thresholds=[INF] + [1.0] * 6),
     ("thresholds[0] = inf is not finite", "finite")),
    ("set_collision_behavior", S.SetCollisionBehavior, dict(thresholds=[1.0] * 6 + [-1.0]),
     ("thresholds[6] = -1.0", lim((0, SPEC.collision_max[6]), "Nm"))),
    ("set_collision_behavior", S.SetCollisionBehavior, dict(thresholds=[80.0] + [1.0] * 6),
     ("thresholds[0] = 80.0 is out of range", COLL)),
    ("set_joint_impedance", S.SetJointImpedance, dict(stiffness=[1.0] * 6),
     ("stiffness has 6 values", N_VALUES)),
    ("set_joint_impedance", S.SetJointImpedance, dict(stiffness=[NAN] + [1.0] * 6),
     ("stiffness[0] = nan is not finite", "finite")),
    ("set_joint_impedance", S.SetJointImpedance, dict(stiffness=[3001.0] + [1.0] * 6),
     ("stiffness[0] = 3001.0", JIMP)),
    ("set_cartesian_impedance", S.SetCartesianImpedance, dict(stiffness=[NAN] + [1.0] * 5),
     ("stiffness[0] = nan is not finite", "finite")),
    ("set_cartesian_impedance", S.SetCartesianImpedance, dict(stiffness=[1.0] * 5 + [301.0]),
     ("stiffness[5] = 301.0", CIMP)),
    ("set_cartesian_impedance", S.SetCartesianImpedance, dict(stiffness=[-1.0] + [1.0] * 5),
     ("stiffness[0] = -1.0", "0..3000")),
    ("set_tcp", S.SetTcp, dict(flange_to_tcp=pose((0.0, INF, 0.0))),
     ("flange_to_tcp.position[1] = inf is not finite", "finite")),
    ("set_tcp", S.SetTcp, dict(flange_to_tcp=pose(quat=(0.0, 0.0, NAN, 1.0))),
     ("flange_to_tcp.orientation[2] = nan", "finite")),
    ("set_tcp", S.SetTcp, dict(flange_to_tcp=pose(quat=(0.0, 0.0, 0.5, 0.5))),
     ("flange_to_tcp.orientation has norm 0.707107", QUAT)),
    ("set_load", S.SetLoad, dict(mass=NAN, center=[0.0] * 3, inertia=[0.0] * 9),
     ("mass = nan is not finite", "finite")),
    ("set_load", S.SetLoad, dict(mass=-0.1, center=[0.0] * 3, inertia=[0.0] * 9),
     ("mass = -0.1", lim((0, SPEC.payload_max), "kg"))),
    ("set_load", S.SetLoad, dict(mass=7.5, center=[0.0] * 3, inertia=[0.0] * 9),
     ("mass = 7.5 is out of range", lim((0, SPEC.payload_max), "kg"))),
    ("set_load", S.SetLoad, dict(mass=1.0, center=[0.0, INF, 0.0], inertia=[0.0] * 9),
     ("center[1] = inf is not finite", "finite")),
    ("set_load", S.SetLoad, dict(mass=1.0, center=[0.0] * 3,
                                 inertia=[-0.1, 0, 0, 0, 0.1, 0, 0, 0, 0.1]),
     ("inertia[0] = -0.1 has a negative diagonal", "0 or more kg m^2")),
    ("set_load", S.SetLoad, dict(mass=1.0, center=[0.0] * 3, inertia=[NAN] + [0.0] * 8),
     ("inertia[0] = nan is not finite", "finite")),
    ("set_filters", S.SetFilters, dict(joint_position_hz=100.0, cartesian_position_hz=-1.0,
                                       torque_hz=100.0), ("cartesian_position_hz = -1.0", HZ)),
    ("set_filters", S.SetFilters, dict(joint_position_hz=100.0, cartesian_position_hz=100.0,
                                       torque_hz=NAN), ("torque_hz = nan is not finite", "finite")),
    ("set_filters", S.SetFilters, dict(joint_position_hz=1000.5, cartesian_position_hz=100.0,
                                       torque_hz=100.0), ("joint_position_hz = 1000.5", HZ)),
    ("set_torque_filter_cutoff", S.SetTorqueFilterCutoff, dict(frequency=INF),
     ("frequency = inf is not finite", "finite")),
    ("set_torque_filter_cutoff", S.SetTorqueFilterCutoff, dict(frequency=2000.0),
     ("frequency = 2000.0 is out of range", HZ)),
    ("set_desired_wrench", S.SetDesiredWrench, dict(wrench=[0.0] * 5 + [NAN]),
     ("wrench[5] = nan is not finite", "finite")),
    ("set_desired_wrench", S.SetDesiredWrench, dict(wrench=[0.0, -61.0, 0.0, 0.0, 0.0, 0.0]),
     ("wrench[1] = -61.0 is out of range", WR)),
    ("set_force_control_frame", S.SetForceControlFrame, dict(frame=OK_POSE, type=3),
     ("type = 3 is not an accepted FcFrameType", "0 WORLD, 1 TOOL, 2 PATH")),
    ("set_force_control_frame", S.SetForceControlFrame,
     dict(frame=pose((NAN, 0.0, 0.0)), type=0), ("frame.position[0] = nan", "finite")),
    ("set_force_control_frame", S.SetForceControlFrame,
     dict(frame=pose(quat=(0.0, 0.0, 0.0, 2.0)), type=0), ("frame.orientation has norm 2", QUAT)),
    ("set_cartesian_limit", S.SetCartesianLimit,
     dict(size=[1.0, NAN, 1.0], center=OK_POSE, active=True), ("size[1] = nan", "finite")),
    ("set_cartesian_limit", S.SetCartesianLimit,
     dict(size=[1.0, 1.0, -2.0], center=OK_POSE, active=True),
     ("size[2] = -2.0 is not a positive size", "greater than 0 m")),
    ("set_cartesian_limit", S.SetCartesianLimit,
     dict(size=[1.0, 1.0, 1.0], center=pose(quat=(0.0, 0.0, 0.0, 0.0)), active=True),
     ("center.orientation has norm 0", QUAT)),
    ("set_joint_limit", S.SetJointLimit, dict(upper=[1.0] * 6, lower=[-1.0] * 7, auto_limit=True),
     ("upper has 6 values", N_VALUES)),
    ("set_joint_limit", S.SetJointLimit, dict(upper=[1.0] * 7, lower=[-1.0] * 8, auto_limit=True),
     ("lower has 8 values", N_VALUES)),
    ("set_joint_limit", S.SetJointLimit,
     dict(upper=[1.0] * 7, lower=[-1.0, NAN] + [-1.0] * 5, auto_limit=False),
     ("lower[1] = nan is not finite", "finite")),
    ("set_joint_limit", S.SetJointLimit,
     dict(upper=[1.0, 2.5] + [1.0] * 5, lower=[-1.0] * 7, auto_limit=False),
     ("upper[1] = 2.5 is out of range", Q1)),
    ("set_joint_limit", S.SetJointLimit,
     dict(upper=[1.0] * 7, lower=[-1.0] * 3 + [1.0] + [-1.0] * 3, auto_limit=False),
     ("lower[3] = 1.0 is not below upper[3] = 1 rad", "lower < upper")),
    ("set_digital_output", S.SetDigitalOutput, dict(signal=6, state=True),
     ("signal = 6 is not an accepted DigitalOutput", "0 DO0_0")),
    ("set_digital_output", S.SetDigitalOutput, dict(signal=255, state=False),
     ("signal = 255", "5 DO1_1")),
    ("get_digital_input", S.GetDigitalInput, dict(signal=6),
     ("signal = 6 is not an accepted DigitalInput", "5 DI1_1")),
    ("start_drag", S.StartDrag, dict(space=2, type=2),
     ("space = 2 is not an accepted DragSpace", "0 JOINT, 1 CARTESIAN")),
    ("start_drag", S.StartDrag, dict(space=1, type=3),
     ("type = 3 is not an accepted DragType", "2 FREE")),
    ("enable_virtual_guide", S.EnableVirtualGuide, dict(enable=True, stiffness=[INF] + [0.0] * 5),
     ("stiffness[0] = inf is not finite", "finite")),
    ("enable_virtual_guide", S.EnableVirtualGuide,
     dict(enable=True, stiffness=[0.0] * 3 + [400.0, 0.0, 0.0]), ("stiffness[3] = 400.0", CIMP)),
    ("switch_controller", S.SwitchController, dict(name="no_such_controller"),
     ("name = 'no_such_controller' is not a selectable controller", "joint_position")),
    ("switch_controller", S.SwitchController, dict(name="move_joints"),
     ("name = 'move_joints' is not a selectable", "joint_impedance")),
]
# Refused while a controller runs (the controller's own rule, so the node does not even ask).
WHILE_RUNNING = [
    ("set_cartesian_limit", S.SetCartesianLimit,
     dict(size=[1.0, 1.0, 1.0], center=OK_POSE, active=True)),
    ("set_joint_limit", S.SetJointLimit,
     dict(upper=list(SPEC.q_max - 0.1), lower=list(SPEC.q_min + 0.1), auto_limit=False)),
    ("set_tcp", S.SetTcp, dict(flange_to_tcp=pose((0.0, 0.0, 0.1)))),
    ("set_load", S.SetLoad, dict(mass=1.0, center=[0.0] * 3, inertia=[0.0] * 9)),
    ("set_force_control_frame", S.SetForceControlFrame, dict(frame=OK_POSE, type=1)),
    ("start_drag", S.StartDrag, dict(space=1, type=2)),
    ("set_motor_power", S.SetMotorPower, dict(on=True)),
    ("reboot_robot", Trigger, {}),
]
# Refused with the motors off (the node reads the motor state: a read-only query).
MOTORS_OFF = [
    ("switch_controller", S.SwitchController, dict(name="joint_position")),
    ("switch_controller", S.SwitchController, dict(name="cartesian_impedance")),
    ("start_drag", S.StartDrag, dict(space=0, type=2)),
]
# Nothing a caller could get wrong: no request fields (tested for their effect in test_node.py).
NO_INPUT = {"get_motor_state", "get_safety_stop_state", "load_robot_model", "list_controllers",
            "stop_drag", "stop_move", "error_recovery"}
GOALS_BAD = [
    (MoveJoints, "move_joints", MoveJoints.Goal(positions=[0.0] * 8, speed_factor=0.5),
     ("positions has 8 values", N_VALUES)),
    (MoveJoints, "move_joints", MoveJoints.Goal(positions=[], speed_factor=0.5),
     ("positions has 0 values", N_VALUES)),
    (MoveJoints, "move_joints", MoveJoints.Goal(positions=[0.0] * 6 + [INF], speed_factor=0.5),
     ("positions[6] = inf is not finite", "finite")),
    (MoveJoints, "move_joints", MoveJoints.Goal(positions=[0.0, -2.5] + [0.0] * 5,
                                                speed_factor=0.5),
     ("positions[1] = -2.5 is out of range", Q1)),
    (MoveJoints, "move_joints", MoveJoints.Goal(positions=OK_Q, speed_factor=NAN),
     ("speed_factor = nan is not finite", "finite")),
    (MoveJoints, "move_joints", MoveJoints.Goal(positions=OK_Q, speed_factor=1.5),
     ("speed_factor = 1.5 is out of range", "0.001..1")),
    (MoveCartesian, "move_cartesian",
     MoveCartesian.Goal(target=pose((0.4, NAN, 0.4)), speed_factor=0.5, elbow=NAN),
     ("target.position[1] = nan is not finite", "finite")),
    (MoveCartesian, "move_cartesian",
     MoveCartesian.Goal(target=pose((0.4, 0.0, 0.4), (0.0, 0.0, 0.0, 0.9)), speed_factor=0.5,
                        elbow=NAN), ("target.orientation has norm 0.9", QUAT)),
    (MoveCartesian, "move_cartesian",
     MoveCartesian.Goal(target=pose((0.4, 0.0, 0.4)), speed_factor=-0.5, elbow=NAN),
     ("speed_factor = -0.5 is out of range", "0.001..1")),
    (MoveCartesian, "move_cartesian",
     MoveCartesian.Goal(target=pose((0.4, 0.0, 0.4)), speed_factor=0.5, elbow=4.0),
     ("elbow = 4.0 is out of range", "-3.14159..3.14159 rad")),
    (MoveCartesian, "move_cartesian",
     MoveCartesian.Goal(target=pose((0.4, 0.0, 0.4)), speed_factor=0.5, elbow=INF),
     ("elbow = inf is not finite", "-pi..pi rad, or NaN (free)")),
    (MoveCartesian, "move_cartesian",
     MoveCartesian.Goal(target=pose((3.0, 0.0, 0.4)), speed_factor=0.5, elbow=NAN),
     ("target", "a reachable pose")),
]


def quiet(rig) -> tuple[dict, dict]:
    """The simulator's counters and per-command requests, to compare after the bad calls."""
    s = status(rig)
    return s, dict(s["requests"])


def test_tables_cover_every_service_the_node_offers(rig):
    def offered() -> set[str]:
        return {n.rsplit("/", 1)[1] for n, _ in rig.client.get_service_names_and_types()
                if n.startswith(f"{rig.node_name}/") and "parameter" not in n
                and "_action" not in n and "type_description" not in n}

    tables = {t[0] for t in BAD + WHILE_RUNNING + MOTORS_OFF} | NO_INPUT
    # discovery brings the services one by one: wait until the sets agree, or show the difference
    poll_until(lambda: offered() == tables, 10.0, "the node's services to be the tables'",
               interval=0.2, detail=lambda: (offered() - tables, tables - offered()))
    assert {t[1] for t in GOALS_BAD} == {"move_joints", "move_cartesian"}


def test_bad_arguments_are_refused_naming_field_and_limit(rig):
    before, requests = quiet(rig)
    for name, srv, fields, (field, limit) in BAD:
        r = rig.call(srv, name, **fields)
        assert not r.success, (name, fields)
        assert field in r.message and "allowed:" in r.message and limit in r.message, \
            (name, r.message)
    after = status(rig)
    assert after["counters"]["tcp_requests"] == before["counters"]["tcp_requests"], \
        after["requests"]
    assert after["settings"] == before["settings"] and after["do"] == before["do"]
    assert not after["moving"] and not after["dragging"]


def test_bad_goals_are_refused_naming_field_and_limit(rig):
    before = status(rig)
    for kind, name, goal, (field, limit) in GOALS_BAD:
        _, res, _ = action(rig, kind, name, goal)
        assert not res.success, (name, goal)
        assert field in res.message and limit in res.message, (name, res.message)
    after = status(rig)
    assert after["counters"]["tcp_requests"] == before["counters"]["tcp_requests"]
    assert after["counters"]["commands_executed"] == before["counters"]["commands_executed"]
    assert not after["moving"]


def test_wrong_state_motors_off(rig):
    assert not status(rig)["motor_on"]
    before, requests = quiet(rig)
    for name, srv, fields in MOTORS_OFF:
        r = rig.call(srv, name, **fields)
        assert not r.success and "the motors are off" in r.message, (name, r.message)
        assert "set_motor_power with on: true" in r.message
    goal = MoveJoints.Goal(positions=status(rig)["q"], speed_factor=0.5)
    _, res, _ = action(rig, MoveJoints, "move_joints", goal)
    assert not res.success and "motors are off" in res.message, res.message
    after = status(rig)
    sent = {k: v - requests.get(k, 0) for k, v in after["requests"].items()
            if v != requests.get(k, 0)}
    assert set(sent) <= READ_ONLY, sent  # only queries reached the robot
    assert not after["moving"] and not after["dragging"] and not after["motor_on"]
    assert after["counters"]["commands_executed"] == before["counters"]["commands_executed"]


def test_wrong_state_motion_running(rig):
    assert rig.call(S.SetMotorPower, "set_motor_power", on=True).success
    r = rig.call(S.SwitchController, "switch_controller", name="joint_position")
    assert r.success, r.message
    try:
        before, requests = quiet(rig)
        assert before["moving"]
        prev = None
        for name, srv, fields in WHILE_RUNNING:
            st = status(rig)
            assert st["moving"], (name, st["last_error"], prev)
            r = rig.call(srv, name, **fields)
            prev = (name, r.success, r.message)
            assert not r.success, (name, r.message)
            assert "not while joint_position runs" in r.message and "stop_move" in r.message, \
                (name, r.message)
        after = status(rig)
        assert after["requests"] == requests, after["requests"]
        assert after["settings"] == before["settings"] and after["moving"]
        assert after["errors"] == []
    finally:
        assert rig.call(Trigger, "stop_move").success
        assert rig.call(S.SetMotorPower, "set_motor_power", on=False).success


# ---------------------------------------------------------------------------------------------
# parameters at run time


RUNTIME_BAD = [
    ("joint_states_rate", -1.0, "joint_states_rate = -1.0 is out of range; allowed: 0..1000 Hz"),
    ("wrench_rate", 1000.5, "wrench_rate = 1000.5 is out of range"),
    ("io_rate", 101.0, "io_rate = 101.0 is out of range; allowed: 0..100 Hz"),
    ("tcp_pose_rate", NAN, "tcp_pose_rate = nan is not finite"),
    ("robot_state_rate", "fast", "robot_state_rate = 'fast' is not numeric"),
    ("diagnostics_rate", True, "diagnostics_rate = True is a bool"),
    ("controllers.joint_position.speed_factor", 0.0, "controllers.joint_position.speed_factor = "
     "0.0 is out of range"),
    ("controllers.joint_impedance.stiffness", [1.0, 2.0], "controllers.joint_impedance.stiffness "
     "has 2 values"),
    ("controllers.hand_guiding.space", "sideways", "controllers.hand_guiding.space = 'sideways' "
     "is not one of the choices; allowed: joint, cartesian"),
    ("controllers.joint_position.no_such", 1.0, "undeclared parameter"),  # rclpy's own refusal
    ("robot_port", 1338, "robot_port takes effect at start only; restart the node"),
]


def test_runtime_parameter_changes_are_refused_with_a_reason(rig):
    from rcl_interfaces.srv import GetParameters

    names = [n for n, _, _ in RUNTIME_BAD if "no_such" not in n]
    before = rig.call(GetParameters, "get_parameters", names=names).values
    for name, value, words in RUNTIME_BAD:
        res = rig.set_params(**{name: value})
        assert not res[0].successful, name
        assert words in res[0].reason, (name, res[0].reason)
    after = rig.call(GetParameters, "get_parameters", names=names).values
    assert after == before


# ---------------------------------------------------------------------------------------------
# spoofed states at the node's UDP port are dropped, counted and reported


def test_spoofed_states_are_counted_in_link_statistics_and_diagnostics(rig):
    link = rig.record(M.LinkStatistics, "/link_statistics")
    diag = rig.record(DiagnosticArray, "/diagnostics")
    base = link.wait(timeout=5.0).rejected_packets
    host = loopback_address()
    while host in (rig.sim.address, rig.sim.client_address):
        host = loopback_address()
    fake = wire.new_state()
    fake["message_id"], fake["q"][:] = 2**62, 1.0
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoof.bind((host, 0))
    try:
        for _ in range(40):
            spoof.sendto(wire.encode(fake), (rig.sim.client_address, rig.sim.client_port))
        m = link.wait(lambda m: m.rejected_packets >= base + 40, timeout=5.0)
        assert m.rejected_packets == base + 40

        def spoofed(d):
            s = {x.name: x for x in d.status}.get("rci_driver: link")
            return s is not None and int({kv.key: kv.value for kv in s.values}.get(
                "rejected sources", -1)) >= 40

        d = diag.wait(spoofed, timeout=5.0)
        values = {kv.key: kv.value for kv in {x.name: x for x in d.status}[
            "rci_driver: link"].values}
        assert values["malformed datagrams"] == "0"
        rs = rig.record(M.RobotState, "/robot_state").wait(timeout=5.0)
        assert rs.message_id < 2**61 and not np.allclose(rs.q, 1.0)
        spoof.setblocking(False)
        with pytest.raises(BlockingIOError):  # nothing was sent back to the spoofer
            spoof.recv(4096)
    finally:
        spoof.close()


# ---------------------------------------------------------------------------------------------
# parameters at start: every SCHEMA parameter in-process, a few real starts


def _bad_values(name: str, rule) -> list:
    """A wrong type and, where the rule has one, a value outside its range/length/choices."""
    t = rule.type
    if t is bool:
        return ["yes", 2]
    if t is str:
        return [5] + (["no_such_choice"] if rule.choices else [])
    if t is int:
        return ["x", 1.5] + ([rule.min - 1] if rule.min is not None else []) + \
            ([rule.max + 1] if rule.max is not None else [])
    if t is float:
        bad = ["x", NAN, [1.0]]
        lo = rule.min(SPEC) if callable(rule.min) else rule.min
        hi = rule.max(SPEC) if callable(rule.max) else rule.max
        return bad + ([lo - 1] if lo is not None else []) + ([hi + 1] if hi is not None else [])
    n = {"n": N, None: 3}.get(rule.length, rule.length)
    hi = rule.max(SPEC) if callable(rule.max) else rule.max
    over = [] if hi is None else [[float(np.max(hi)) + 1.0] * n]
    return ["x", [0.0] * (n + 1), [NAN] * n] + over


START_CASES = [(n, v) for n, rule in P.SCHEMA.items() for v in _bad_values(n, rule)]


@pytest.mark.parametrize("name,value", START_CASES, ids=[f"{n}={v!r}" for n, v in START_CASES])
def test_every_start_parameter_is_checked(name, value):
    values = P.load_defaults()
    values[name] = value
    with pytest.raises(P.ConfigError) as e:
        P.check(values)
    text = str(e.value)
    assert text.startswith(f"parameter {name}"), text
    assert "allowed:" in text or "values" in text, text


def test_every_controller_parameter_is_checked():
    plugins, _ = discover()
    checked = 0
    for pname, info in plugins.items():
        for name, ps in info.cls.parameters.items():
            full = f"controllers.{pname}.{name}"
            for value in _bad_values(full, ps):
                values = {k: p.default_for(SPEC) for k, p in info.cls.parameters.items()}
                values[name] = value
                with pytest.raises(ValueError) as e:
                    info.cls.check_parameters(SPEC, values, f"controllers.{pname}.")
                assert full in str(e.value), str(e.value)
                checked += 1
    assert checked > 20


@pytest.mark.parametrize("name,value,words", [
    ("robot_model", "xMate99", "parameter robot_model = 'xMate99' is not one of the choices"),
    ("robot_port", "abc", "parameter robot_port = 'abc' is not an integer"),
    ("at_connect.tcp.orientation", [0.0, 0.0, 0.0, 0.0],
     "parameter at_connect.tcp.orientation has norm 0; allowed: a unit quaternion"),
    ("recording.folder", "/proc/rci_bags",
     "parameter recording.folder = '/proc/rci_bags' cannot be written"),
])
def test_bad_parameter_at_start_exits_naming_it(ros_environment, name, value, words):
    args = [sys.executable, "-m", "rci_driver.node", "--ros-args", "-p",
            f"{name}:={format_param(value)}", "-p", "robot_address:=127.0.0.1"]
    out = subprocess.run(args, env=ros_environment, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stdout + out.stderr
    assert words in out.stdout + out.stderr
