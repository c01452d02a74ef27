"""The ROS 2 node against the simulator, both as processes, through real rclpy clients:
topics (content and approximate rate), every service with good and bad input, parameters.

One simulator + node pair is shared by the module (start-up is the slow part).
"""

from __future__ import annotations

import math
import os
import resource
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import poll_until, process_ended
from node_harness import format_param, rig_fixture, start_rig, stop_rig

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped, WrenchStamped  # noqa: E402
from node_calls import set_params_ok, status  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from rci_driver.spec import load_spec  # noqa: E402
from rci_msgs import msg as M  # noqa: E402
from rci_msgs import srv as S  # noqa: E402

SPEC = load_spec("xMatePro7")
RATES = {"joint_states_rate": 250.0, "robot_state_rate": 100.0, "wrench_rate": 50.0,
         "tcp_pose_rate": 20.0, "io_rate": 10.0, "diagnostics_rate": 4.0}
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     reliability=ReliabilityPolicy.RELIABLE)


rig = rig_fixture(params={"realtime.priority": 0, **RATES}, plugins=False)


def link_counts(diag) -> dict[str, int] | None:
    """The publisher's counters in the link's diagnostics status (states read by the
    publisher, published <topic>, skipped <topic>); None when the message has none."""
    for s in diag.status:
        if s.name == "rci_driver: link":
            values = {kv.key: kv.value for kv in s.values}
            return {k: int(v) for k, v in values.items() if k == "states read by the publisher"
                    or k.startswith(("published ", "skipped "))}
    return None


def next_link_counts(diag, after: int = 0) -> dict[str, int]:
    """link_counts of the first diagnostics message (received after the mark `after`) that has
    them."""
    return link_counts(diag.wait(lambda d: link_counts(d) is not None, timeout=10.0,
                                 after=after))


def due_between(before: dict, after: dict, topic: str) -> tuple[int, int]:
    """(due states of `topic`: published or, behind, skipped; states the publisher read)
    between two link_counts."""
    due = sum(after[f"{k} {topic}"] - before[f"{k} {topic}"] for k in ("published", "skipped"))
    read = "states read by the publisher"
    return due, after[read] - before[read]


def pose(xyz=(0.0, 0.0, 0.0), quat=(0.0, 0.0, 0.0, 1.0)):
    from geometry_msgs.msg import Pose

    p = Pose()
    p.position.x, p.position.y, p.position.z = xyz
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = quat
    return p


# ---------------------------------------------------------------------------------------------
# topics


