"""The real-time loop and the motion helpers against the simulated controller, over loopback.

Tolerances stated here are the ones the README quotes: move_j ends within 2e-3 rad of its goal
(the servo's lag settles after the command stops), move_l within 1 mm and 5 mrad.
"""

from __future__ import annotations

import gc
import math
import os
import subprocess
import threading
import time

import numpy as np
import pytest
from helpers import connect_robot, poll_until, sim_fixture

from rci_driver import protocol as wire
from rci_driver.client.robot import Robot
from rci_driver.controllers import run as control
from rci_driver.controllers.move import MoveCartesian
from rci_driver.errors import ArgumentError, ControlError
from rci_driver.kinematics import RobotModel
from rci_driver.motion import CartesianMotionGenerator, JointMotionGenerator
from rci_driver.realtime.controller import Controller
from rci_driver.realtime.loop import LoopConfig, LoopPolicy, MotionFinished, OutputKind
from rci_driver.sim import SimProcess
from rci_driver.spec import MODELS, load_spec

SIM_ARGS = ("--motors-on",)  # the simulator runs SCHED_FIFO 80 as the robot would
PRIO = 40  # below the simulator, as in the sim tests; timing is measured in bench/, not here
CM = wire.ControllerMode
MM = wire.StartMotionMode


def wait_settled(robot: Robot, goal, tol: float, timeout: float = 2.0) -> np.ndarray:
    """The joints once within `tol` of goal (the servo's lag settles after the command stops)."""
    def settled():
        q = robot.read_state().q.copy()
        return (q,) if np.max(np.abs(q - goal)) < tol else None

    return poll_until(settled, timeout, f"the joints within {tol} rad of {goal}",
                      detail=lambda: f"at {robot.read_state().q}")[0]


def wait_position(robot: Robot, goal: np.ndarray, tol: float, timeout: float = 2.0):
    """The first state whose TCP position is within `tol` of goal's (the servo settling)."""
    def settled():
        s = robot.read_state()
        return (s,) if np.max(np.abs(s.toolTobase_pos_m[:3, 3] - goal[:3, 3])) < tol else None

    return poll_until(settled, timeout, f"the TCP within {tol} m of {goal[:3, 3]}",
                      detail=lambda: f"at {robot.read_state().toolTobase_pos_m[:3, 3]}")[0]


def errors(sim: SimProcess) -> list[str]:
    return sim.control.status()["errors"]


# The real controller's rule for which command runs is not published (docs/sim.md, "Which
# command runs"): the client must work under both the simulator's policies, with the state
# stream stalling 2-8 ms every few hundred ms (states held and delivered together, ids
# unchanged) so that the loop's state timeouts happen in every test.
HICCUPS = dict(every_ms=300, min_ms=2, max_ms=8, mode="burst")
# Missed cycles in a row before bit 19: these tests are about motion, not loss (the two loss
# tests burst relative to it), so a host that stalls a process for tens of ms must not end them.
LOSS_THRESHOLD = 100


sim = sim_fixture(vary=("command_policy", ["arrival", "first-per-id"]), extra_args=SIM_ARGS,
                  loss_threshold=LOSS_THRESHOLD)


@pytest.fixture
def robot(sim):
    sim.control.reset(motors_on=True)
    sim.control.set_hiccups(**HICCUPS, seed=3)
    r = connect_robot(sim)
    yield r
    r.close()


@pytest.mark.parametrize("model", MODELS)
def test_move_j_all_models(model):
    spec = load_spec(model)
    with SimProcess(model, extra_args=SIM_ARGS, loss_threshold=LOSS_THRESHOLD) as sim, \
            connect_robot(sim) as robot:
        q0 = robot.read_state().q.copy()
        goal = np.clip(q0 + 0.3 * np.sign(np.arange(spec.n) % 2 - 0.5), spec.q_min, spec.q_max)
        control.move_j(robot, goal, speed_factor=0.5, priority=PRIO)
        q = wait_settled(robot, goal, 2e-3)
        np.testing.assert_allclose(q, goal, atol=2e-3)
        assert errors(sim) == []
        assert robot.read_state().robot_mode != wire.RobotMode.MOVE
        assert robot.last_loop.stats.count > 100


