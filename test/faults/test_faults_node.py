"""Faults of the robot cell against the real simulator and node: the connection (TCP dropped,
a reboot, the state stream stopping), the safety chain (e-stop, guard stop, collision, motors
off from outside, a limit violated by a plugin) and faulty controller plugins (raises, NaN,
wrong length, too slow). Each is reported by name, stops the motion, leaves the node up, and
error_recovery (refused while a stop is held) brings the motion back.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from fault_support import (  # noqa: E402
    LOSS_THRESHOLD,
    S,
    Trigger,
    failed_state,
    fault_rig,
    make_rig,
    recover,
    reset,
    since,
    status,
    switch,
    wait_diagnostic,
    wait_for,
)
from node_calls import set_params_ok  # noqa: E402

from rci_driver.spec import load_spec  # noqa: E402

SPEC = load_spec("xMatePro7")


rig = fault_rig()


@pytest.fixture(autouse=True)
def fresh(rig):
    reset(rig)
    yield
    rig.sim.control.clear_faults()


def alive(rig) -> None:
    assert rig.proc.poll() is None, rig.output()[-3000:]


# -- the connection -------------------------------------------------------------------------


def test_tcp_dropped_while_moving_reconnects_and_the_motion_goes_on(rig):
    switch(rig, "test_sine")
    before = status(rig)["counters"]["tcp_connections"]
    assert rig.sim.control.drop_tcp()
    wait_for(lambda s: s["counters"]["tcp_connections"] > before, rig, what="a new connection")
    r = rig.call(S.GetMotorState, "get_motor_state")
    assert r.success and r.on, r.message
    s = status(rig)
    assert s["moving"] and not s["errors"]  # UDP went on: the motion never stopped
    rig.controller_state.wait(lambda m: m.name == "test_sine" and m.status == "running")


def test_tcp_dropped_when_idle_first_call_says_so_then_it_reconnects(rig):
    assert rig.set_params(io_rate=0.0)[0].successful  # nothing polls: a service finds out
    try:
        time.sleep(0.3)  # a poll already under way ends (nothing tells when; the period is 0.1 s)
        before = status(rig)["counters"]["tcp_connections"]
        assert rig.sim.control.drop_tcp()
        r = rig.call(S.GetMotorState, "get_motor_state")
        assert not r.success and "not connected: the controller" in r.message, r.message
        wait_for(lambda s: s["counters"]["tcp_connections"] > before, rig, what="reconnected")
        r = rig.call(S.GetMotorState, "get_motor_state")
        assert r.success and r.on, r.message
    finally:
        set_params_ok(rig, io_rate=10.0)


def test_reboot_services_say_not_connected_then_it_resumes_by_itself(rig):
    r = rig.call(Trigger, "reboot_robot")
    assert r.success, r.message
    r = rig.call(S.GetMotorState, "get_motor_state")  # the reboot takes 3 s
    assert not r.success and "not connected" in r.message, r.message
    r = rig.call(S.SwitchController, "switch_controller", name="joint_position")
    assert not r.success and "not connected" in r.message, r.message
    rig.robot_state.wait(lambda m: not m.connected, timeout=3.0)
    wait_diagnostic(rig, "link", lambda lvl, msg, v: lvl == 2 and "not connected" in msg)
    since(rig.robot_state).wait(lambda m: m.connected, timeout=10.0)  # back by itself
    r = rig.call(S.GetMotorState, "get_motor_state")
    assert r.success and not r.on, r.message  # a reboot comes back unpowered
    since(rig.diagnostics)
    wait_diagnostic(rig, "link", lambda lvl, msg, v: lvl == 0)
    rig.call(S.SetMotorPower, "set_motor_power", on=True)
    switch(rig, "test_sine")


def test_state_stream_stops_while_idle(rig):
    rig.robot_state.wait(lambda m: m.connected)
    rig.sim.control.pause_stream(2.0)
    rig.robot_state.wait(lambda m: not m.connected, timeout=2.0)
    wait_diagnostic(rig, "link", lambda lvl, msg, v: lvl == 2 and "no RobotState" in msg)
    r = rig.call(S.SwitchController, "switch_controller", name="joint_position")
    assert not r.success and "not connected" in r.message, r.message
    r = rig.call(S.GetMotorState, "get_motor_state")
    assert r.success, r.message  # TCP stayed up
    since(rig.robot_state).wait(lambda m: m.connected, timeout=5.0)
    switch(rig, "joint_position")


def test_state_stream_stops_during_a_motion(rig):
    switch(rig, "test_sine")
    rig.sim.control.pause_stream(0.5)  # the robot runs on without commands: bit 19
    m = failed_state(rig, "test_sine")
    assert "test_sine: no RobotState" in m.message, m.message
    alive(rig)
    s = wait_for(lambda s: not s["stream_paused"] and s["errors"], rig, what="bit 19")
    assert s["errors"] == ["kInstabilityDetection"]
    wait_diagnostic(rig, "robot", lambda lvl, msg, v: lvl == 2 and "kInstabilityDetection" in msg)
    recover(rig, restored="test_sine")


# -- the safety chain -----------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["ESTOP", "GSTOP"])
def test_emergency_stop_during_a_motion(rig, kind):
    switch(rig, "test_sine")
    rig.sim.control.estop(kind)
    try:
        m = failed_state(rig, "test_sine")
        assert "kCollision" in m.message and f"{kind} held" in m.message, m.message
        wait_diagnostic(rig, "robot", lambda lvl, msg, v: lvl == 2 and f"{kind} held" in msg)
        s = status(rig)
        assert not s["moving"] and not s["motor_on"]
        r = rig.call(Trigger, "error_recovery")
        assert not r.success and kind in r.message, r.message
        assert status(rig)["errors"] == ["kCollision"]  # refused: nothing was sent
    finally:
        rig.sim.control.release_estop()
    r = recover(rig, restored="test_sine")
    assert "powered the motors" in r.message
    alive(rig)


def test_collision_during_a_motion(rig):
    switch(rig, "test_sine")
    rig.sim.control.set_external_force([0.0, 0.0, -400.0, 0.0, 0.0, 0.0])
    try:
        m = failed_state(rig, "test_sine")
    finally:
        rig.sim.control.clear_external_force()
    assert "kCollision" in m.message and "motors off" in m.message, m.message
    wait_diagnostic(rig, "robot", lambda lvl, msg, v: lvl == 2 and "kCollision" in msg)
    assert not status(rig)["moving"]
    recover(rig, restored="test_sine")


def test_motors_powered_off_from_outside(rig):
    switch(rig, "test_sine")
    rig.sim.control.set_motor_power(False)
    m = failed_state(rig, "test_sine")
    assert "the robot ended the motion" in m.message and "motors off" in m.message, m.message
    s = status(rig)
    assert not s["moving"] and not s["errors"]
    alive(rig)
    r = recover(rig, restored="test_sine")
    assert "powered the motors" in r.message


def test_limit_violated_by_a_plugin(rig):
    q0 = np.array(status(rig)["q"])
    upper = SPEC.q_max.copy()
    upper[0] = q0[0] + 0.05
    r = rig.call(S.SetJointLimit, "set_joint_limit", upper=list(upper), lower=list(SPEC.q_min),
                 auto_limit=False)
    assert r.success, r.message
    assert rig.set_params(**{"controllers.test_sine.amplitude": 0.2})[0].successful
    try:
        switch(rig, "test_sine")  # swings joint 1 by 0.2 rad: through the 0.05 rad limit
        m = failed_state(rig, "test_sine", timeout=8.0)
        assert "kCommandJointPositionLimitsViolation" in m.message, m.message
        assert status(rig)["q"][0] < upper[0] + 1e-3
        r = rig.call(S.SetJointLimit, "set_joint_limit", upper=list(SPEC.q_max),
                     lower=list(SPEC.q_min), auto_limit=False)
        assert r.success, r.message
    finally:
        set_params_ok(rig, **{"controllers.test_sine.amplitude": 0.05})
    recover(rig, restored="test_sine")


# -- faulty plugins -------------------------------------------------------------------------


@pytest.mark.parametrize("plugin,words", [
    ("test_raises", "test_raises raised RuntimeError"),
    ("test_nan", "test_nan: "),
    ("test_short", "test_short: "),
    ("test_slow", "test_slow raised TimeoutError: test_slow took longer than"),
])
def test_faulty_plugin_is_held_and_named(rig, plugin, words):
    q0 = np.array(status(rig)["q"])
    switch(rig, plugin)
    m = failed_state(rig, plugin)
    assert words in m.message, m.message
    wait_diagnostic(rig, "controller", lambda lvl, msg, v: lvl == 2 and plugin in msg)
    s = wait_for(lambda s: not s["moving"], rig, what="StopMove")
    assert not s["errors"], s["errors"]  # held: the robot never saw a bad or missing command
    assert s["counters"]["longest_miss_run"] < LOSS_THRESHOLD
    np.testing.assert_allclose(s["q"], q0, atol=2e-3)
    alive(rig)
    switch(rig, "joint_position")


def test_controller_not_there_at_start():
    rig = make_rig(sim_first=False, namespace="/late", params={
        "motor_power_at_start": True, "controller": "joint_position",
        "at_connect.collision.apply": True, "at_connect.collision.thresholds": [20.0] * 7})
    try:
        r = rig.call(S.GetMotorState, "get_motor_state")
        assert not r.success and "not connected" in r.message, r.message
        rig.robot_state.wait(lambda m: not m.connected, timeout=5.0)
        wait_diagnostic(rig, "link", lambda lvl, msg, v: lvl == 2 and "not connected" in msg)
        rig.start_sim()  # the controller appears: the node connects and configures it
        rig.controller_state.wait(lambda m: (m.name, m.status) == ("joint_position", "running"),
                                  timeout=15.0)
        s = status(rig)
        assert s["motor_on"] and s["moving"], rig.output()[-2000:]
        assert np.allclose(s["settings"]["collision_thresholds"], 20.0)
        since(rig.robot_state).wait(lambda m: m.connected, timeout=5.0)
        alive(rig)
    finally:
        assert rig.stop() == 0, rig.output()[-3000:]