def test_state_topics_content_and_rate(rig):
    topics = {
        "joint_states": rig.record(JointState, "/joint_states"),
        "robot_state": rig.record(M.RobotState, "/robot_state"),
        "wrench": rig.record(WrenchStamped, "/wrench", qos=200),  # 2 s of 50 Hz: none dropped
        "wrench_fc": rig.record(WrenchStamped, "/wrench_fc", qos=200),
        "tcp_pose": rig.record(PoseStamped, "/tcp_pose"),
    }
    diag = rig.record(DiagnosticArray, "/diagnostics")
    for r in topics.values():
        r.wait(timeout=10.0)
    before = next_link_counts(diag)
    for r in topics.values():
        r.clear()
    time.sleep(2.0)  # the measuring window of the rates
    st = status(rig)
    counts = {k: len(r.messages) for k, r in topics.items()}
    after = next_link_counts(diag, after=len(diag.messages))
    for name, rate in (("joint_states", 250), ("robot_state", 100), ("wrench", 50),
                       ("tcp_pose", 20)):
        # every due state (each 1000 / rate-th) published or, behind, counted as skipped:
        # exact in states whatever the host does to the window's wall time
        due, states = due_between(before, after, name)
        assert abs(due - states * rate / 1000) <= 2 + 0.02 * due, (name, due, states)
        # in wall time: never over the rate; at least a share of it (a fresh-clone CI with
        # 848 s of host steal received 38 % of 250 Hz): it kept publishing
        assert 0.2 * rate * 2 <= counts[name] <= 1.2 * rate * 2, (name, counts)
    # wrench_fc goes out with each wrench (the same states): the same stamps wherever both were
    # received. Not their counts at one instant: this process's executor hands each topic's
    # backlog over in its own time at the window's ends (a fresh-clone CI under host steal
    # counted 102 and 109)
    assert 0.2 * 50 * 2 <= counts["wrench_fc"] <= 1.2 * 50 * 2, counts
    both = [{(m.header.stamp.sec, m.header.stamp.nanosec) for m in topics[k].messages}
            for k in ("wrench", "wrench_fc")]
    lo, hi = max(min(b) for b in both), min(max(b) for b in both)
    inside = [{s for s in b if lo <= s <= hi} for b in both]
    assert inside[0] == inside[1] and len(inside[0]) >= 0.2 * 50 * 2 - 4, (len(inside[0]),
                                                                          counts)

    js = topics["joint_states"].messages[-1]
    assert list(js.name) == [f"joint{i}" for i in range(1, 8)]
    assert len(js.position) == len(js.velocity) == len(js.effort) == 7
    np.testing.assert_allclose(js.position, st["q"], atol=1e-4)  # the arm stands still
    np.testing.assert_allclose(js.effort, st["tau_m"], atol=0.5)
    assert js.header.frame_id == "base_link"
    stamp = js.header.stamp.sec + js.header.stamp.nanosec * 1e-9
    assert abs(stamp - time.time()) < 1.0

    rs = topics["robot_state"].messages[-1]
    assert rs.model == "xMatePro7" and rs.connected
    assert len(rs.q) == 7 and len(rs.tau_m) == 7 and len(rs.theta_m) == 7
    np.testing.assert_allclose(rs.q, st["q"], atol=1e-4)
    np.testing.assert_allclose(np.reshape(rs.tool_to_base_pos_m, (4, 4)),
                               np.reshape(st["tcp_pose"], (4, 4)), atol=1e-4)
    assert rs.robot_mode == M.RobotState.ROBOT_MODE_IDLE
    assert not any(rs.errors) and list(rs.error_names) == []
    assert rs.motor_power == st["motor_on"]
    ids = [m.message_id for m in topics["robot_state"].messages]
    steps = np.diff(ids)
    assert steps.min() >= 1 and np.median(steps) == 10, steps  # every 10th state at 100 Hz

    tp = topics["tcp_pose"].messages[-1]
    T = np.reshape(st["tcp_pose"], (4, 4))
    assert tp.header.frame_id == "base_link"
    np.testing.assert_allclose([tp.pose.position.x, tp.pose.position.y, tp.pose.position.z],
                               T[:3, 3], atol=1e-4)
    assert topics["wrench"].messages[-1].header.frame_id == "base_link"
    assert topics["wrench_fc"].messages[-1].header.frame_id == "fc_frame"


def test_wrench_follows_external_force(rig):
    rec = rig.record(WrenchStamped, "/wrench")
    rig.sim.control.set_external_force([0.0, 0.0, -8.0, 0.0, 0.0, 0.0])
    try:
        m = rec.wait(lambda m: abs(m.wrench.force.z + 8.0) < 1.0, timeout=5.0)
        assert abs(m.wrench.force.x) < 1.0
    finally:
        rig.sim.control.clear_external_force()
    rec.wait(lambda m: abs(m.wrench.force.z) < 0.5, timeout=5.0)


def test_latched_mode_and_safety_stop_reach_a_late_subscriber(rig):
    mode = rig.record(String, "/robot_mode", LATCHED)
    stop = rig.record(String, "/safety_stop", LATCHED)
    assert mode.wait(timeout=5.0).data == "IDLE"
    assert stop.wait(timeout=5.0).data == "NONE"
    rig.sim.control.estop("ESTOP")
    try:
        stop.wait(lambda m: m.data == "ESTOP", timeout=5.0)
        r = rig.call(Trigger, "error_recovery")
        assert not r.success and "ESTOP" in r.message
    finally:
        rig.sim.control.release_estop()
    stop.wait(lambda m: m.data == "NONE", timeout=5.0)


