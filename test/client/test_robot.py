"""Robot API against the real simulated controller (a subprocess) over loopback.

Each command's effect is read back through the RobotState or the simulator's control interface
(SimControl.status()); argument errors must never reach the controller (its TCP request counter
stays put); controller-side refusals surface as CommandRejected with the status in words.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from helpers import connect_robot, loopback_address, poll_until, sim_fixture

from rci_driver import protocol as wire
from rci_driver.client.robot import Robot
from rci_driver.errors import (
    ArgumentError,
    CommandRejected,
    CommandTimeout,
    NotConnected,
)
from rci_driver.sim import SimProcess
from rci_driver.spec import MODELS, load_spec

W = wire
SIM_ARGS = ("--rt-priority", "0")  # tests share 2 cores; no SCHED_FIFO needed for correctness


def rot_z(a: float, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = t
    return T


def requests(sim: SimProcess) -> int:
    return sim.control.status()["counters"]["tcp_requests"]


def other_loopback(*taken: str) -> str:
    while True:
        a = loopback_address()
        if a not in taken:
            return a


def wait_state(robot: Robot, pred, timeout: float = 2.0) -> W.RobotState:
    """The first state that satisfies pred (the controller applies things cycle by cycle)."""
    seen: list[W.RobotState] = []

    def holds() -> bool:
        seen[:] = [robot.read_state()]
        return pred(seen[0])

    poll_until(holds, timeout, f"a state with {pred}", interval=0.005,
               detail=lambda: f"last: mode {W.RobotMode(seen[0].robot_mode).name}, "
                              f"errors {seen[0].error_names}")
    return seen[0]


def reset(sim: SimProcess) -> None:
    """Leave the shared simulator as a fresh one for the next test: its control interface's
    reset (no motion, drag, errors, faults, external force or e-stop; motors off; default
    collision thresholds, tool frame and other settings; counters zero), which raises if it
    fails, where stopping each thing through the Robot API had to ignore every refusal of a
    thing that was not running."""
    sim.control.reset(motors_on=False)
    s = sim.control.status()
    assert not s["errors"] and not s["motor_on"] and not s["moving"], s


sim = sim_fixture(extra_args=SIM_ARGS)


@pytest.fixture
def robot(sim):
    r = connect_robot(sim)
    yield r
    r.close()
    reset(sim)


# ---------------------------------------------------------------------------------------------
# Connection and state


def test_state_is_fresh_and_matches_the_controller(robot, sim):
    a = robot.read_state()
    time.sleep(0.02)  # the scenario: about 20 states queue in the socket meanwhile
    b = robot.read_state()
    assert b.message_id >= a.message_id + 5  # the queued states were skipped, not returned
    assert b.q.shape == (7,) and b.toolTobase_pos_m.shape == (4, 4)
    assert W.RobotMode(b.robot_mode) == W.RobotMode.IDLE
    np.testing.assert_allclose(b.q, sim.control.status()["q"], atol=1e-6)
    b.record["q"][0] = 99.0  # a copy: scribbling on it does not change the next state
    assert robot.read_state().q[0] != 99.0
    assert robot.model_name == "xMatePro7" and robot.spec.n == 7
    stats = robot.udp_stats
    assert stats.received >= 2 and stats.rejected_sources == 0 and stats.malformed == 0


def test_nothing_listening_names_the_address():
    host = other_loopback()
    s = socket.socket()
    s.bind((host, 0))
    port = s.getsockname()[1]
    s.close()
    with pytest.raises(NotConnected) as e:
        Robot(host, port, host, 0, tcp_timeout=0.5)
    assert f"{host}:{port}" in str(e.value) and "HMI" in str(e.value)


def test_no_state_stream_names_what_is_missing(sim):
    # states go to sim.client_port; listening on another port gets none
    with pytest.raises(NotConnected) as e:
        connect_robot(sim, local_port=0, state_timeout=0.2)
    msg = str(e.value)
    assert "no RobotState" in msg and sim.address in msg and "HMI" in msg
    assert sim.control.status()["counters"]["tcp_connections"] >= 1


def test_paused_stream_raises_then_recovers(robot, sim):
    robot.state_timeout = 0.2
    sim.control.pause_stream(0.5)
    poll_until(lambda: sim.control.status()["counters"]["states_paused"], 2.0,
               "the simulator to skip a state (every state before the pause is sent)")
    robot.udp.drain()
    with pytest.raises(NotConnected, match="no RobotState"):
        robot.read_state()
    robot.state_timeout = 2.0  # the read waits out the rest of the pause
    assert robot.read_state().message_id > 0


def test_unknown_model_is_an_argument_error():
    with pytest.raises(ArgumentError, match="xMatePro9"):
        Robot("127.0.0.1", 1, model="xMatePro9")


def test_context_manager_closes(sim):
    with connect_robot(sim) as r:
        r.read_state()
    assert not r.tcp.connected
    with pytest.raises(NotConnected):
        r.read_state()
    with pytest.raises(NotConnected):
        r.get_motor_state()


def test_dropped_tcp_is_not_connected(robot, sim):
    assert sim.control.drop_tcp()
    with pytest.raises(NotConnected, match=sim.address):
        robot.get_motor_state()
    assert not robot.tcp.connected


def test_import_is_lazy():
    code = ("import sys, rci_driver; assert 'numpy' not in sys.modules, 'eager'; "
            "from rci_driver import Robot; assert Robot.__name__ == 'Robot'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


# ---------------------------------------------------------------------------------------------
# UDP source filtering


def test_spoofed_states_are_dropped_and_counted(robot, sim):
    spoof_host = other_loopback(sim.address, sim.client_address)
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoof.bind((spoof_host, 0))
    fake = W.new_state()
    fake["message_id"] = 2**60
    fake["q"][:] = 1.0
    fake["robot_mode"] = W.RobotMode.MOVE
    try:
        for _ in range(30):
            spoof.sendto(W.encode(fake), robot.udp.local)
            s = robot.read_state()
            assert s.message_id < 2**59 and not np.allclose(s.q, 1.0)
        stats = robot.udp_stats
        assert stats.rejected_sources >= 30
        assert stats.last_rejected_source == spoof.getsockname()
    finally:
        spoof.close()


def test_malformed_datagrams_from_the_controller_address_are_counted(robot, sim):
    bad_mode = bytearray(W.encode(W.new_state()))
    bad_mode[-2] = 9  # controller_mode out of range
    for data in (b"\x00" * 100, bytes(W.STATE_SIZE + 10), bytes(bad_mode)):
        sim.control.send_raw(data)  # from the controller's address and port: passes the check
    poll_until(lambda: robot.read_state() and robot.udp_stats.malformed >= 3, 1.0,
               "the three datagrams read and counted malformed")
    s = robot.read_state()
    assert W.ControllerMode(s.controller_mode)  # a valid state came through
    assert robot.udp_stats.malformed == 3
    assert "controller_mode" in robot.udp_stats.last_malformed


# ---------------------------------------------------------------------------------------------
# Power, motion, errors


def test_motor_power(robot, sim):
    robot.set_motor_power(True)
    assert robot.get_motor_state() is True and sim.control.status()["motor_on"]
    robot.set_motor_power(0)
    assert robot.get_motor_state() is False and not sim.control.status()["motor_on"]


def test_start_move_with_motors_off_is_rejected_in_words(robot):
    with pytest.raises(CommandRejected) as e:
        robot.start_move(W.ControllerMode.JOINT_POSITION, W.StartMotionMode.JOINT_POSITION)
    assert str(e.value) == "StartMove rejected: command not possible (status 3)"
    assert e.value.status == 3 and e.value.command == W.Command.START_MOVE


@pytest.mark.parametrize("ctrl, motion", [
    (W.ControllerMode.JOINT_POSITION, W.StartMotionMode.JOINT_POSITION),
    (W.ControllerMode.CARTESIAN_POSITION, W.StartMotionMode.CARTESIAN_POSITION),
    (2, 1),  # joint impedance, given as plain ints
    (W.ControllerMode.TORQUE, W.StartMotionMode.IDLE),
])
def test_start_move_waits_for_the_modes_and_stop_move_ends(robot, sim, ctrl, motion):
    robot.set_motor_power(True)
    state = robot.start_move(ctrl, motion)
    assert state.controller_mode == int(ctrl)
    assert state.motion_generator_mode == W.START_TO_STATE_MOTION[W.StartMotionMode(motion)]
    assert sim.control.status()["moving"]
    robot.stop_move()
    assert not sim.control.status()["moving"]
    s = wait_state(robot, lambda s: s.controller_mode == W.ControllerMode.OTHER)
    assert W.RobotMode(s.robot_mode) == W.RobotMode.IDLE


def test_start_move_times_out_when_the_modes_never_show(robot, sim):
    """States keep coming (from the controller's address) but never in the requested modes."""
    robot.set_motor_power(True)
    sim.control.pause_stream(1.5)
    idle = W.new_state()
    idle["controller_mode"] = W.ControllerMode.OTHER
    idle["robot_mode"] = W.RobotMode.IDLE
    stop = threading.Event()

    def stream():  # from the controller's address and port (the only source accepted)
        while not stop.wait(0.002):
            sim.control.send_raw(W.encode(idle))

    t = threading.Thread(target=stream)
    t.start()
    try:
        with pytest.raises(CommandTimeout, match=r"StartMove\(JOINT_POSITION, JOINT_POSITION\) was "
                           r"accepted, but within 0.3 s .* last state: controller OTHER"):
            robot.start_move(0, 1, timeout=0.3)
    finally:
        stop.set()
        t.join()
    robot.stop_move()
    robot.udp.drain()
    # no state at all (the stream is still paused): a different error, naming what is missing
    with pytest.raises(NotConnected, match="no RobotState .* came after StartMove"):
        robot.start_move(0, 1, timeout=0.2)


def test_start_move_combination_refused_by_the_controller(robot):
    robot.set_motor_power(True)
    with pytest.raises(CommandRejected, match=r"StartMove rejected: invalid argument \(status 5\)"):
        robot.start_move(W.ControllerMode.JOINT_POSITION, W.StartMotionMode.CARTESIAN_POSITION)


def test_collision_sets_bit_15_and_recovery_clears_it(robot, sim):
    robot.set_collision_behavior([1.0] * 7)
    robot.set_motor_power(True)
    sim.control.set_external_force([0, 0, -80, 0, 0, 0])
    s = wait_state(robot, lambda s: "kCollision" in s.error_names)
    assert W.RobotMode(s.robot_mode) == W.RobotMode.REFLEX
    assert not robot.get_motor_state()  # a collision powers the drives off
    sim.control.clear_external_force()
    robot.set_collision_behavior(robot.spec.collision_max)
    robot.set_motor_power(True)
    with pytest.raises(CommandRejected, match=r"reflex aborted \(status 6\)"):
        robot.start_move(0, 1)
    robot.automatic_error_recovery()
    s = wait_state(robot, lambda s: not s.error_names)
    assert sim.control.status()["errors"] == []


def test_safety_stop_state_and_what_it_blocks(robot, sim):
    assert robot.get_safety_stop_state() is W.SafetyStopState.NONE
    robot.set_motor_power(True)
    sim.control.estop("ESTOP")
    assert robot.get_safety_stop_state() is W.SafetyStopState.ESTOP
    assert not robot.get_motor_state()
    with pytest.raises(CommandRejected,
                       match=r"^SetMotorPower rejected: command not possible \(status 1\)$"):
        robot.set_motor_power(True)
    with pytest.raises(CommandRejected, match=r"AutomaticErrorRecovery rejected: emergency "
                                              r"aborted \(status 4\)"):
        robot.automatic_error_recovery()
    sim.control.release_estop()
    sim.control.estop("GSTOP")
    assert robot.get_safety_stop_state() is W.SafetyStopState.GSTOP
    sim.control.release_estop()
    assert robot.get_safety_stop_state() is W.SafetyStopState.NONE
    robot.set_motor_power(True)
    assert robot.get_motor_state()


def test_hand_guiding(robot, sim):
    with pytest.raises(CommandRejected, match="StartDrag rejected: command not possible"):
        robot.start_drag(W.DragSpace.CARTESIAN, W.DragType.FREE)  # motors off
    robot.set_motor_power(True)
    with pytest.raises(CommandRejected, match=r"StartDrag rejected: invalid argument \(status 2\)"):
        robot.start_drag(W.DragSpace.JOINT, W.DragType.TRANSLATION)
    robot.start_drag(1, 2)
    wait_state(robot, lambda s: s.robot_mode == W.RobotMode.GUIDING)
    assert sim.control.status()["dragging"]
    robot.stop_drag()
    wait_state(robot, lambda s: s.robot_mode == W.RobotMode.IDLE)
    assert not sim.control.status()["dragging"]


def test_setters_refused_during_motion(robot):
    robot.set_motor_power(True)
    robot.start_move(W.ControllerMode.JOINT_IMPEDANCE, W.StartMotionMode.JOINT_POSITION)
    with pytest.raises(CommandRejected, match=r"SetLoad rejected: command not possible"):
        robot.set_load(1.0, [0, 0, 0.05], [0.01, 0.01, 0.01])


# ---------------------------------------------------------------------------------------------
# Setters: the controller's settings afterwards


def settings(sim) -> dict:
    return sim.control.status()["settings"]


def test_collision_and_impedance_setters(robot, sim):
    robot.set_collision_behavior([70, 71, 50, 40, 29, 28, 19])
    robot.set_joint_impedance([2900, 2800, 2700, 2600, 250, 200, 150])
    robot.set_cartesian_impedance([1000, 1100, 1200, 100, 110, 120])
    robot.set_cart_imp_desired_tau([0, 0, 10, 0, -1.5, 0])
    st = settings(sim)
    assert st["collision_thresholds"] == [70, 71, 50, 40, 29, 28, 19]
    assert st["joint_impedance"] == [2900, 2800, 2700, 2600, 250, 200, 150]
    assert st["cartesian_impedance"] == [1000, 1100, 1200, 100, 110, 120]
    assert st["desired_wrench"] == [0, 0, 10, 0, -1.5, 0]


def test_set_coor_moves_the_reported_tcp(robot, sim):
    flange = robot.read_state().toolTobase_pos_m.copy()
    T = rot_z(0.3, (0.01, -0.02, 0.15))
    robot.set_coor(T)
    np.testing.assert_allclose(settings(sim)["tcp"], T.ravel(), atol=1e-12)
    tcp = wait_state(robot, lambda s: not np.allclose(s.toolTobase_pos_m, flange))
    np.testing.assert_allclose(tcp.toolTobase_pos_m, flange @ T, atol=1e-9)


def test_set_load(robot, sim):
    robot.set_load(2.5, [0.0, 0.01, 0.08], [0.01, 0.02, 0.03])
    load = settings(sim)["load"]
    assert load["mass"] == 2.5 and load["center"] == [0.0, 0.01, 0.08]
    assert load["inertia"] == [0.01, 0, 0, 0, 0.02, 0, 0, 0, 0.03]
    full = np.array([[0.02, 0.001, 0], [0.001, 0.03, 0], [0, 0, 0.04]])
    robot.set_load(1.0, [0, 0, 0.1], full)
    assert settings(sim)["load"]["inertia"] == full.ravel().tolist()


def test_filters(robot, sim):
    robot.set_filters(100, 200.5, 1000)
    robot.set_torque_filter_cut_off_frequency(50)
    hz = settings(sim)["filters_hz"]
    assert hz == {"joint_position": 100, "cartesian_position": 200.5, "torque": 1000,
                  "torque_sensor": 50}


def test_joint_limits_sent_and_auto_limit_kept(robot, sim):
    spec = robot.spec
    up, lo = spec.q_max - 0.1, spec.q_min + 0.2
    robot.set_joint_limit(up, lo, auto_limit=False)
    lim = settings(sim)["joint_limits"]
    np.testing.assert_allclose(lim["upper"], up, atol=1e-12)
    np.testing.assert_allclose(lim["lower"], lo, atol=1e-12)
    assert robot.joint_limits.auto_limit is False
    np.testing.assert_array_equal(robot.joint_limits.upper, up)
    robot.set_joint_limit(spec.q_max, spec.q_min)
    assert robot.joint_limits.auto_limit is True


def test_cartesian_limit(robot, sim):
    frame = rot_z(np.pi / 2, (0.4, 0.0, 0.5))
    robot.set_cartesian_limit([0.5, 0.6, 0.7], frame)
    box = settings(sim)["cartesian_limit"]
    assert box["active"] is True
    np.testing.assert_allclose(box["size"], [0.5, 0.6, 0.7])
    np.testing.assert_allclose(box["center"], [0.4, 0.0, 0.5])
    np.testing.assert_allclose(box["rotation"], frame[:3, :3].ravel(), atol=1e-12)
    robot.set_cartesian_limit([1, 1, 1], np.eye(4), active=False)
    assert settings(sim)["cartesian_limit"]["active"] is False


def test_force_control_frame_and_virtual_guide(robot, sim):
    frame = rot_z(-0.5, (0, 0, 0.1))
    robot.set_fc_coor(frame, W.FcFrameType.TOOL)
    st = settings(sim)
    np.testing.assert_allclose(st["fc_frame"], frame.ravel(), atol=1e-12)
    assert st["fc_type"] == "TOOL"
    robot.set_fc_coor(np.eye(4).ravel(), 2)
    assert settings(sim)["fc_type"] == "PATH"
    robot.enable_virtual_guide(True)
    assert settings(sim)["virtual_guide"] is True
    robot.enable_virtual_guide(False, [100] * 6)
    assert settings(sim)["virtual_guide"] is False


def test_digital_io(robot, sim):
    robot.set_do(W.DigitalOutput.DO1_0, True)
    robot.set_do(1, 1)
    do = sim.control.get_do()
    assert do["DO1_0"] == 1 and do["DO0_1"] == 1 and do["DO0_0"] == 0
    robot.set_do(W.DigitalOutput.DO1_0, False)
    assert sim.control.get_do()["DO1_0"] == 0
    sim.control.set_di("DI0_2", 1)
    assert robot.get_di(W.DigitalInput.DI0_2) is True and robot.get_di(2) is True
    assert robot.get_di(W.DigitalInput.DI1_1) is False
    sim.control.set_di("DI0_2", 0)
    assert robot.get_di(2) is False


def test_load_robot_model(robot):
    m = robot.load_robot_model()
    assert set(m) == {"dh_param", "rob_dim", "dynamic_with_friction", "dynamic_without_friction"}
    assert m["dh_param"].shape == (28,) and m["dynamic_with_friction"].shape == (66,)
    np.testing.assert_allclose(m["dh_param"][7:14], robot.spec.dh_d)


def test_reboot_robot():
    with SimProcess("xMate7", extra_args=SIM_ARGS + ("--reboot-seconds", "0.3")) as sim:
        robot = connect_robot(sim)
        try:
            robot.set_collision_behavior([10] * 6)
            robot.reboot_robot()
            with pytest.raises(NotConnected):  # the controller drops TCP while it restarts
                robot.get_motor_state()
            robot.close()  # frees the UDP port for the new connection
            poll_until(lambda: not sim.control.status()["rebooting"], 5.0, "the reboot to end")
            with connect_robot(sim) as again:
                assert again.read_state().message_id > 0
            assert settings(sim)["collision_thresholds"] == list(load_spec("xMate7").collision_max)
        finally:
            robot.close()


# ---------------------------------------------------------------------------------------------
# Argument errors: refused before sending, naming argument, index, value and range

I4 = np.eye(4)
NOT_ROT = I4.copy()
NOT_ROT[0, 0] = 1.001
SKEW = I4.copy()
SKEW[:2, 1] = np.sin(0.01), np.cos(0.01)  # unit length, 0.01 rad off orthogonal
BOTTOM = I4.copy()
BOTTOM[3, 0] = 0.5
MIRROR = np.diag([1.0, 1.0, -1.0, 1.0])
NAN_T = I4.copy()
NAN_T[0, 3] = np.nan
J7 = [0.0] * 7

ARGUMENT_ERRORS = [
    ("set_collision_behavior", ([75, 75, 60, 45, 30, 30, 20.5],),
     r"^thresholds\[6\] = 20\.5 is out of range; allowed: 0\.\.20 Nm$"),
    ("set_collision_behavior", ([-1] + J7[1:],), r"thresholds\[0\] = -1\.0"),
    ("set_collision_behavior", (J7[:6],), r"thresholds has 6 values; allowed: 7 values"),
    ("set_collision_behavior", (["a"] * 7,), r"thresholds .* is not numeric"),
    ("set_joint_impedance", ([3000] * 4 + [300] * 2 + [301],),
     r"stiffness\[6\] = 301\.0 .*0\.\.300"),
    ("set_joint_impedance", ([0, 0, np.inf, 0, 0, 0, 0],), r"stiffness\[2\] = inf is not finite"),
    ("set_cartesian_impedance", ([3001, 0, 0, 0, 0, 0],), r"stiffness\[0\] = 3001\.0"),
    ("set_cartesian_impedance", ([0] * 7,), r"stiffness has 7 values; allowed: 6"),
    ("set_cart_imp_desired_tau", ([0, 0, 0, 0, 0, -30.01],), r"wrench\[5\] = -30\.01 .*-30\.\.30"),
    ("set_cart_imp_desired_tau", ([0, np.nan, 0, 0, 0, 0],), r"wrench\[1\] = nan"),
    ("set_load", (7.01, [0, 0, 0], [0, 0, 0]),
     r"^mass = 7\.01 is out of range; allowed: 0\.\.7 kg$"),
    ("set_load", (-0.1, [0, 0, 0], [0, 0, 0]), r"mass = -0\.1"),
    ("set_load", (1, [0, 0], [0, 0, 0]), r"center has 2 values"),
    ("set_load", (1, [0, 0, 0], [0, 0, 0, 0]), r"inertia has shape \(4,\)"),
    ("set_load", (1, [0, 0, 0], [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]),
     r"inertia\[1\].*not symmetric"),
    ("set_load", (1, [0, 0, 0], [1, -1, 1]), r"inertia\[4\] = -1\.0 has a negative"),
    ("set_filters", (10, 10, 1000.1),
     r"^torque_hz = 1000\.1 is out of range; allowed: 0\.\.1000 Hz$"),
    ("set_filters", (-1, 10, 10), r"joint_position_hz = -1\.0"),
    ("set_torque_filter_cut_off_frequency", (np.nan,), r"hz = nan is not finite"),
    ("set_coor", (np.eye(3),), r"flange_T_tcp has shape \(3, 3\)"),
    ("set_coor", (NOT_ROT,), r"flange_T_tcp has rotation column 0 of length 1\.001"),
    ("set_coor", (SKEW,), r"flange_T_tcp has rotation columns 0 and 1 with dot 0\.01"),
    ("set_coor", (BOTTOM,), r"flange_T_tcp has bottom row \[0\.5, 0\.0, 0\.0, 1\.0\]"),
    ("set_coor", (MIRROR,), r"flange_T_tcp is a reflection"),
    ("set_coor", (NAN_T,), r"flange_T_tcp\[3\] = nan is not finite"),
    ("set_cartesian_limit", ([0.5, 0, 0.5], I4), r"size\[1\] = 0\.0 is not a positive size"),
    ("set_cartesian_limit", ([0.5, 0.5, 0.5], BOTTOM), r"frame has bottom row"),
    ("set_cartesian_limit", ([0.5, 0.5, 0.5], I4, "yes"), r"active = 'yes' is not a bool"),
    ("set_fc_coor", (I4, 3),
     r"fc_type = 3 is not an accepted FcFrameType.*0 WORLD, 1 TOOL, 2 PATH"),
    ("set_fc_coor", (I4, W.DragType.FREE), r"fc_type .* is a DragType, not a FcFrameType"),
    ("set_joint_limit", ([3.0] + J7[1:], [-1.0] * 7), r"upper\[0\] = 3\.0 .*-170\.\.170 deg"),
    ("set_joint_limit", ([1.0] * 7, [-1.0] * 6 + [1.0]),
     r"lower\[6\] = 1\.0 is not below upper\[6\]"),
    ("set_joint_limit", ([1.0] * 7, [-1.0] * 7, 2), r"auto_limit = 2 is not a bool"),
    ("set_motor_power", (2,), r"on = 2 is not a bool"),
    ("set_motor_power", ("on",), r"on = 'on' is not a bool"),
    ("start_move", (5, 0), r"controller_mode = 5 is not an accepted ControllerMode"),
    ("start_move", (0, 3), r"motion_mode = 3 is not an accepted StartMotionMode"),
    ("start_move", (0, W.MotionGeneratorMode.JOINT_POSITION), r"is a MotionGeneratorMode"),
    ("start_move", (True, 1), r"controller_mode = True is not a ControllerMode"),
    ("start_move", (0.0, 1), r"controller_mode = 0\.0 is not a ControllerMode"),
    ("set_do", (6, True), r"signal = 6 is not an accepted DigitalOutput"),
    ("set_do", (W.DigitalInput.DI0_0, True), r"is a DigitalInput, not a DigitalOutput"),
    ("set_do", (0, 5), r"state = 5 is not a bool"),
    ("get_di", (-1,), r"signal = -1 is not an accepted DigitalInput"),
    ("start_drag", (2, 0), r"space = 2 is not an accepted DragSpace"),
    ("start_drag", (1, 3), r"type = 3 is not an accepted DragType"),
    ("enable_virtual_guide", (True, [0] * 5), r"stiffness has 5 values"),
    ("enable_virtual_guide", (None,), r"enable = None is not a bool"),
]


@pytest.mark.parametrize("method, args, message", ARGUMENT_ERRORS,
                         ids=[f"{m}-{i}" for i, (m, _, _) in enumerate(ARGUMENT_ERRORS)])
def test_argument_errors_never_reach_the_controller(robot, sim, method, args, message):
    before = requests(sim)
    with pytest.raises(ArgumentError, match=message) as e:
        getattr(robot, method)(*args)
    assert isinstance(e.value, ValueError)
    assert requests(sim) == before


def test_argument_error_attributes(robot):
    with pytest.raises(ArgumentError) as e:
        robot.set_collision_behavior([75, 75, 61, 45, 30, 30, 20])
    err = e.value
    assert (err.argument, err.index, err.value) == ("thresholds", 2, 61.0)
    assert err.allowed == "0..60 Nm"


# ---------------------------------------------------------------------------------------------
# All four models


any_sim = sim_fixture(vary=("model", MODELS), extra_args=SIM_ARGS)


def test_every_model_packs_n_joints(any_sim):
    spec = load_spec(any_sim.model)
    n = spec.n
    with connect_robot(any_sim) as robot:
        s = robot.read_state()
        assert s.n == n and s.q.shape == (n,) and s.tau_m.shape == (n,)
        if n == 6:
            unused = np.setdiff1d(np.arange(7), spec.wire_slots)
            assert np.all(s.record["q"][unused] == 0.0)
        robot.set_collision_behavior(spec.collision_max)
        robot.set_joint_impedance(spec.joint_impedance_max / 2)
        st = settings(any_sim)
        assert st["collision_thresholds"] == list(spec.collision_max)
        assert st["joint_impedance"] == list(spec.joint_impedance_max / 2)
        robot.set_load(spec.payload_max, [0, 0, 0], [0, 0, 0])
        assert settings(any_sim)["load"]["mass"] == spec.payload_max
        before = requests(any_sim)
        with pytest.raises(ArgumentError, match=f"allowed: {n} values"):
            robot.set_collision_behavior(list(spec.collision_max) + [1.0] * (7 - n + 1))
        payload = rf"mass = .* allowed: 0\.\.{spec.payload_max:g} kg"
        with pytest.raises(ArgumentError, match=payload):
            robot.set_load(spec.payload_max + 0.5, [0, 0, 0], [0, 0, 0])
        with pytest.raises(ArgumentError, match=r"thresholds\[\d\] = .* is out of range"):
            robot.set_collision_behavior(spec.collision_max + 0.5)
        assert requests(any_sim) == before
        robot.set_motor_power(True)
        st = robot.start_move(W.ControllerMode.CARTESIAN_POSITION,
                              W.StartMotionMode.CARTESIAN_POSITION)
        assert st.motion_generator_mode == W.MotionGeneratorMode.CARTESIAN_POSITION
        robot.stop_move()
        robot.set_motor_power(False)


def test_error_texts():
    from rci_driver.errors import ControlError

    e = ControlError(["kCollision", "kInstabilityDetection"], log=[1, 2])
    assert str(e) == "control stopped by the controller: kCollision, kInstabilityDetection"
    assert e.error_bits == ["kCollision", "kInstabilityDetection"] and e.log == [1, 2]
    assert W.command_title(W.Command.GET_DI_STATE) == "GetDIState"
    assert W.command_title(W.Command.SET_CART_IMP_DESIRED_TAU) == "SetCartImpDesiredTau"
    stop = W.Command.STOP_MOVE
    assert str(CommandRejected(stop, 9, W.command_title(stop), W.status_text(stop, 9))) == (
        "StopMove rejected: unknown status 9 (status 9)")