def test_big_step_is_shaped(sim, robot):
    """A callback that jumps 1 rad at once is shaped into a smooth motion near the velocity
    limit: no error bit, through the state stalls too (the loop answers the newest state on
    time, the controller's target coasted meanwhile: docs/sim.md, "Cycles without a
    command")."""
    q0 = robot.read_state().q.copy()
    goal = q0.copy()
    goal[0] += 1.0
    goal[3] = np.clip(goal[3] + 0.8, -2.0, 2.0)
    n = [0]

    def jump(state, dt):
        n[0] += 1
        return MotionFinished(goal) if n[0] > 1500 else goal

    robot.start_move(CM.JOINT_POSITION, MM.JOINT_POSITION)
    control.control(robot, jump, priority=PRIO)
    assert errors(sim) == []
    np.testing.assert_allclose(wait_settled(robot, goal, 2e-3), goal, atol=2e-3)


def test_unshaped_step_trips_the_simulator(sim, robot):
    """The same step sent raw is what the robot would refuse (so the test above means something)."""
    udp = robot.udp
    state = wire.new_state()
    robot.start_move(CM.JOINT_POSITION, MM.JOINT_POSITION)
    udp.drain()
    assert udp.recv_state(state, 0.1)
    cmd = wire.new_command()
    cmd["q_c"] = state["q"]
    cmd["toolTobase_pos_c"] = state["toolTobase_pos_m"]
    for k in range(30):  # hold still for a few cycles, then jump 0.05 rad in one cycle
        if k == 20:
            cmd["q_c"][0] += 0.05
        cmd["message_id"] = state["message_id"]
        udp.send_command(cmd)
        udp.recv_state(state, 0.01)
    try:
        poll_until(lambda: "kCommandJointVelocityLimitsViolation" in errors(sim), 1.0,
                   "the simulator to flag the jump", detail=lambda: errors(sim))
    finally:
        robot.stop_move()


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_nan_refused_and_arm_held(sim, robot, bad):
    q0 = robot.read_state().q.copy()

    def poison(state, dt):
        out = q0.copy()
        out[2] = bad
        return out

    robot.start_move(CM.JOINT_POSITION, MM.JOINT_POSITION)
    with pytest.raises(ControlError, match=r"q_target\[2\] is (nan|inf)"):
        control.control(robot, poison, priority=PRIO)
    assert robot.last_loop.stats.refused >= 1
    assert errors(sim) == []
    np.testing.assert_allclose(robot.read_state().q, q0, atol=2e-3)


def test_callback_raises_brings_to_rest(sim, robot):
    q0 = robot.read_state().q.copy()
    goal = q0 + 0.4
    t = [0]

    def flaky(state, dt):
        t[0] += 1
        if t[0] == 300:
            raise RuntimeError("user bug")
        return goal

    robot.start_move(CM.JOINT_POSITION, MM.JOINT_POSITION)
    with pytest.raises(ControlError, match="user bug") as info:
        control.control(robot, flaky, priority=PRIO)
    assert isinstance(info.value.__cause__, RuntimeError)
    assert len(info.value.log) == 50
    assert errors(sim) == []
    s = robot.read_state()
    assert np.max(np.abs(s.dq_m)) < 0.05  # at rest, not frozen mid-step


def test_hold_policy_keeps_running(sim, robot):
    q0 = robot.read_state().q.copy()
    t = [0]

    def sometimes(state, dt):
        t[0] += 1
        if t[0] % 100 == 0:
            raise ValueError("every 100th call")
        return MotionFinished(q0) if t[0] > 600 else q0

    cfg = LoopConfig(on_controller_error=LoopPolicy.HOLD)
    robot.start_move(CM.JOINT_POSITION, MM.JOINT_POSITION)
    control.control(robot, sometimes, config=cfg, priority=PRIO)
    assert robot.last_loop.stats.controller_errors == 6
    assert errors(sim) == []


def test_collision_raises_control_error(sim, robot):
    q0 = robot.read_state().q.copy()
    fired = threading.Timer(0.3, sim.control.set_external_force, args=([0, 0, -400, 0, 0, 0],))

    def hold(state, dt):
        return q0

    robot.start_move(CM.JOINT_POSITION, MM.JOINT_POSITION)
    fired.start()
    try:
        with pytest.raises(ControlError) as info:
            control.control(robot, hold, priority=PRIO)
    finally:
        fired.join()
        sim.control.clear_external_force()
    assert "kCollision" in info.value.error_bits
    assert "kCollision" in str(info.value)
    assert info.value.log and info.value.log[-1][0].errors.any()


