"""test_raises: holds still, then raises in update() after `after` s (a faulty controller)."""

from __future__ import annotations

from rci_driver import wire
from rci_driver.controllers.base import ControllerPlugin, ParameterSpec
from rci_driver.loop import OutputKind


class Raises(ControllerPlugin):
    name = "test_raises"
    description = "raises in update() after a while (test plugin)"
    controller_mode = wire.ControllerMode.JOINT_POSITION
    motion_mode = wire.StartMotionMode.JOINT_POSITION
    kind = OutputKind.JOINT
    parameters = {"after": ParameterSpec(float, 0.2, 0.0, 10.0, "seconds before it raises",
                                         unit="s")}

    def start(self, state) -> None:
        self.q0 = state.q.copy()
        self.t = 0.0

    def update(self, state, dt):
        self.t += dt
        if self.t > self.params["after"]:
            raise RuntimeError("test_raises: deliberate failure in update()")
        return self.q0
