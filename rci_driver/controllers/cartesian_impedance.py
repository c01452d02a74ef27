"""cartesian_impedance: an equilibrium pose under the robot's Cartesian impedance control, plus a
desired wrench.

* `~/cartesian_impedance/command` — geometry_msgs/PoseStamped: the equilibrium pose (base frame),
  reached online along straight lines as in cartesian_pose;
* `~/cartesian_impedance/wrench` — geometry_msgs/WrenchStamped: the wrench to apply, in the
  force-control frame (set_force_control_frame), sent with SetCartImpDesiredTau over TCP.
`stiffness` (SetCartesianImpedance) and `wrench` (SetCartImpDesiredTau) are sent at start.
"""

from __future__ import annotations

from rci_driver import protocol as wire
from rci_driver.client import validate
from rci_driver.controllers.base import CommandTopic, ParameterSpec, TopicContext
from rci_driver.controllers.cartesian_pose import CartesianPose


class CartesianImpedance(CartesianPose):
    name = "cartesian_impedance"
    description = "equilibrium pose under Cartesian impedance control, plus a desired wrench"
    controller_mode = wire.ControllerMode.CARTESIAN_IMPEDANCE
    motion_mode = wire.StartMotionMode.CARTESIAN_POSITION
    parameters = {
        "speed_factor": CartesianPose.parameters["speed_factor"],
        "stiffness": ParameterSpec(list, lambda s: s.cartesian_impedance_max * 0.5, 0.0,
                                   lambda s: s.cartesian_impedance_max, "Cartesian stiffness "
                                   "sent with SetCartesianImpedance", length=6,
                                   unit="N/m x3, Nm/rad x3"),
        "wrench": ParameterSpec(list, [0.0] * 6, lambda s: -s.wrench_max, lambda s: s.wrench_max,
                                "desired wrench sent with SetCartImpDesiredTau at start",
                                length=6, unit="N x3, Nm x3"),
    }

    @classmethod
    def on_start(cls, robot, params: dict) -> None:
        robot.set_cartesian_impedance(params["stiffness"])
        robot.set_cart_imp_desired_tau(params["wrench"])

    @classmethod
    def command_topics(cls, ctx: TopicContext) -> list[CommandTopic]:
        from geometry_msgs.msg import WrenchStamped

        spec = ctx.spec

        def apply(robot, m) -> None:
            f, t = m.wrench.force, m.wrench.torque
            w = validate.wrench(spec, [f.x, f.y, f.z, t.x, t.y, t.z])
            robot.set_cart_imp_desired_tau(w)

        return [
            cls.pose_topic(ctx, f"~/{cls.name}/command", "equilibrium TCP pose, base frame"),
            CommandTopic(WrenchStamped, f"~/{cls.name}/wrench", apply=apply,
                         description="desired wrench in the force-control frame (TCP)"),
        ]
