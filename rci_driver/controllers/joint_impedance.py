"""joint_impedance: joint targets as joint_position, under the robot's joint impedance control.

The stiffness parameter is sent with SetJointImpedance before StartMove (and again on a hand-over
between two joint_impedance runs). Targets on `~/joint_impedance/command` (Float64MultiArray) or
`~/joint_impedance/joint_state` (JointState), followed online within the limits.
"""

from __future__ import annotations

from rci_driver import protocol as wire
from rci_driver.controllers.base import (
    CommandTopic,
    ParameterSpec,
    TopicContext,
)
from rci_driver.controllers.joint_position import JointPosition


class JointImpedance(JointPosition):
    name = "joint_impedance"
    description = "joint targets under joint impedance control (stiffness sent at start)"
    controller_mode = wire.ControllerMode.JOINT_IMPEDANCE
    motion_mode = wire.StartMotionMode.JOINT_POSITION
    parameters = {
        "speed_factor": JointPosition.parameters["speed_factor"],
        "stiffness": ParameterSpec(list, lambda s: s.joint_impedance_max * 0.5, 0.0,
                                   lambda s: s.joint_impedance_max, "joint stiffness sent with "
                                   "SetJointImpedance", length="n", unit="Nm/rad"),
    }

    @classmethod
    def on_start(cls, robot, params: dict) -> None:
        robot.set_joint_impedance(params["stiffness"])

    @classmethod
    def command_topics(cls, ctx: TopicContext) -> list[CommandTopic]:
        return cls.target_topics(ctx, "joint positions (equilibrium)")