def test_io_inputs_polled_and_outputs_as_set(rig):
    io = rig.record(M.IOState, "/io")
    first = io.wait(timeout=5.0)
    assert list(first.input_names) == ["DI0_0", "DI0_1", "DI0_2", "DI0_3", "DI1_0", "DI1_1"]
    assert list(first.output_names)[0] == "DO0_0"
    rig.sim.control.set_di(2, 1)
    try:
        io.wait(lambda m: m.digital_inputs[2] and not m.digital_inputs[1], timeout=3.0)
        r = rig.call(S.GetDigitalInput, "get_digital_input", signal=2)
        assert r.success and r.level
    finally:
        rig.sim.control.set_di(2, 0)
    r = rig.call(S.SetDigitalOutput, "set_digital_output", signal=S.SetDigitalOutput.Request.DO1_0,
                 state=True)
    assert r.success, r.message
    assert rig.sim.control.get_do()["DO1_0"] == 1
    io.wait(lambda m: m.digital_outputs[4], timeout=3.0)
    rig.call(S.SetDigitalOutput, "set_digital_output", signal=4, state=False)
    assert rig.sim.control.get_do()["DO1_0"] == 0


def test_diagnostics_link_statistics_controller_state(rig):
    diag = rig.record(DiagnosticArray, "/diagnostics")
    link = rig.record(M.LinkStatistics, "/link_statistics")
    cs = rig.record(M.ControllerState, "/controller_state")
    d = diag.wait(lambda m: len(m.status) >= 4, timeout=5.0)
    names = {s.name: s for s in d.status}
    assert {"rci_driver: link", "rci_driver: robot", "rci_driver: realtime",
            "rci_driver: controller"} <= set(names)
    assert names["rci_driver: link"].level == b"\x00"
    robot = {kv.key: kv.value for kv in names["rci_driver: robot"].values}
    assert robot["robot mode"] == "IDLE" and robot["error bits"] == "none"
    rt = {kv.key: kv.value for kv in names["rci_driver: realtime"].values}
    assert "fifo" in rt and "kernel_realtime" in rt
    # the loop's RealtimeStatus as its summary() says it (the test node: realtime.priority 0)
    assert names["rci_driver: realtime"].message.startswith("normal scheduling, kernel ")
    link_values = {kv.key: kv.value for kv in names["rci_driver: link"].values}
    assert link_values["publisher scheduling"] == "normal"  # as the loop, at priority 0
    ls = link.wait(timeout=5.0)
    assert ls.realtime_scheduling is False  # the test node runs with realtime.priority 0
    assert 0.0 <= ls.success_rate <= 1.0
    c = cs.wait(timeout=5.0)
    assert c.status == "stopped" and c.name == ""


def test_publish_rate_changes_at_run_time(rig):
    res = rig.set_params(tcp_pose_rate=5.0)
    assert res[0].successful
    try:
        rec = rig.record(PoseStamped, "/tcp_pose")
        diag = rig.record(DiagnosticArray, "/diagnostics")
        rec.wait(timeout=3.0)
        before = next_link_counts(diag, after=len(diag.messages))
        rec.clear()
        time.sleep(1.2)  # the measuring window of the rate
        after = next_link_counts(diag, after=len(diag.messages))
        due, states = due_between(before, after, "tcp_pose")
        assert abs(due - states / 200) <= 1.5, (due, states)  # 5 Hz: every 200th state
        assert 1 <= len(rec.messages) <= 8  # in wall time: never over 5 Hz (a host stall: fewer)
        bad = rig.set_params(tcp_pose_rate=5000.0)
        assert not bad[0].successful and "tcp_pose_rate" in bad[0].reason
        fixed = rig.set_params(robot_model="xMate3")
        assert not fixed[0].successful and "restart" in fixed[0].reason
    finally:
        set_params_ok(rig, tcp_pose_rate=RATES["tcp_pose_rate"])


# ---------------------------------------------------------------------------------------------
# services: good input


