"""What the real-time loop runs each cycle: the Controller interface, its output kinds and the
wrapper that ends a motion. Controllers (controllers/, the Python API's callbacks) implement it;
the loop only calls it.
"""

from __future__ import annotations

from collections.abc import Callable
from enum import Enum
from typing import NamedTuple

import numpy as np

from rci_driver import protocol as wire


class OutputKind(Enum):
    JOINT = "joint"  # n joint positions (joint position and joint impedance control)
    CARTESIAN = "cartesian"  # a 4x4 TCP pose, or a CartesianTarget (pose and elbow angle)
    TORQUE = "torque"  # n joint torques on top of the robot's gravity compensation


KIND_OF_CONTROLLER = {
    wire.ControllerMode.JOINT_POSITION: OutputKind.JOINT,
    wire.ControllerMode.JOINT_IMPEDANCE: OutputKind.JOINT,
    wire.ControllerMode.CARTESIAN_POSITION: OutputKind.CARTESIAN,
    wire.ControllerMode.CARTESIAN_IMPEDANCE: OutputKind.CARTESIAN,
    wire.ControllerMode.TORQUE: OutputKind.TORQUE,
}


class MotionFinished:
    """Wrap a callback's last output to end the motion (the SDK's MotionFinished)."""

    __slots__ = ("output",)

    def __init__(self, output) -> None:
        self.output = output


class CartesianTarget(NamedTuple):
    """A Cartesian output that also commands the elbow angle of a 7-joint arm: `pose` (4x4 TCP
    pose in base) and `elbow` (rad, -pi..pi; None: free, the robot keeps its own). A bare 4x4
    pose is the same as CartesianTarget(pose)."""

    pose: np.ndarray
    elbow: float | None = None


class Controller:
    """What the loop runs each cycle. Subclass, or use `CallbackController` for a function.

    `update` returns joint positions (n), a 4x4 pose or a CartesianTarget, or joint torques (n),
    by `kind`; or MotionFinished(output) to end the motion.

    `reads_state = False` declares that update's output depends on dt alone (a trajectory in
    time), not on the state it is given. The loop then calls it one cycle ahead, right after
    the previous send, with the previous state, and shapes its joint output then: once the
    state arrives only the send is left. Lost states are made up by a second call with the
    rest of dt (the calls' dts add up to the time between the states answered, as always).
    """

    name = "controller"
    kind = OutputKind.JOINT
    reads_state = True

    def start(self, state: wire.RobotState) -> None:
        """Called once before the first update, with the state before the first it answers
        (the first update's dt is the time since this state; states that queued while start
        ran are passed over and the motion starts after the newest of them)."""

    def update(self, state: wire.RobotState, dt: float):
        raise NotImplementedError


class CallbackController(Controller):
    """A plain function `callback(state, dt) -> output` as a Controller."""

    def __init__(self, callback: Callable, kind: OutputKind, name: str = "callback",
                 reads_state: bool = True) -> None:
        self.callback = callback
        self.kind = kind
        self.name = name
        self.reads_state = reads_state

    def update(self, state, dt):
        return self.callback(state, dt)
