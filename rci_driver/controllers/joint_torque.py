"""joint_torque: streamed joint torques (torque control).

`~/joint_torque/command` — std_msgs/Float64MultiArray, n torques in Nm. In torque mode the robot
adds its own gravity compensation: send only what comes on top (zero torques hold nothing
against a push but do not sag under gravity). Each value must be within the model's tau_max;
the loop's torque shaper also limits the rate of change (dtau_max). When no command arrived for
`command_timeout` s the output ramps to zero, so a dead publisher cannot leave a torque applied.
"""

from __future__ import annotations

import numpy as np

from rci_driver import protocol as wire
from rci_driver.controllers.base import (
    CommandTopic,
    ControllerPlugin,
    ParameterSpec,
    TopicContext,
    joint_vector,
)
from rci_driver.realtime.loop import OutputKind


class JointTorque(ControllerPlugin):
    name = "joint_torque"
    description = "streamed joint torques on top of the robot's gravity compensation"
    controller_mode = wire.ControllerMode.TORQUE
    motion_mode = wire.StartMotionMode.IDLE
    kind = OutputKind.TORQUE
    parameters = {
        "command_timeout": ParameterSpec(float, 0.1, 0.002, 10.0, "zero torque when no command "
                                         "came for this long", unit="s"),
    }

    def __init__(self, spec, params, setpoint) -> None:
        super().__init__(spec, params, setpoint)
        self.timeout = float(params.get("command_timeout", 0.1))
        self.tau = np.zeros(spec.n)
        self.age = 0.0

    def start(self, state) -> None:
        self.tau[:] = 0.0
        self.age = 0.0

    def update(self, state, dt):
        v = self.new_setpoint()
        if v is not None and v.size == self.spec.n:
            self.tau[:] = v
            self.age = 0.0
        else:
            self.age += dt
            if self.age > self.timeout:
                self.tau[:] = 0.0
        return self.tau.copy()

    @classmethod
    def command_topics(cls, ctx: TopicContext) -> list[CommandTopic]:
        from std_msgs.msg import Float64MultiArray

        spec = ctx.spec
        return [CommandTopic(
            Float64MultiArray, f"~/{cls.name}/command",
            lambda m: joint_vector(spec, "data", m.data, -spec.tau_max, spec.tau_max, "Nm"),
            description="n joint torques on top of gravity compensation, Nm")]
