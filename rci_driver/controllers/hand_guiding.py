"""hand_guiding: the arm can be pushed by hand (StartDrag / StopDrag over TCP).

Runs on the robot itself: no 1 kHz loop and no command topic. `space` and `type` are the
StartDrag arguments (joint-space guiding is free only on the controller).
"""

from __future__ import annotations

from rci_driver import protocol as wire
from rci_driver.controllers.base import ControllerPlugin, ParameterSpec


class HandGuiding(ControllerPlugin):
    name = "hand_guiding"
    description = "hand guiding on the robot (StartDrag/StopDrag); no real-time loop"
    controller_mode = None
    kind = None
    realtime = False
    parameters = {
        "space": ParameterSpec(str, "cartesian", description="StartDrag space",
                               choices=("joint", "cartesian")),
        "type": ParameterSpec(str, "free", description="StartDrag type",
                              choices=("translation", "rotation", "free")),
    }

    @classmethod
    def on_start(cls, robot, params: dict) -> None:
        robot.start_drag(wire.DragSpace[params["space"].upper()],
                         wire.DragType[params["type"].upper()])

    @classmethod
    def on_stop(cls, robot, params: dict) -> None:
        robot.stop_drag()

    def update(self, state, dt):  # pragma: no cover - never run in the loop
        raise RuntimeError("hand_guiding has no real-time part")
