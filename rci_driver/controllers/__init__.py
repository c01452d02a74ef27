"""Controller plugins: base.py holds the contract, one module per built-in, registry.py finds
them (entry-point group `rci_driver.controllers`). No rclpy here: the real-time process imports
these modules too."""

from rci_driver.controllers.base import CommandTopic, ControllerPlugin, ParameterSpec, TopicContext

__all__ = ["CommandTopic", "ControllerPlugin", "ParameterSpec", "TopicContext"]