def test_setter_services_reach_the_controller(rig):
    n = SPEC.n
    ok = [
        ("set_collision_behavior", S.SetCollisionBehavior, dict(thresholds=[15.0] * n),
         lambda s: np.allclose(s["settings"]["collision_thresholds"], 15.0)),
        ("set_joint_impedance", S.SetJointImpedance, dict(stiffness=[200.0] * n),
         lambda s: np.allclose(s["settings"]["joint_impedance"], 200.0)),
        ("set_cartesian_impedance", S.SetCartesianImpedance,
         dict(stiffness=[2000.0, 2000.0, 2000.0, 100.0, 100.0, 100.0]),
         lambda s: np.allclose(s["settings"]["cartesian_impedance"][:3], 2000.0)),
        ("set_tcp", S.SetTcp, dict(flange_to_tcp=pose((0.0, 0.0, 0.1))),
         lambda s: abs(np.reshape(s["settings"]["tcp"], (4, 4))[2, 3] - 0.1) < 1e-9),
        ("set_load", S.SetLoad, dict(mass=1.5, center=[0.0, 0.0, 0.05],
                                     inertia=[0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.01]),
         lambda s: abs(s["settings"]["load"]["mass"] - 1.5) < 1e-9),
        ("set_filters", S.SetFilters, dict(joint_position_hz=500.0, cartesian_position_hz=400.0,
                                           torque_hz=300.0),
         lambda s: s["settings"]["filters_hz"]["joint_position"] == 500.0),
        ("set_torque_filter_cutoff", S.SetTorqueFilterCutoff, dict(frequency=200.0),
         lambda s: s["settings"]["filters_hz"]["torque_sensor"] == 200.0),
        ("set_desired_wrench", S.SetDesiredWrench, dict(wrench=[0.0, 0.0, 5.0, 0.0, 0.0, 0.0]),
         lambda s: s["settings"]["desired_wrench"][2] == 5.0),
        ("set_force_control_frame", S.SetForceControlFrame,
         dict(frame=pose((0.0, 0.0, 0.05)), type=S.SetForceControlFrame.Request.TOOL),
         lambda s: s["settings"]["fc_type"] == "TOOL"),
        ("set_cartesian_limit", S.SetCartesianLimit,
         dict(size=[2.0, 2.0, 2.0], center=pose((0.0, 0.0, 0.5)), active=True),
         lambda s: s["settings"]["cartesian_limit"]["active"]),
        ("set_joint_limit", S.SetJointLimit,
         dict(upper=list(SPEC.q_max - 0.1), lower=list(SPEC.q_min + 0.1), auto_limit=True),
         lambda s: np.allclose(s["settings"]["joint_limits"]["upper"], SPEC.q_max - 0.1)),
        ("enable_virtual_guide", S.EnableVirtualGuide, dict(enable=True, stiffness=[0.0] * 6),
         lambda s: s["settings"]["virtual_guide"]),
    ]
    for name, srv, fields, check in ok:
        r = rig.call(srv, name, **fields)
        assert r.success, (name, r.message)
        assert check(status(rig)), name
    rig.call(S.SetCartesianLimit, "set_cartesian_limit", size=[2.0, 2.0, 2.0],
             center=pose((0.0, 0.0, 0.5)), active=False)
    rig.call(S.SetTcp, "set_tcp", flange_to_tcp=pose())
    rig.call(S.EnableVirtualGuide, "enable_virtual_guide", enable=False)


def test_query_services(rig):
    r = rig.call(S.GetMotorState, "get_motor_state")
    assert r.success and r.on == status(rig)["motor_on"]
    r = rig.call(S.GetSafetyStopState, "get_safety_stop_state")
    assert r.success and r.state == S.GetSafetyStopState.Response.NONE and r.name == "NONE"
    r = rig.call(S.LoadRobotModel, "load_robot_model")
    assert r.success and len(r.dh_param) == 28 and len(r.dynamic_params_without_friction) == 45
    np.testing.assert_allclose(r.dh_param[7:14], SPEC.dh_d)
    r = rig.call(S.ListControllers, "list_controllers")
    names = {c.name for c in r.controllers}
    assert {"joint_position", "joint_impedance", "cartesian_pose", "cartesian_impedance",
            "joint_torque", "hand_guiding", "move_joints", "move_cartesian"} <= names
    jp = next(c for c in r.controllers if c.name == "joint_position")
    assert "controllers.joint_position.speed_factor" in jp.parameter_names
    assert r.active == "" and not any(c.active for c in r.controllers)


