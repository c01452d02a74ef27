"""test_sine: joint 1 swings by `amplitude` rad around where it started (joint position mode,
the same StartMove modes as joint_position, so switching between them is a hand-over)."""

from __future__ import annotations

import math

from rci_driver import protocol as wire
from rci_driver.controllers.base import ControllerPlugin, ParameterSpec
from rci_driver.realtime.loop import OutputKind


class Sine(ControllerPlugin):
    name = "test_sine"
    description = "joint 1 swings sinusoidally (test plugin)"
    controller_mode = wire.ControllerMode.JOINT_POSITION
    motion_mode = wire.StartMotionMode.JOINT_POSITION
    kind = OutputKind.JOINT
    parameters = {
        "amplitude": ParameterSpec(float, 0.05, 0.0, 0.2, "swing of joint 1", unit="rad"),
        "period": ParameterSpec(float, 2.0, 0.5, 20.0, "period of the swing", unit="s"),
    }

    def start(self, state) -> None:
        self.q0 = state.q.copy()
        self.t = 0.0

    def update(self, state, dt):
        self.t += dt
        q = self.q0.copy()
        w = 2.0 * math.pi / self.params["period"]
        q[0] += self.params["amplitude"] * (1.0 - math.cos(w * self.t)) / 2.0
        return q
