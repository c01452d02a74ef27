"""cartesian_pose: streamed TCP pose targets, reached along straight lines, online.

`~/cartesian_pose/command` — geometry_msgs/PoseStamped in the base frame. Position and rotation
(a rotation vector in a chart anchored at the orientation where the target arrived) run through
one 6-DoF online Ruckig with phase synchronisation: from rest the TCP moves on the straight
line and rotates about one axis; a new target mid-move re-plans from the current position,
velocity and acceleration (no jump; the path then blends). Per-axis limits are the Cartesian
limits / sqrt(3) times margin and speed_factor, so the vector norms stay inside them.
7-joint arms: the elbow angle is left free (psi_valid 0).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from ruckig import Result

from rci_driver import protocol as wire
from rci_driver.controllers.base import (
    CommandTopic,
    ControllerPlugin,
    ParameterSpec,
    TopicContext,
    check_frame,
    pose_matrix,
)
from rci_driver.motion import (
    DEFAULT_MARGIN,
    SpeedFactor,
    advance,
    cycles_of,
    make_ruckig,
    set_rest,
)
from rci_driver.realtime.loop import OutputKind


class OnlineCartesianTarget:
    """A streamed TCP goal: set_target(T) at any time; step() gives the next cycle's pose."""

    def __init__(self, spec, speed_factor: float, margin: float = DEFAULT_MARGIN) -> None:
        k = SpeedFactor(speed_factor) * margin / math.sqrt(3.0)
        lim = [np.repeat(np.asarray(x, dtype=float) * k, 3) for x in
               (spec.dp_max, spec.ddp_max, spec.dddp_max)]
        self._otg, self._inp, self._out = make_ruckig(6, spec.cycle_time, *lim)
        self._R = np.eye(3)
        self._pose = np.eye(4)
        self._result = Result.Finished

    def reset(self, pose) -> None:
        T = np.asarray(pose, dtype=float)
        self._R = T[:3, :3].copy()
        set_rest(self._inp, [*T[:3, 3], 0.0, 0.0, 0.0])
        self._otg.reset()
        self._pose = T.copy()
        self._result = Result.Finished

    def set_target(self, pose) -> None:
        T = np.asarray(pose, dtype=float)
        inp = self._inp
        cur = list(inp.current_position)
        # Re-anchor the rotation chart at the current orientation (rates carried over).
        self._R = self._R @ pin.exp3(np.array(cur[3:]))
        inp.current_position = [*cur[:3], 0.0, 0.0, 0.0]
        w = pin.log3(self._R.T @ T[:3, :3])
        inp.target_position = [*T[:3, 3], *w]
        self._result = Result.Working

    def step(self, cycles: int = 1) -> np.ndarray:
        self._result = advance(self._otg, self._inp, self._out, cycles)
        p = self._out.new_position
        T = self._pose
        T[:3, :3] = self._R @ pin.exp3(np.array(p[3:]))
        T[:3, 3] = p[:3]
        return T.copy()

    @property
    def at_target(self) -> bool:
        return self._result == Result.Finished


class CartesianPose(ControllerPlugin):
    name = "cartesian_pose"
    description = "streamed TCP pose targets, straight-line online (Cartesian position mode)"
    controller_mode = wire.ControllerMode.CARTESIAN_POSITION
    motion_mode = wire.StartMotionMode.CARTESIAN_POSITION
    kind = OutputKind.CARTESIAN
    parameters = {
        "speed_factor": ParameterSpec(float, 0.3, SpeedFactor.MIN, SpeedFactor.MAX, "share of the "
                                      "Cartesian velocity, acceleration and jerk limits used to "
                                      "reach targets"),
    }

    def __init__(self, spec, params, setpoint) -> None:
        super().__init__(spec, params, setpoint)
        self.target = OnlineCartesianTarget(spec, params.get("speed_factor", 0.3))

    def start(self, state) -> None:
        self.target.reset(state.toolTobase_pos_m.copy())

    def update(self, state, dt):
        v = self.new_setpoint()
        if v is not None and v.size == 16:
            self.target.set_target(v.reshape(4, 4))
        return self.target.step(cycles_of(dt, self.spec.cycle_time))

    @classmethod
    def pose_topic(cls, ctx: TopicContext, topic: str, what: str) -> CommandTopic:
        from geometry_msgs.msg import PoseStamped

        def convert(m):
            check_frame(m.header, ctx.base_frame)
            return pose_matrix("pose", m.pose.position, m.pose.orientation).ravel()

        return CommandTopic(PoseStamped, topic, convert, description=what)

    @classmethod
    def command_topics(cls, ctx: TopicContext) -> list[CommandTopic]:
        return [cls.pose_topic(ctx, f"~/{cls.name}/command", "TCP pose target in the base frame")]