def test_motor_power_and_drag(rig):
    r = rig.call(S.SetMotorPower, "set_motor_power", on=True)
    assert r.success, r.message
    assert status(rig)["motor_on"]
    r = rig.call(S.StartDrag, "start_drag", space=S.StartDrag.Request.CARTESIAN,
                 type=S.StartDrag.Request.FREE)
    assert r.success, r.message
    assert status(rig)["dragging"]
    r = rig.call(S.SetTcp, "set_tcp", flange_to_tcp=pose())
    assert not r.success and "not while hand_guiding runs" in r.message
    r = rig.call(Trigger, "stop_drag")
    assert r.success, r.message
    assert not status(rig)["dragging"]
    r = rig.call(S.SetMotorPower, "set_motor_power", on=False)
    assert r.success and not status(rig)["motor_on"]


# ---------------------------------------------------------------------------------------------
# services: bad input — refused with the field named, nothing sent


def _quiet_tcp(rig):
    """Stop the node's TCP polling, so that the simulator's request counter only moves for what
    a service sends."""
    assert rig.set_params(io_rate=0.0)[0].successful
    time.sleep(0.3)  # a poll already under way ends (nothing tells when; the period is 0.1 s)


BAD = [
    ("set_collision_behavior", S.SetCollisionBehavior, dict(thresholds=[10.0, 10.0, 10.0]),
     "thresholds has 3 values"),
    ("set_collision_behavior", S.SetCollisionBehavior, dict(thresholds=[math.nan] + [1.0] * 6),
     "thresholds[0] = nan is not finite"),
    ("set_collision_behavior", S.SetCollisionBehavior, dict(thresholds=[500.0] + [1.0] * 6),
     "thresholds[0] = 500.0 is out of range"),
    ("set_joint_impedance", S.SetJointImpedance, dict(stiffness=[1.0] * 6 + [1e6]),
     "stiffness[6]"),
    ("set_cartesian_impedance", S.SetCartesianImpedance,
     dict(stiffness=[1.0, 1.0, 1.0, 1.0, 1.0, math.inf]), "stiffness[5]"),
    ("set_tcp", S.SetTcp, dict(flange_to_tcp=pose(quat=(0.0, 0.0, 0.0, 0.0))),
     "flange_to_tcp.orientation"),
    ("set_tcp", S.SetTcp, dict(flange_to_tcp=pose((math.nan, 0.0, 0.0))),
     "flange_to_tcp.position[0]"),
    ("set_load", S.SetLoad, dict(mass=100.0, center=[0.0] * 3, inertia=[0.0] * 9), "mass"),
    ("set_load", S.SetLoad, dict(mass=1.0, center=[0.0] * 3,
                                 inertia=[1.0, 0.5, 0, 0, 1.0, 0, 0, 0, 1.0]), "inertia"),
    ("set_filters", S.SetFilters, dict(joint_position_hz=5000.0, cartesian_position_hz=100.0,
                                       torque_hz=100.0), "joint_position_hz"),
    ("set_torque_filter_cutoff", S.SetTorqueFilterCutoff, dict(frequency=-1.0), "frequency"),
    ("set_desired_wrench", S.SetDesiredWrench, dict(wrench=[1000.0, 0, 0, 0, 0, 0]),
     "wrench[0]"),
    ("set_force_control_frame", S.SetForceControlFrame, dict(frame=pose(), type=7), "type"),
    ("set_cartesian_limit", S.SetCartesianLimit,
     dict(size=[0.0, 1.0, 1.0], center=pose(), active=True), "size[0]"),
    ("set_joint_limit", S.SetJointLimit,
     dict(upper=[0.0] * 7, lower=[0.1] * 7, auto_limit=True), "lower[0]"),
    ("set_joint_limit", S.SetJointLimit,
     dict(upper=[10.0] * 7, lower=[-1.0] * 7, auto_limit=True), "upper[0]"),
    ("set_digital_output", S.SetDigitalOutput, dict(signal=9, state=True), "signal"),
    ("get_digital_input", S.GetDigitalInput, dict(signal=6), "signal"),
    ("start_drag", S.StartDrag, dict(space=5, type=0), "space"),
    ("start_drag", S.StartDrag, dict(space=0, type=9), "type"),
    ("enable_virtual_guide", S.EnableVirtualGuide,
     dict(enable=True, stiffness=[math.nan] + [0.0] * 5), "stiffness[0]"),
    ("switch_controller", S.SwitchController, dict(name="no_such_controller"), "name"),
]


