"""What runs in the 1 kHz loop: the controller plugins (base.py holds the contract, one module per
built-in, registry.py finds them: entry-point group `rci_driver.controllers`) and run.py, the
Python API's motions (`rci_driver.control`: control(callback), move_j, move_l, JointStreamer).

Imports the layers below it (realtime, client, shaping, motion, kinematics, protocol, bottom). No
rclpy here: the real-time process imports these modules too."""

from rci_driver.controllers.base import CommandTopic, ControllerPlugin, ParameterSpec, TopicContext

__all__ = ["CommandTopic", "ControllerPlugin", "ParameterSpec", "TopicContext"]
