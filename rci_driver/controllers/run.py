"""Running motions on a Robot: the SDK-style `control(callback)`, `move_j`/`move_l`, and a
streaming target that another thread may change at any time.

Each runs the real-time loop (loop.py) in the calling thread (or, for JointStreamer, a thread of
its own) with SCHED_FIFO when the OS grants it and the garbage collector paused.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np

from rci_driver import protocol as wire
from rci_driver.controllers.move import MoveCartesian, MoveJoints
from rci_driver.errors import ArgumentError, RciError
from rci_driver.motion import (
    OnlineJointTarget,
    cycles_of,
    plan_cartesian_move,
    plan_joint_move,
)
from rci_driver.realtime.hold import HoldUntilStopped
from rci_driver.realtime.loop import (
    KIND_OF_CONTROLLER,
    CallbackController,
    Controller,
    LoopConfig,
    OutputKind,
    RealtimeLoop,
)
from rci_driver.scheduling import RealtimeStatus, gc_paused, make_normal, make_realtime

DEFAULT_PRIORITY = 80


def loop_config_for(robot, config: LoopConfig | None = None) -> LoopConfig:
    """The loop configuration with the robot's soft joint limits (set_joint_limit) applied."""
    config = config or LoopConfig()
    limits = robot.joint_limits
    if limits.auto_limit:
        config.shaping.q_min = np.asarray(limits.lower, dtype=float)
        config.shaping.q_max = np.asarray(limits.upper, dtype=float)
    return config


def run_controller(robot, controller: Controller, config: LoopConfig | None = None,
                   priority: int = DEFAULT_PRIORITY) -> wire.RobotState:
    """Run one motion (start_move must have been called), then StopMove. Raises ControlError."""
    loop = RealtimeLoop(robot.udp, robot.spec, loop_config_for(robot, config))
    robot.last_loop = loop
    with gc_paused():  # its full pass at the caller's priority, before the raise
        robot.last_realtime = make_realtime(priority) if priority else None
        try:
            final = loop.run(controller)
            # no missed cycles before StopMove: the hold's thread is made at the loop's
            # priority (a thread inherits it), since at normal priority a busy core delays it
            with HoldUntilStopped(robot.udp, loop.command_record):
                robot.stop_move()
        except BaseException:
            try:
                robot.stop_move()
            except RciError:
                pass
            raise
        finally:
            if priority:
                make_normal()
    return final


def control(robot, callback: Callable, kind: OutputKind | None = None,
            config: LoopConfig | None = None, priority: int = DEFAULT_PRIORITY,
            reads_state: bool = True) -> wire.RobotState:
    """The SDK's Control(callback): `callback(state, dt)` -> output or MotionFinished(output).

    The output kind follows the controller mode that start_move set (joint positions, a pose or
    a realtime.loop.CartesianTarget (pose, elbow angle), or torques) unless `kind` says
    otherwise. reads_state=False: the callback's joint output depends on dt alone, not on the
    state (a trajectory in time); the loop then calls it a cycle ahead, with the previous state,
    and answers each state with only the send (Controller.reads_state).
    """
    if kind is None:
        mode = wire.ControllerMode(robot.read_state().controller_mode)
        kind = KIND_OF_CONTROLLER.get(mode)
        if kind is None:
            raise RciError(f"control(): the controller mode is {mode.name}; call start_move first")
    return run_controller(robot, CallbackController(callback, kind, reads_state=reads_state),
                          config, priority)


def move_j(robot, q_goal, speed_factor: float = 0.2, config: LoopConfig | None = None,
           priority: int = DEFAULT_PRIORITY) -> wire.RobotState:
    """Joint move to q_goal, all joints synchronised (the SDK's MOVEJ / JointMotionGenerator),
    slowed where needed so that the TCP stays inside the Cartesian velocity limit."""
    plan = plan_joint_move(robot.model, robot.read_state().q.copy(), q_goal, speed_factor)
    mover = MoveJoints(robot.spec, MoveJoints.params_of(plan), None)
    robot.start_move(mover.controller_mode, mover.motion_mode)
    return run_controller(robot, mover, config, priority)