def test_bad_requests_are_refused_before_sending(rig):
    _quiet_tcp(rig)
    try:
        before = status(rig)
        for name, srv, fields, words in BAD:
            r = rig.call(srv, name, **fields)
            assert not r.success, (name, fields)
            assert words in r.message, (name, r.message)
        after = status(rig)
        assert after["counters"]["tcp_requests"] == before["counters"]["tcp_requests"]
        assert after["settings"] == before["settings"]
        assert after["last_rejection"] == before["last_rejection"]
    finally:
        set_params_ok(rig, io_rate=RATES["io_rate"])


def test_refusals_by_robot_state(rig):
    """Motors off / a motion running: refused by the node (only read-only queries are sent)."""
    assert not status(rig)["motor_on"]
    for srv, name, fields in ((S.SwitchController, "switch_controller",
                               dict(name="joint_position")),
                              (S.StartDrag, "start_drag", dict(space=1, type=2))):
        r = rig.call(srv, name, **fields)
        assert not r.success and "motors are off" in r.message, r.message
    assert not status(rig)["moving"] and not status(rig)["dragging"]


def test_reboot_and_reconnect(rig):
    r = rig.call(Trigger, "reboot_robot")
    assert r.success, r.message
    # the node reconnects TCP once the controller listens again
    replies = []
    poll_until(lambda: replies.append(rig.call(S.GetMotorState, "get_motor_state")) or
               replies[-1].success, 15.0, "get_motor_state to succeed after the reboot",
               interval=0.5, detail=lambda: replies[-1].message)
    js = rig.record(JointState, "/joint_states")
    js.wait(timeout=5.0)


# ---------------------------------------------------------------------------------------------
# parameters checked at start


