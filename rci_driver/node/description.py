"""robot_description as robot_state_publisher offers it: the node parameter `robot_description`
and the latched topic `robot_description` (std_msgs/String, depth 1, reliable, transient local),
both the URDF of rci_driver.description for the driver's model, prefix, tool and payload.

The tool (SetCoor) and payload (SetLoad) live in the Robot's model (robot.model, set by
Robot.set_coor / set_load whoever calls them: services, at_connect). The model tells its
listeners of each change (RobotModel.on_change); this one triggers a guard condition, so the
executor, in its own thread, regenerates the URDF and, when it differs, sets and re-publishes
it. A timer polling for it cost the executor an iteration (~1.4 ms of Python over the node's
entities) ten times a second.
The parameter is the driver's output: set from outside, it is refused (`refusal`).
"""

from __future__ import annotations

from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.parameter import Parameter
from std_msgs.msg import String

from rci_driver.description import urdf
from rci_driver.description.urdf import check_prefix
from rci_driver.node.params import ConfigError

PARAMETER = "robot_description"


class DescriptionPublisher:
    def __init__(self, node, spec, prefix: str, model, qos, create_publisher=None) -> None:
        """model: the RobotModel whose flange_T_tcp and load the controller has (robot.model)."""
        self.node = node
        self.spec = spec
        self.prefix = prefix
        self.model = model
        try:
            check_prefix(prefix)
        except ValueError as e:  # a bad parameter: exit status 2, naming it
            raise ConfigError(f"parameter joint_prefix: {e}") from None
        self.text = self._build()
        self._setting: str | None = None
        node.declare_parameter(PARAMETER, self.text, ParameterDescriptor(
            type=ParameterType.PARAMETER_STRING,
            description="URDF of the arm (generated from config/robots, the tool and the payload;"
                        " read only)"))
        create = create_publisher or node.create_publisher
        self.pub = create(String, "robot_description", qos)
        self.published = 0
        self._publish()
        self._guard = node.create_guard_condition(self.check)
        model.on_change.append(self._guard.trigger)

    def _build(self) -> str:
        return urdf(self.spec, self.prefix, self.model.flange_T_tcp, self.model.load)

    def _publish(self) -> None:
        self.pub.publish(String(data=self.text))
        self.published += 1

    def refusal(self, value) -> str | None:
        """Why a set of the parameter is refused (None: it is this publisher's own update)."""
        if self._setting is not None and value == self._setting:
            return None
        return (f"{PARAMETER} is generated from config/robots/{self.spec.model}.yaml, the tool "
                "and the payload; change those (set_tcp, set_load) instead")

    def check(self) -> None:
        """After a change of the tool or the payload: regenerate, set and re-publish."""
        text = self._build()
        if text == self.text:
            return
        self._setting = text
        try:
            result = self.node.set_parameters([Parameter(PARAMETER, value=text)])[0]
        finally:
            self._setting = None
        if not result.successful:
            self.node.get_logger().error(f"{PARAMETER} not updated: {result.reason}")
        self.text = text
        self._publish()

    def close(self) -> None:
        if self._guard.trigger in self.model.on_change:
            self.model.on_change.remove(self._guard.trigger)
        self.node.destroy_guard_condition(self._guard)
