"""The real-time child process against the simulator: a hand-over that arrives after the
running controller ended by itself is refused with RefusalReason.ENDED (the node then starts the
new controller the ordinary way), never reported as switched onto a loop that no longer runs."""

from __future__ import annotations

import time

import numpy as np

from rci_driver import protocol as wire
from rci_driver.client.robot import Robot
from rci_driver.node.status import StatusReader
from rci_driver.realtime.messages import (
    Ended,
    Event,
    Finished,
    RefusalReason,
    Switched,
    SwitchRefused,
)
from rci_driver.realtime.rtprocess import RealtimeProcess
from rci_driver.sim import SimProcess

MOVE = "rci_driver.controllers.move:MoveJoints"


def wait_event(rtp: RealtimeProcess, kinds, timeout: float = 20.0) -> Event:
    """The first event of one of `kinds` (a type or a union of types)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for e in rtp.events(0.02):
            if isinstance(e, kinds):
                return e
    raise AssertionError(f"no {kinds} event within {timeout} s")


def test_hand_over_after_the_controller_ended_is_refused_as_ended():
    with SimProcess("xMatePro7", extra_args=("--motors-on",)) as sim:
        rtp = RealtimeProcess("xMatePro7", sim.address, sim.port, sim.client_address,
                              sim.client_port, priority=40)
        rtp.start()
        robot = Robot(sim.address, sim.port, model="xMatePro7",
                      state_source=StatusReader(rtp).state)
        try:
            q0 = robot.read_state().q.copy()
            goal = q0 + np.where(np.arange(7) == 0, 0.05, 0.0)
            robot.start_move(wire.ControllerMode.JOINT_POSITION,
                             wire.StartMotionMode.JOINT_POSITION)
            rtp.run_controller(MOVE, {"goal": list(goal), "speed_factor": 0.5})
            ev = wait_event(rtp, Ended)
            assert isinstance(ev, Finished), ev
            # the parent has not sent StopMove yet: the child is holding the finished motion
            rtp.switch_controller(MOVE, {"goal": list(q0), "speed_factor": 0.5})
            reply = wait_event(rtp, Switched | SwitchRefused, timeout=5.0)
            assert isinstance(reply, SwitchRefused), reply
            assert reply.reason is RefusalReason.ENDED, reply
            robot.stop_move()
            # the ordinary way still works afterwards
            robot.start_move(wire.ControllerMode.JOINT_POSITION,
                             wire.StartMotionMode.JOINT_POSITION)
            rtp.run_controller(MOVE, {"goal": list(q0), "speed_factor": 0.5})
            ev = wait_event(rtp, Ended)
            assert isinstance(ev, Finished), ev
            robot.stop_move()
            assert not sim.control.status()["errors"]
        finally:
            robot.close()
            rtp.close()
