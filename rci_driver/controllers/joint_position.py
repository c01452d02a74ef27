"""joint_position: streamed joint targets (and trajectories) followed through OnlineJointTarget.

Topics (relative to the node):
* `~/joint_position/command` — std_msgs/Float64MultiArray (n positions, rad) or
  `~/joint_position/joint_state` — sensor_msgs/JointState (positions by joint name): a new goal;
  the loop moves there time-optimally within the limits scaled by speed_factor, and holds.
* `~/joint_position/trajectory` — trajectory_msgs/JointTrajectory: the node samples the points
  (linear in time between them, at `trajectory_rate`) and streams the samples as goals in time,
  so the arm follows the path; a new trajectory or command replaces the one playing.
"""

from __future__ import annotations

import numpy as np

from rci_driver import protocol as wire
from rci_driver.controllers.base import (
    CommandTopic,
    ControllerPlugin,
    ParameterSpec,
    TopicContext,
    from_joint_state,
    joint_positions,
)
from rci_driver.errors import ArgumentError
from rci_driver.motion import OnlineJointTarget, SpeedFactor, cycles_of
from rci_driver.realtime.loop import OutputKind

MAX_TRAJECTORY_S = 600.0


def sample_trajectory(ctx: TopicContext, msg, rate: float) -> list[tuple[float, np.ndarray]]:
    """JointTrajectory -> [(t, q)] sampled at `rate` Hz, linear in time between points."""
    spec = ctx.spec
    names = list(msg.joint_names)
    if names:
        missing = [n for n in ctx.joint_names if n not in names]
        if missing:
            raise ArgumentError("joint_names", names, ", ".join(ctx.joint_names),
                                problem=f"lacks {', '.join(missing)}")
        order = [names.index(n) for n in ctx.joint_names]
    else:
        order = list(range(spec.n))
    if not msg.points:
        raise ArgumentError("points", [], "at least one point", detail="is empty")
    times, qs = [], []
    for k, p in enumerate(msg.points):
        t = p.time_from_start.sec + p.time_from_start.nanosec * 1e-9
        if len(p.positions) != (len(names) if names else spec.n):
            raise ArgumentError(f"points[{k}].positions", list(p.positions),
                                f"{len(names) or spec.n} values (one per joint name)",
                                detail=f"has {len(p.positions)} values")
        q = joint_positions(spec, f"points[{k}].positions", [p.positions[i] for i in order])
        if times and t <= times[-1]:
            raise ArgumentError(f"points[{k}].time_from_start", t,
                                f"later than points[{k - 1}] ({times[-1]:g} s)",
                                problem="is not increasing")
        if t > MAX_TRAJECTORY_S:
            raise ArgumentError(f"points[{k}].time_from_start", t, f"0..{MAX_TRAJECTORY_S:g} s")
        times.append(t)
        qs.append(q)
    t_s, q_s = np.array(times), np.array(qs)
    grid = np.arange(0.0, t_s[-1], 1.0 / rate)
    out = [(float(t), np.array([np.interp(t, t_s, q_s[:, j]) for j in range(spec.n)]))
           for t in grid if t >= 0.0]
    out.append((float(t_s[-1]), q_s[-1]))
    return out


class JointPosition(ControllerPlugin):
    name = "joint_position"
    description = "streamed joint targets / trajectories, followed online within the limits"
    controller_mode = wire.ControllerMode.JOINT_POSITION
    motion_mode = wire.StartMotionMode.JOINT_POSITION
    kind = OutputKind.JOINT
    reads_state = False  # setpoints and dt only: run a cycle ahead (a setpoint waits <= 1 ms more)
    parameters = {
        "speed_factor": ParameterSpec(float, 0.5, SpeedFactor.MIN, SpeedFactor.MAX, "share of the "
                                      "model's velocity, acceleration and jerk limits used to "
                                      "reach targets"),
        "trajectory_rate": ParameterSpec(float, 100.0, 1.0, 1000.0, "rate at which a "
                                         "JointTrajectory is sampled into targets", unit="Hz"),
    }

    def __init__(self, spec, params, setpoint) -> None:
        super().__init__(spec, params, setpoint)
        self.target = OnlineJointTarget(spec, params.get("speed_factor", 0.5))

    def start(self, state) -> None:
        self.target.reset(state.q.copy())

    def update(self, state, dt):
        v = self.new_setpoint()
        if v is not None and v.size == self.spec.n:
            self.target.set_target(v)
        return self.target.step(cycles_of(dt, self.spec.cycle_time))

    @classmethod
    def target_topics(cls, ctx: TopicContext, what: str) -> list[CommandTopic]:
        """The two ways to send one joint target (`what`: what the positions are), shared by the
        joint-target controllers."""
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        spec, base = ctx.spec, f"~/{cls.name}"
        return [
            CommandTopic(Float64MultiArray, f"{base}/command",
                         lambda m: joint_positions(spec, "data", m.data),
                         description=f"n {what}, rad"),
            CommandTopic(JointState, f"{base}/joint_state",
                         lambda m: from_joint_state(spec, m, ctx.joint_names),
                         description=f"{what} by name, rad"),
        ]

    @classmethod
    def command_topics(cls, ctx: TopicContext) -> list[CommandTopic]:
        from trajectory_msgs.msg import JointTrajectory

        rate = ctx.params.get("trajectory_rate", 100.0)
        return [
            *cls.target_topics(ctx, "joint positions"),
            CommandTopic(JointTrajectory, f"~/{cls.name}/trajectory",
                         lambda m: sample_trajectory(ctx, m, rate),
                         description="a joint path in time, sampled into targets"),
        ]