def move_l(robot, pose_goal, speed_factor: float = 0.2, psi: float | None = None,
           config: LoopConfig | None = None, priority: int = DEFAULT_PRIORITY) -> wire.RobotState:
    """Straight-line TCP move to pose_goal (4x4 in base); 7-joint arms keep their elbow angle
    unless `psi` is given. Slowed where the joints would otherwise exceed their limits."""
    state = robot.read_state()
    if psi is None and robot.spec.has_elbow:
        psi = float(state.psi_m)
    plan = plan_cartesian_move(robot.model, state.q.copy(), pose_goal, speed_factor, psi)
    mover = MoveCartesian(robot.spec, MoveCartesian.params_of(plan), None)
    robot.start_move(mover.controller_mode, mover.motion_mode)
    return run_controller(robot, mover, config, priority)


class _StreamedJoints(Controller):
    name = "joint_streamer"
    kind = OutputKind.JOINT
    reads_state = False  # targets and dt only: run a cycle ahead (a target waits <= 1 ms more)

    def __init__(self, target: OnlineJointTarget, streamer: JointStreamer) -> None:
        self.target = target
        self.streamer = streamer
        self._seen = None

    def start(self, state):
        self.target.reset(state.q.copy())

    def update(self, state, dt):
        goal = self.streamer._goal  # swapped atomically by set_target; no lock on the hot path
        if goal is not self._seen:
            self._seen = goal
            if goal is not None:
                self.target.set_target(goal)
        return self.target.step(cycles_of(dt, self.target.cycle_time))


class JointStreamer:
    """Stream joint targets: `set_target(q)` from any thread; the loop moves there smoothly
    (Ruckig online retargeting, within the limits scaled by speed_factor) and holds."""

    def __init__(self, robot, speed_factor: float = 0.5,
                 controller_mode: wire.ControllerMode = wire.ControllerMode.JOINT_POSITION,
                 config: LoopConfig | None = None, priority: int = DEFAULT_PRIORITY) -> None:
        if controller_mode not in (wire.ControllerMode.JOINT_POSITION,
                                   wire.ControllerMode.JOINT_IMPEDANCE):
            raise ArgumentError("controller_mode", controller_mode,
                                "JOINT_POSITION or JOINT_IMPEDANCE")
        self.robot = robot
        self.controller_mode = controller_mode
        self.config = config
        self.priority = priority
        self._goal: np.ndarray | None = None
        self._controller = _StreamedJoints(OnlineJointTarget(robot.spec, speed_factor), self)
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.loop: RealtimeLoop | None = None
        self.realtime: RealtimeStatus | None = None
        self._started = threading.Event()

    def set_target(self, q) -> None:
        q = np.array(q, dtype=float)
        spec = self.robot.spec
        if q.shape != (spec.n,):
            raise ArgumentError("q", q.tolist(), f"{spec.n} joint positions (rad)",
                                problem=f"has {q.size} values")
        for i in range(spec.n):
            if not np.isfinite(q[i]) or not spec.q_min[i] <= q[i] <= spec.q_max[i]:
                allowed = f"[{spec.q_min[i]:.4f}, {spec.q_max[i]:.4f}] rad"
                raise ArgumentError("q", float(q[i]), allowed, index=i)
        self._goal = q

    def start(self) -> JointStreamer:
        self.robot.start_move(self.controller_mode, wire.StartMotionMode.JOINT_POSITION)
        self._thread = threading.Thread(target=self._run, name="rci-loop", daemon=True)
        self._thread.start()
        self._started.wait(2.0)
        return self

    def _run(self) -> None:
        self.loop = RealtimeLoop(self.robot.udp, self.robot.spec,
                                 loop_config_for(self.robot, self.config))
        with gc_paused():  # its full pass at normal priority, before the raise
            self.realtime = make_realtime(self.priority) if self.priority else None
            self._started.set()
            try:
                self.loop.run(self._controller)
            except BaseException as e:  # noqa: BLE001 - handed to the caller in stop()
                self.error = e

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self) -> None:
        """Bring the arm to rest, end the motion (StopMove), and raise what stopped it, if any."""
        if self.loop is not None:
            self.loop.stop_requested = True
        if self._thread is not None:
            self._thread.join(5.0)
        try:
            if self.error is None and self.loop is not None and not self.running:  # at rest: hold
                with HoldUntilStopped(self.robot.udp, self.loop.command_record):
                    self.robot.stop_move()
            else:
                self.robot.stop_move()
        except RciError:
            if self.error is None:
                raise
        if self.error is not None:
            raise self.error

    def __enter__(self) -> JointStreamer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