def test_loss_burst_raises_instability(sim, robot):
    q0 = robot.read_state().q.copy()
    calls = [0]

    def hold(state, dt):
        calls[0] += 1
        if calls[0] == 200:
            sim.control.loss_burst(sim.loss_threshold + 10, direction="command")
        return q0

    robot.start_move(CM.JOINT_POSITION, MM.JOINT_POSITION)
    with pytest.raises(ControlError) as info:
        control.control(robot, hold, priority=PRIO)
    assert info.value.error_bits == ["kInstabilityDetection"]


def test_a_slow_stop_move_trips_no_reflex(sim, robot, monkeypatch):
    """StopMove may take longer than the loss threshold (a busy host, a slow network): the arm is
    held until the controller has taken it, so no bit 19, and the next motion starts."""
    stop_move = robot.stop_move
    hold_priority = []

    def slow_stop_move():
        hold = [t for t in threading.enumerate() if t.name == "rci-hold"]
        hold_priority.extend(os.sched_getparam(t.native_id).sched_priority for t in hold)
        time.sleep(1.5 * sim.loss_threshold * robot.spec.cycle_time)  # the scenario: a slow TCP
        stop_move()

    monkeypatch.setattr(robot, "stop_move", slow_stop_move)
    sim.control.reset_counters()
    q0 = robot.read_state().q.copy()
    robot.start_move(CM.JOINT_POSITION, MM.JOINT_POSITION)
    control.control(robot, lambda state, dt: MotionFinished(q0), priority=PRIO)
    assert errors(sim) == []
    assert sim.control.status()["counters"]["longest_miss_run"] < sim.loss_threshold
    if robot.last_realtime is not None and robot.last_realtime.fifo:
        assert hold_priority == [PRIO]  # the hold runs at the loop's priority, not behind others
    monkeypatch.undo()
    robot.start_move(CM.JOINT_POSITION, MM.JOINT_POSITION)  # refused after a reflex
    control.control(robot, lambda state, dt: MotionFinished(q0), priority=PRIO)
    assert errors(sim) == []


