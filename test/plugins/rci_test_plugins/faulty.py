"""Faulty controller plugins for the fault tests: each holds still for `after` s, then
misbehaves in one way (a NaN output, the wrong number of joints, an update slower than a cycle).
The loop must hold the last safe command, report the plugin by name, and keep the node up."""

from __future__ import annotations

import time

import numpy as np

from rci_driver import protocol as wire
from rci_driver.controllers.base import ControllerPlugin, ParameterSpec
from rci_driver.realtime.loop import OutputKind


class _Faulty(ControllerPlugin):
    controller_mode = wire.ControllerMode.JOINT_POSITION
    motion_mode = wire.StartMotionMode.JOINT_POSITION
    kind = OutputKind.JOINT
    parameters = {"after": ParameterSpec(float, 0.2, 0.0, 10.0, "seconds of good output first",
                                         unit="s")}

    def start(self, state) -> None:
        self.q0 = state.q.copy()
        self.t = 0.0

    def update(self, state, dt):
        self.t += dt
        return self.fault() if self.t > self.params["after"] else self.q0

    def fault(self):
        raise NotImplementedError


class ReturnsNan(_Faulty):
    name = "test_nan"
    description = "returns NaN after a while (test plugin)"

    def fault(self):
        return np.full_like(self.q0, np.nan)


class WrongLength(_Faulty):
    name = "test_short"
    description = "returns two joints too few after a while (test plugin)"

    def fault(self):
        return self.q0[:-2]


class TooSlow(_Faulty):
    name = "test_slow"
    description = "takes 3 ms per update after a while, longer than a cycle (test plugin)"

    def fault(self):
        time.sleep(0.003)
        return self.q0
