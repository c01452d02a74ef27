"""The node's motion side against the simulator: both actions (feedback, result, cancel, bad
goals), every built-in controller plugin switched while moving, an external plugin selected by
name, command-topic validation, a controller that raises, recovery after a collision.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from helpers import poll_until
from node_harness import rig_fixture

rclpy = pytest.importorskip("rclpy")

from geometry_msgs.msg import PoseStamped, WrenchStamped  # noqa: E402
from node_calls import (  # noqa: E402
    PARAMS,
    action,
    pose_msg,
    reset,
    status,
    switch,
    tcp,
    wait_for,
    wait_subscribed,
)
from std_msgs.msg import Float64MultiArray  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from rci_msgs import msg as M  # noqa: E402
from rci_msgs import srv as S  # noqa: E402
from rci_msgs.action import MoveCartesian, MoveJoints  # noqa: E402

rig = rig_fixture(params=PARAMS, loss_threshold=200,
                  record={"controller_state": (M.ControllerState, "controller_state")})


@pytest.fixture(autouse=True)
def fresh(rig):
    """Each test starts with no controller, no errors, motors on, the initial pose."""
    reset(rig)
    yield


def wait_progress(feedback: list, timeout: float = 2.0) -> None:
    """The last feedback (progress 1.0) may arrive just after the result (another topic)."""
    poll_until(lambda: feedback and feedback[-1].progress == 1.0, timeout,
               "the feedback with progress 1.0",
               detail=lambda: f"progress {[f.progress for f in feedback][-5:]}")


# ---------------------------------------------------------------------------------------------
# actions


def test_move_joints_feedback_and_result(rig):
    from action_msgs.msg import GoalStatus

    q0 = np.array(status(rig)["q"])
    goal = q0 + np.array([0.15, -0.1, 0.1, 0.1, 0.0, -0.1, 0.2])
    st, res, fb = action(rig, MoveJoints, "move_joints",
                         MoveJoints.Goal(positions=goal.tolist(), speed_factor=0.3))
    assert st == GoalStatus.STATUS_SUCCEEDED, res.message
    assert res.success
    np.testing.assert_allclose(res.final_positions, goal, atol=2e-3)
    np.testing.assert_allclose(status(rig)["q"], goal, atol=2e-3)
    wait_progress(fb)
    progress = [f.progress for f in fb]
    assert len(progress) >= 3 and progress == sorted(progress) and progress[-1] == 1.0
    assert len(fb[-1].positions) == 7
    assert not status(rig)["moving"]  # StopMove after the move


@pytest.mark.parametrize("positions,speed,words", [
    ([0.0] * 6, 0.5, "positions has 6 values"),
    ([math.nan] + [0.0] * 6, 0.5, "positions[0] = nan is not finite"),
    ([0.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0.5, "positions[1] = 3.0 is out of range"),
    ([0.0] * 7, 0.0, "speed_factor = 0.0 is out of range"),
])
def test_move_joints_bad_goal_is_refused(rig, positions, speed, words):
    executed = status(rig)["counters"]["commands_executed"]
    st, res, _ = action(rig, MoveJoints, "move_joints",
                        MoveJoints.Goal(positions=positions, speed_factor=speed))
    assert not res.success and words in res.message, res.message
    assert status(rig)["counters"]["commands_executed"] == executed


def test_move_cartesian_and_its_bad_goals(rig):
    s0 = status(rig)
    T = tcp(s0).copy()
    T[:3, 3] += (0.03, -0.02, -0.04)
    st, res, fb = action(rig, MoveCartesian, "move_cartesian",
                         MoveCartesian.Goal(target=pose_msg(T), speed_factor=0.5,
                                            elbow=math.nan))
    assert res.success, res.message
    np.testing.assert_allclose(tcp(status(rig))[:3, 3], T[:3, 3], atol=2e-3)
    assert abs(res.final_pose.position.z - T[2, 3]) < 2e-3
    wait_progress(fb)
    assert [f.progress for f in fb][-1] == 1.0

    bad = pose_msg(T)
    bad.orientation.w = 2.0
    _, res, _ = action(rig, MoveCartesian, "move_cartesian",
                       MoveCartesian.Goal(target=bad, speed_factor=0.5, elbow=math.nan))
    assert not res.success and "target.orientation" in res.message
    far = T.copy()
    far[2, 3] += 5.0
    _, res, _ = action(rig, MoveCartesian, "move_cartesian",
                       MoveCartesian.Goal(target=pose_msg(far), speed_factor=0.5, elbow=math.nan))
    assert not res.success and "not reachable" in res.message, res.message


def test_cancel_brings_the_arm_to_rest(rig):
    from action_msgs.msg import GoalStatus

    q0 = np.array(status(rig)["q"])
    goal = q0.copy()
    goal[0] += 1.0
    st, res, _ = action(rig, MoveJoints, "move_joints",
                        MoveJoints.Goal(positions=goal.tolist(), speed_factor=0.1),
                        cancel_after=0.8)
    assert st == GoalStatus.STATUS_CANCELED, (res.message, status(rig)["last_error"])
    assert not res.success and "canceled" in res.message
    s = status(rig)
    assert not s["moving"] and np.max(np.abs(s["dq"])) < 0.02
    assert 0.01 < s["q"][0] - q0[0] < 0.9  # moved, stopped short of the goal


def test_move_while_streaming_controller_restores_it(rig):
    switch(rig, "joint_position")
    q0 = np.array(status(rig)["q"])
    goal = q0 + np.array([0.1, 0.0, 0.0, -0.1, 0.0, 0.0, 0.0])
    st, res, _ = action(rig, MoveJoints, "move_joints",
                        MoveJoints.Goal(positions=goal.tolist(), speed_factor=0.5))
    assert res.success, res.message
    assert "started joint_position" in res.message  # restored after the move
    rig.controller_state.wait(lambda m: m.name == "joint_position" and m.status == "running")
    assert status(rig)["moving"]


# ---------------------------------------------------------------------------------------------
# controllers


def test_every_builtin_controller_switched_while_moving(rig):
    pub_jp = rig.publisher(Float64MultiArray, "~/joint_position/command")
    pub_ji = rig.publisher(Float64MultiArray, "~/joint_impedance/command")
    pub_cp = rig.publisher(PoseStamped, "~/cartesian_pose/command")
    pub_ci = rig.publisher(PoseStamped, "~/cartesian_impedance/command")
    pub_cw = rig.publisher(WrenchStamped, "~/cartesian_impedance/wrench")
    pub_jt = rig.publisher(Float64MultiArray, "~/joint_torque/command")
    wait_subscribed(pub_jp, pub_ji, pub_cp, pub_ci, pub_cw, pub_jt)

    r = switch(rig, "joint_position")
    assert "started joint_position (StartMove JOINT_POSITION" in r.message
    q0 = np.array(status(rig)["q"])
    target = q0.copy()
    target[0] += 0.4
    pub_jp.publish(Float64MultiArray(data=target.tolist()))
    wait_for(lambda s: abs(s["dq"][0]) > 0.05, rig, what="joint 1 moving")

    r = switch(rig, "test_sine")  # external plugin, same modes: no stop
    assert r.previous == "joint_position" and "handed over" in r.message, r.message
    time.sleep(0.3)  # the scenario: the handed-over motion runs a while without a stop
    assert status(rig)["moving"] and not status(rig)["errors"]

    r = switch(rig, "joint_impedance")  # different modes: rest, StopMove, StartMove
    assert "stopped test_sine" in r.message and "JOINT_IMPEDANCE" in r.message, r.message
    s = status(rig)
    assert s["modes"]["controller"] == "JOINT_IMPEDANCE"
    np.testing.assert_allclose(s["settings"]["joint_impedance"],
                               [1500.0] * 4 + [150.0] * 3)  # the plugin's stiffness parameter
    q1 = np.array(s["q"])
    t1 = q1.copy()
    t1[3] -= 0.2
    pub_ji.publish(Float64MultiArray(data=t1.tolist()))
    wait_for(lambda s: abs(s["dq"][3]) > 0.02, rig, what="joint 4 moving")

    r = switch(rig, "cartesian_pose")
    assert "CARTESIAN_POSITION" in r.message, r.message
    T = tcp(status(rig)).copy()
    T[:3, 3] += (0.0, 0.03, 0.02)
    pub_cp.publish(PoseStamped(pose=pose_msg(T)))
    wait_for(lambda s: np.linalg.norm(tcp(s)[:3, 3] - T[:3, 3]) < 2e-3, rig, 8.0, "TCP target")
    T[2, 3] -= 0.05
    pub_cp.publish(PoseStamped(pose=pose_msg(T)))
    wait_for(lambda s: np.linalg.norm(s["dq"]) > 0.01, rig, what="TCP moving")

    r = switch(rig, "cartesian_impedance")
    assert "CARTESIAN_IMPEDANCE" in r.message, r.message
    assert status(rig)["modes"]["controller"] == "CARTESIAN_IMPEDANCE"
    w = WrenchStamped()
    w.wrench.force.z = 3.0
    pub_cw.publish(w)
    wait_for(lambda s: s["settings"]["desired_wrench"][2] == 3.0, rig, what="desired wrench")
    pub_ci.publish(PoseStamped(pose=pose_msg(tcp(status(rig)))))

    r = switch(rig, "joint_torque")
    assert "TORQUE" in r.message, r.message
    pub_jt.publish(Float64MultiArray(data=[0.0] * 7))
    time.sleep(0.3)  # the scenario: zero torque holds a while without a reflex
    s = status(rig)
    assert s["modes"]["controller"] == "TORQUE" and s["moving"] and not s["errors"]

    r = switch(rig, "hand_guiding")
    assert "started hand_guiding" in r.message
    assert status(rig)["dragging"] and not status(rig)["moving"]

    r = rig.call(S.SwitchController, "switch_controller", name="")
    assert r.success and r.previous == "hand_guiding"
    s = status(rig)
    assert not s["dragging"] and not s["moving"] and not s["errors"]


def test_external_plugin_is_listed_and_selected_by_name(rig):
    r = rig.call(S.ListControllers, "list_controllers")
    info = {c.name: c for c in r.controllers}
    assert "test_sine" in info and "test_raises" in info
    assert "controllers.test_sine.amplitude" in info["test_sine"].parameter_names
    switch(rig, "test_sine")
    q0 = status(rig)["q"][0]
    wait_for(lambda s: s["q"][0] - q0 > 0.02, rig, 5.0, "joint 1 swinging")
    r = rig.call(S.ListControllers, "list_controllers")
    assert r.active == "test_sine"


@pytest.mark.host_timing  # a host stall past the coast at speed ends the motion (LinkGap)
def test_trajectory_topic(rig):
    switch(rig, "joint_position")
    q0 = np.array(status(rig)["q"])
    traj = JointTrajectory(joint_names=[f"joint{i}" for i in range(7, 0, -1)])  # reversed order
    step = np.array([1.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.5])
    for t, dq in ((0.5, 0.1), (1.0, 0.2)):
        p = JointTrajectoryPoint(positions=(q0 + dq * step)[::-1].tolist())
        p.time_from_start.sec, p.time_from_start.nanosec = int(t), int((t % 1) * 1e9)
        traj.points.append(p)
    pub = rig.publisher(JointTrajectory, "~/joint_position/trajectory")
    wait_subscribed(pub)
    pub.publish(traj)
    wait_for(lambda s: np.max(np.abs(np.array(s["q"]) - (q0 + 0.2 * step))) < 2e-3, rig, 6.0,
             "trajectory end")


def test_bad_commands_are_dropped_and_counted(rig):
    from diagnostic_msgs.msg import DiagnosticArray

    diag = rig.record(DiagnosticArray, "diagnostics")
    pub = rig.publisher(Float64MultiArray, "~/joint_position/command")
    pub_t = rig.publisher(Float64MultiArray, "~/joint_torque/command")
    switch(rig, "joint_position")
    wait_subscribed(pub, pub_t)
    q0 = np.array(status(rig)["q"])

    def controller(m):
        for s in m.status:
            if s.name == "rci_driver: controller":
                return {kv.key: kv.value for kv in s.values}
        return {}

    def dropped(m):
        return int(controller(m).get("dropped commands", 0))

    start = dropped(diag.wait(lambda m: bool(controller(m)), timeout=5.0))
    pub_t.publish(Float64MultiArray(data=[0.0] * 7))  # not the active controller
    d = diag.wait(lambda m: dropped(m) >= start + 1, timeout=5.0)
    assert "joint_torque is not the active controller" in controller(d)["last dropped"]
    pub.publish(Float64MultiArray(data=[0.1, 0.2, 0.3]))
    d = diag.wait(lambda m: dropped(m) >= start + 2, timeout=5.0)
    assert "data has 3 values" in controller(d)["last dropped"]
    bad = q0.copy()
    bad[2] = 7.0
    pub.publish(Float64MultiArray(data=bad.tolist()))
    d = diag.wait(lambda m: dropped(m) >= start + 3, timeout=5.0)
    assert "data[2] = 7.0 is out of range" in controller(d)["last dropped"]
    np.testing.assert_allclose(status(rig)["q"], q0, atol=1e-3)  # nothing moved


def test_node_survives_a_controller_that_raises(rig):
    r = switch(rig, "test_raises")
    assert "started test_raises" in r.message
    m = rig.controller_state.wait(lambda m: m.name == "test_raises" and m.status == "failed",
                                  timeout=5.0)
    assert "deliberate failure" in m.message
    assert rig.proc.poll() is None
    s = status(rig)
    assert not s["moving"] and not s["errors"]  # brought to rest, StopMove, no reflex
    r = switch(rig, "joint_position")
    assert "started joint_position" in r.message


def test_recovery_after_collision(rig):
    switch(rig, "joint_position")
    rig.sim.control.set_external_force([0.0, 0.0, -400.0, 0.0, 0.0, 0.0])
    wait_for(lambda s: "kCollision" in s["errors"], rig, what="collision")
    rig.sim.control.clear_external_force()
    rig.controller_state.wait(lambda m: m.name == "joint_position" and m.status == "failed")
    s = status(rig)
    assert not s["motor_on"]

    rig.sim.control.estop("ESTOP")
    r = rig.call(Trigger, "error_recovery")
    assert not r.success and "ESTOP" in r.message
    assert "kCollision" in status(rig)["errors"]  # nothing was sent
    rig.sim.control.release_estop()

    r = rig.call(Trigger, "error_recovery")
    assert r.success, r.message
    assert "powered the motors" in r.message and "restored: started joint_position" in r.message
    s = status(rig)
    assert not s["errors"] and s["motor_on"] and s["moving"]
    rig.controller_state.wait(lambda m: m.name == "joint_position" and m.status == "running")


def test_soft_joint_limits_clamp_the_streamed_targets(rig):
    """SetJointLimit with auto_limit: the node's shaper clamps every command into the new soft
    limits (the robot would raise a limit bit for a command beyond them)."""
    from rci_driver.spec import load_spec

    spec = load_spec("xMatePro7")
    q0 = np.array(status(rig)["q"])
    upper, lower = spec.q_max.copy(), spec.q_min.copy()
    original = upper.copy()
    upper[0] = q0[0] + 0.1
    r = rig.call(S.SetJointLimit, "set_joint_limit", upper=upper.tolist(),
                 lower=lower.tolist(), auto_limit=True)
    assert r.success, r.message
    pub = rig.publisher(Float64MultiArray, "~/joint_position/command")
    wait_subscribed(pub)
    try:
        switch(rig, "joint_position")
        target = q0.copy()
        target[0] += 0.3  # beyond the soft limit
        pub.publish(Float64MultiArray(data=target.tolist()))
        s = wait_for(lambda s: abs(s["q"][0] - upper[0]) < 2e-3 and abs(s["dq"][0]) < 1e-3,
                     rig, timeout=8.0, what="joint 1 at its soft limit")
        assert not s["errors"] and s["moving"], s["errors"]
        assert s["q"][0] <= upper[0] + 1e-4
    finally:
        rig.call(Trigger, "stop_move")
        r = rig.call(S.SetJointLimit, "set_joint_limit", upper=original.tolist(),
                     lower=lower.tolist(), auto_limit=False)
        assert r.success, r.message