@pytest.mark.parametrize("name,value,words", [
    ("joint_states_rate", 5000.0, "joint_states_rate = 5000.0 is out of range"),
    ("at_connect.collision.thresholds", [1.0, 2.0], "at_connect.collision.thresholds has 2"),
    ("controllers.joint_position.speed_factor", 3.0, "controllers.joint_position.speed_factor"),
    ("recording.compression", "gzip", "recording.compression = 'gzip' is not one of the choices; "
                                      "allowed: zstd, lz4, none"),
    ("realtime.publisher_priority", 80, "realtime.publisher_priority is 80; allowed: below "
                                        "realtime.priority (80), or 0 (normal)"),
])
def test_bad_parameter_stops_the_node_naming_it(rig, name, value, words):
    args = [sys.executable, "-m", "rci_driver.node", "--ros-args", "-p",
            f"{name}:={format_param(value)}", "-p", "robot_address:=127.0.0.1"]
    out = subprocess.run(args, env=rig.env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stdout + out.stderr
    assert words in out.stdout + out.stderr


def _fifo_threads(pid: int) -> list[int]:
    """The real-time priority of each SCHED_FIFO thread of process `pid` (/proc stat fields 40
    and 41: rt_priority, policy)."""
    out = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue  # the thread ended meanwhile
        if int(fields[38]) == os.SCHED_FIFO:
            out.append(int(fields[37]))
    return out


def test_the_state_publisher_runs_at_its_real_time_priority():
    """One thread of the node's process, the state publisher, at realtime.publisher_priority
    when the OS grants it (else the diagnostics say why not); the loop is in its own process."""
    rig = start_rig("xMatePro7", plugins=False, params={
        "realtime.priority": 70, "realtime.publisher_priority": 3, "diagnostics_rate": 5.0})
    try:
        diag = rig.record(DiagnosticArray, "/diagnostics")
        this_node = f"xMatePro7@{rig.sim.address}"  # (the module's rig publishes there too)

        def scheduling_of(m) -> str | None:
            for s in m.status:
                if s.name == "rci_driver: link" and s.hardware_id == this_node:
                    return {kv.key: kv.value for kv in s.values}["publisher scheduling"]
            return None

        said = scheduling_of(diag.wait(lambda m: scheduling_of(m) not in (None, "not started"),
                                       timeout=10.0))
        limit = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
        if os.geteuid() == 0 or limit == resource.RLIM_INFINITY or limit >= 3:
            assert said == "SCHED_FIFO 3"
            assert _fifo_threads(rig.proc.pid) == [3], rig.output()[-2000:]
        else:
            assert said.startswith("normal (SCHED_FIFO 3 refused: ")
            assert _fifo_threads(rig.proc.pid) == []
    finally:
        stop_rig(rig)


def _pollers_of(pid: int) -> list[int]:
    """The idle pollers (rci_driver/realtime/idle_poll.py) among the children of process `pid`."""
    out = []
    for entry in os.listdir("/proc"):
        try:
            with open(f"/proc/{entry}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                args = f.read().split(b"\0")
        except (OSError, ValueError):
            continue  # not a process, or it ended meanwhile
        if ppid == pid and any(a.endswith(b"idle_poll.py") for a in args):
            out.append(int(entry))
    return out


def test_realtime_idle_poll_polls_every_cpu_while_the_node_runs():
    """realtime.idle_poll: one SCHED_IDLE poller per CPU the node may run on, from its start to
    its end, and the node's log says so."""
    rig = start_rig("xMatePro7", plugins=False, params={
        "realtime.priority": 0, "realtime.idle_poll": True})
    try:
        cpus = os.sched_getaffinity(rig.proc.pid)

        def polling() -> list[int] | None:
            """The pollers, once each has set its policy and CPU (itself, after it started)."""
            found = _pollers_of(rig.proc.pid)
            try:
                ready = all(os.sched_getscheduler(p) == os.SCHED_IDLE
                            and len(os.sched_getaffinity(p)) == 1 for p in found)
            except ProcessLookupError:
                return None
            return found if ready and len(found) == len(cpus) else None

        pollers = poll_until(polling, 10.0, f"{len(cpus)} pollers at SCHED_IDLE",
                             detail=lambda: rig.output()[-2000:])
        assert {c for p in pollers for c in os.sched_getaffinity(p)} == cpus
        said = f"idle time polled on CPUs {sorted(cpus)} (realtime.idle_poll)"
        # the node logs it once its real-time child is up, after it started the pollers
        poll_until(lambda: said in rig.output(), 20.0, "the node's log line on the pollers",
                   detail=lambda: rig.output()[-2000:])
    finally:
        stop_rig(rig)
    poll_until(lambda: all(process_ended(p) for p in pollers), 10.0, f"pollers {pollers} ended")


def test_at_connect_settings_are_applied():
    rig = start_rig("xMatePro7", plugins=False, loss_threshold=200, params={
        "realtime.priority": 70, "at_connect.collision.apply": True,
        "at_connect.collision.thresholds": [15.0] * 7, "at_connect.tcp.apply": True,
        "at_connect.tcp.position": [0.0, 0.0, 0.2], "at_connect.filters.apply": True,
        "at_connect.filters.joint_position_hz": 300.0, "joint_prefix": "arm_",
        "motor_power_at_start": True, "controller": "joint_position"}, namespace="/second")
    try:
        # the node connects (and configures the controller) from its IO thread, after start
        poll_until(lambda: rig.sim.control.status()["settings"]["filters_hz"]["joint_position"]
                   == 300.0, 10.0, "the at_connect filter setting applied", interval=0.05)
        s = rig.sim.control.status()["settings"]
        assert np.allclose(s["collision_thresholds"], 15.0)
        assert abs(np.reshape(s["tcp"], (4, 4))[2, 3] - 0.2) < 1e-9
        assert s["filters_hz"]["joint_position"] == 300.0
        rec = rig.record(JointState, "joint_states")
        m = rec.wait(timeout=10.0)
        assert m.name[0] == "arm_joint1"
        cs = rig.record(M.ControllerState, "controller_state")  # the initial controller runs
        try:
            cs.wait(lambda c: (c.name, c.status) == ("joint_position", "running"), timeout=30.0)
        except TimeoutError as e:
            seen = [(c.name, c.status, c.message) for c in cs.messages]
            raise AssertionError(f"{e}: {seen}\n{rig.output()[-3000:]}") from None
        st = rig.sim.control.status()
        assert st["motor_on"] and st["moving"], rig.output()
        r = rig.call(S.SetMotorPower, "set_motor_power", on=False)
        assert r.success and "stopped joint_position" in r.message, r.message
        st = rig.sim.control.status()
        assert not st["motor_on"] and not st["moving"] and not st["errors"]
    finally:
        stop_rig(rig)