def test_short_loss_burst_is_survived(sim, robot):
    q0 = robot.read_state().q.copy()
    calls = [0]

    def hold(state, dt):
        calls[0] += 1
        if calls[0] == 200:
            sim.control.loss_burst(sim.loss_threshold // 2, direction="command")
        return MotionFinished(q0) if calls[0] > 800 else q0

    robot.start_move(CM.JOINT_POSITION, MM.JOINT_POSITION)
    control.control(robot, hold, priority=PRIO)
    assert errors(sim) == []


def test_a_host_that_freezes_the_loop_with_the_simulator_loses_no_link(sim, robot):
    """A host that halts this process and the simulator together (a stalled virtual machine)
    leaves a gap in wall time with no state in it, which no link lost: the motion goes on, and
    the link counts as lost only after lost_timeout of waits that found nothing (a CI run's
    switch_controller saw its motion ended as "no RobotState for 100 ms" after such a stall).
    Here this process resumes 20 ms before the simulator."""
    sim.control.set_hiccups(every_ms=0)
    q0 = robot.read_state().q.copy()
    calls = [0]
    me, it = os.getpid(), sim.pid

    def hold(state, dt):
        calls[0] += 1
        if calls[0] == 200:
            subprocess.Popen(["sh", "-c", f"kill -STOP {it} {me}; sleep 0.3; kill -CONT {me}; "
                              f"sleep 0.02; kill -CONT {it}"])
        return MotionFinished(q0) if calls[0] > 600 else q0

    t0 = time.monotonic()
    robot.start_move(CM.JOINT_POSITION, MM.JOINT_POSITION)
    control.control(robot, hold, priority=PRIO)
    assert time.monotonic() - t0 > 0.3  # the freeze happened during the motion
    assert errors(sim) == []
    assert robot.last_loop.stats.resends >= 10  # the waits while the simulator was still halted


@pytest.mark.host_timing  # running ahead takes a host that runs this process in time
def test_a_callback_that_reads_no_state_runs_ahead_through_stalls(sim, robot):
    """control(reads_state=False): each output is computed and shaped a cycle ahead. Through
    the stream's stalls (lost states) the time is made up by a second call, so the arm follows
    the trajectory in time and ends where it does, with no reflex, under both policies."""
    q0 = robot.read_state().q.copy()
    amp = np.linspace(0.05, 0.15, robot.spec.n)
    clock = [0.0]

    def wave(state, dt):  # 1 s from q0 to q0 + 2 amp, rest to rest in velocity
        clock[0] += dt
        q = q0 + amp * (1 - math.cos(math.pi * min(clock[0], 1.0)))
        return MotionFinished(q) if clock[0] >= 1.0 else q

    robot.start_move(CM.JOINT_POSITION, MM.JOINT_POSITION)
    control.control(robot, wave, priority=PRIO, reads_state=False)
    stats = robot.last_loop.stats
    assert errors(sim) == []
    assert stats.ahead >= 0.8 * stats.count, stats.summary()
    assert stats.resends >= 2  # the stalls happened during the motion
    wait_settled(robot, q0 + 2 * amp, 2e-3)


def test_a_slow_start_makes_no_step_over_the_states_it_passed_over(sim, robot):
    """States that queued while the controller's start() ran are passed over and the motion
    starts after the newest: the first answers are one cycle each (computed ahead), not one
    step over the time start() took (which sent the first three cycles of a process's first
    motion through the shaper's general path: 0.5 ms, its p99.9 in a short run)."""
    sim.control.set_hiccups(every_ms=0)  # no stall of the stream on top of the slow start
    q0 = robot.read_state().q.copy()

    class SlowStart(Controller):
        name = "slow start"
        reads_state = False

        def __init__(self) -> None:
            self.dts: list[float] = []

        def start(self, state) -> None:
            time.sleep(0.02)  # 20 states queue meanwhile

        def update(self, state, dt):
            self.dts.append(dt)
            return MotionFinished(q0) if len(self.dts) > 100 else q0

    c = SlowStart()
    robot.start_move(CM.JOINT_POSITION, MM.JOINT_POSITION)
    control.run_controller(robot, c, priority=PRIO)
    cycle = robot.spec.cycle_time
    assert errors(sim) == []
    assert sum(c.dts[:2]) < 10 * cycle, c.dts[:3]  # 21 cycles when the 20 counted as steps
    assert robot.last_loop.stats.ahead > 0


@pytest.mark.parametrize("spin_low", [False, True])
def test_a_spinning_loop_answers_at_its_own_priority(sim, robot, spin_low):
    """A spinning loop (with LoopConfig.spin_low at the lowest real-time priority,
    scheduling.SpinPriority) runs a callback that reads the state, like the rest of the cycle,
    at the loop's own priority: both ways."""
    q0 = robot.read_state().q.copy()
    seen = []

    def hold(state, dt):
        seen.append(os.sched_getparam(0).sched_priority)
        return MotionFinished(q0) if len(seen) > 300 else q0

    robot.start_move(CM.JOINT_POSITION, MM.JOINT_POSITION)
    control.control(robot, hold, config=LoopConfig(spin_low=spin_low), priority=PRIO)
    if robot.last_realtime is None or not robot.last_realtime.fifo:
        pytest.skip("SCHED_FIFO is not granted here")
    assert robot.last_loop.spinning, "no spin slot: another loop on this machine holds it"
    assert set(seen) == {PRIO}
    assert errors(sim) == []


def test_the_collectors_full_pass_runs_before_the_loop_is_raised_to_realtime(sim, robot):
    """control() collects once before its cycles (gc_paused): at the caller's priority, not at
    SCHED_FIFO, where its 10-12 ms would hold a core from every other loop and simulator on it;
    none runs while the loop is real-time. (gc.callbacks sees every full collection.)"""
    q0 = robot.read_state().q.copy()
    full: list[int] = []

    def seen(phase, info):
        if phase == "start" and info["generation"] == 2:
            full.append(os.sched_getscheduler(0))

    robot.start_move(CM.JOINT_POSITION, MM.JOINT_POSITION)
    gc.callbacks.append(seen)
    try:
        control.control(robot, lambda state, dt: MotionFinished(q0), priority=PRIO)
    finally:
        gc.callbacks.remove(seen)
    if robot.last_realtime is None or not robot.last_realtime.fifo:
        pytest.skip("SCHED_FIFO is not granted here")
    assert full and set(full) == {os.SCHED_OTHER}, full
    assert errors(sim) == []


@pytest.mark.host_timing  # a client stalled mid-move: the path leaves the line (2.4 mm, CI)
def test_move_l_straight_line(sim, robot):
    model = RobotModel(robot.spec)
    s = robot.read_state()
    start = s.toolTobase_pos_m.copy()
    goal = start.copy()
    goal[:3, 3] += [0.05, -0.04, 0.03]
    seen = []
    orig = MoveCartesian.update

    def spy(self, state, dt):
        seen.append(state.toolTobase_pos_m[:3, 3].copy())
        return orig(self, state, dt)

    MoveCartesian.update = spy
    try:
        control.move_l(robot, goal, speed_factor=0.5, priority=PRIO)
    finally:
        MoveCartesian.update = orig
    end = wait_position(robot, goal, 1e-3)
    np.testing.assert_allclose(end.toolTobase_pos_m[:3, 3], goal[:3, 3], atol=1e-3)
    np.testing.assert_allclose(model.pose_error(goal, end.toolTobase_pos_m)[3:], 0, atol=5e-3)
    # The measured path stays near the straight line (the servo lags but does not wander).
    p = np.array(seen)
    d = goal[:3, 3] - start[:3, 3]
    u = d / np.linalg.norm(d)
    off = p - start[:3, 3]
    dev = np.linalg.norm(off - np.outer(off @ u, u), axis=1)
    assert dev.max() < 2e-3
    assert errors(sim) == []


@pytest.mark.host_timing  # a client the host stalls over 20 ms trips a reflex (note, issue 14)
@pytest.mark.parametrize("model", MODELS)
def test_move_l_all_models(model):
    with SimProcess(model, extra_args=SIM_ARGS, loss_threshold=LOSS_THRESHOLD) as sim, \
            connect_robot(sim) as robot:
        goal = robot.read_state().toolTobase_pos_m.copy()
        goal[:3, 3] += [-0.04, 0.03, 0.05]
        control.move_l(robot, goal, speed_factor=0.5, priority=PRIO)
        wait_position(robot, goal, 1e-3)
        assert errors(sim) == []


def test_cartesian_impedance_reaches_goal_and_pushes(sim, robot):
    """Equilibrium pose 3 cm away: the spring pulls the TCP there; a desired wrench shifts it."""
    robot.set_cartesian_impedance(robot.spec.cartesian_impedance_max)
    start = robot.read_state().toolTobase_pos_m.copy()
    goal = start.copy()
    goal[0, 3] += 0.03
    gen = CartesianMotionGenerator(robot.spec, 0.3, goal)
    positions = []

    class Imp(control.Controller):
        kind = OutputKind.CARTESIAN

        def start(self, state):
            gen.start(state.toolTobase_pos_m.copy())
            self.n = 0

        def update(self, state, dt):
            pose, done = gen.step()
            self.n += done
            positions.append(state.toolTobase_pos_m[:3, 3].copy())
            return MotionFinished(pose) if self.n > 800 else pose

    robot.start_move(CM.CARTESIAN_IMPEDANCE, MM.CARTESIAN_POSITION)
    control.run_controller(robot, Imp(), priority=PRIO)
    assert errors(sim) == []
    # a stiff Cartesian spring (3000 N/m), gravity compensated: within 5 mm of the equilibrium
    assert abs(positions[-1][0] - goal[0, 3]) < 5e-3
    assert abs(positions[-1][0] - start[0, 3]) > 0.02


def test_joint_impedance_reaches_goal(sim, robot):
    robot.set_joint_impedance(robot.spec.joint_impedance_max)
    q0 = robot.read_state().q.copy()
    goal = q0.copy()
    goal[0] += 0.2
    robot.start_move(CM.JOINT_IMPEDANCE, MM.JOINT_POSITION)
    gen = JointMotionGenerator(robot.spec, 0.5, goal)

    class Imp(control.Controller):
        kind = OutputKind.JOINT

        def start(self, state):
            gen.start(state.q.copy())
            self.n = 0

        def update(self, state, dt):
            q, done = gen.step()
            self.n += done
            return MotionFinished(q) if self.n > 500 else q

    control.run_controller(robot, Imp(), priority=PRIO)
    q = wait_settled(robot, goal, 5e-3)
    assert abs(q[0] - goal[0]) < 5e-3  # stiff spring, gravity compensated: small error
    assert errors(sim) == []


def test_torque_mode_holds_with_zero_torque(sim, robot):
    """Zero commanded torque on top of the robot's gravity compensation: the arm floats."""
    q0 = robot.read_state().q.copy()
    n = robot.spec.n
    k = [0]

    def zero(state, dt):
        k[0] += 1
        return MotionFinished(np.zeros(n)) if k[0] > 500 else np.zeros(n)

    robot.start_move(CM.TORQUE, MM.IDLE)
    control.control(robot, zero, priority=PRIO)
    assert np.max(np.abs(robot.read_state().q - q0)) < 0.02
    assert errors(sim) == []


def test_torque_within_limits_is_accepted(sim, robot):
    n = robot.spec.n
    tau = np.zeros(n)
    tau[0] = 2.0  # a small push on joint 1
    k = [0]

    def push(state, dt):
        k[0] += 1
        return MotionFinished(tau) if k[0] > 300 else tau

    robot.start_move(CM.TORQUE, MM.IDLE)
    control.control(robot, push, priority=PRIO)
    assert errors(sim) == []


@pytest.mark.host_timing  # a host stall past the coast at speed ends the motion (LinkGap)
def test_streamer_retargets_smoothly(sim, robot):
    q0 = robot.read_state().q.copy()
    a = q0.copy()
    a[0] += 0.3
    b = q0.copy()
    b[0] -= 0.2
    with control.JointStreamer(robot, speed_factor=0.6, priority=PRIO) as stream:
        stream.set_target(a)
        time.sleep(0.25)  # the scenario: the retarget comes mid-motion
        stream.set_target(b)
        # there, as the simulator measures it (a host that stalls the simulator makes the way
        # take longer in wall time), and holding b a while: it must still be running
        poll_until(lambda: np.max(np.abs(np.array(sim.control.status()["q"]) - b)) < 3e-3,
                   15.0, "the streamed arm at b", interval=0.02)
        time.sleep(0.3)  # the scenario: the streamer holds b
        assert stream.running
    np.testing.assert_allclose(wait_settled(robot, b, 3e-3), b, atol=3e-3)
    assert errors(sim) == []


def test_streamer_refuses_bad_targets(sim, robot):
    stream = control.JointStreamer(robot, priority=PRIO)
    with pytest.raises(ArgumentError, match="has 3 values"):
        stream.set_target([0, 0, 0])
    bad = robot.read_state().q.copy()
    bad[1] = math.radians(150)
    with pytest.raises(ArgumentError, match=r"q\[1\]"):
        stream.set_target(bad)


def _wave_with_a_state_loss(sim, robot, lost: int, config: LoopConfig | None,
                            peak: float = 1.2):
    """Joint 1 on a 2 s cosine, `peak` rad/s at its peak; there `lost` states in a row are lost
    on the way (the simulator coasts 20 cycles without a command, then stops its target)."""
    q0 = robot.read_state().q.copy()
    amp = np.zeros(robot.spec.n)
    amp[0] = peak * 2.0 / math.pi
    clock = [0.0, False]

    def wave(state, dt):
        clock[0] += dt
        if clock[0] >= 1.0 and not clock[1]:
            clock[1] = True
            sim.control.loss_burst(lost, direction="state")
        q = q0 + amp * (1 - math.cos(math.pi * min(clock[0], 2.0) / 2.0))
        return MotionFinished(q) if clock[0] >= 2.0 else q

    robot.start_move(CM.JOINT_POSITION, MM.JOINT_POSITION)
    control.control(robot, wave, config=config, priority=PRIO, reads_state=False)


@pytest.mark.host_timing  # a host stall on top of the gap is another gap
def test_a_gap_past_the_coast_at_speed_ends_the_motion_with_no_reflex(sim, robot):
    """60 states lost at 1.2 rad/s: the loop does not answer after the gap (its answer would be
    a step of about 48 mrad from where the robot's target stopped), says why, and StopMove ends
    the motion; the robot raises nothing. The next test is the same gap with the rule off."""
    from rci_driver.errors import LinkGap

    with pytest.raises(LinkGap, match=r"for \d+ cycles .* coast of 20 cycles .* step of "):
        _wave_with_a_state_loss(sim, robot, 60, None)
    assert errors(sim) == []
    assert wire.RobotMode(robot.read_state().robot_mode) != wire.RobotMode.MOVE


@pytest.mark.host_timing  # a host stall on top of the gap is another gap
def test_without_the_gap_rule_the_same_gap_trips_a_reflex(sim, robot):
    """The negative control of the test above: answering after the gap commands a step."""
    with pytest.raises(ControlError, match="VelocityLimitsViolation"):
        _wave_with_a_state_loss(sim, robot, 60, LoopConfig(max_gap_step=1000.0))


@pytest.mark.host_timing  # a host stall on top of the gap is another gap
def test_a_gap_within_the_coast_or_at_a_crawl_is_ridden_out(sim, robot):
    """15 states lost at 1.2 rad/s (inside the coast), then 60 at 0.05 rad/s (a 2 mrad step):
    both answered where the wave is by then, with no reflex."""
    _wave_with_a_state_loss(sim, robot, 15, None)
    assert errors(sim) == []
    _wave_with_a_state_loss(sim, robot, 60, None, peak=0.05)
    assert errors(sim) == []
