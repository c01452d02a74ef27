"""The held answer after a motion (realtime/hold.py): what it sends, and when it stops."""

from __future__ import annotations

import numpy as np
import pytest

from rci_driver import protocol as wire
from rci_driver.realtime.hold import HeldAnswer

pytestmark = pytest.mark.unit


class Sent:
    """The link's send, keeping each command as a decoded record."""

    def __init__(self) -> None:
        self.sent: list[np.ndarray] = []

    def send_command(self, rec) -> bool:
        self.sent.append(wire.decode_command(bytes(rec)))
        return True


def records(mode=wire.RobotMode.MOVE):
    state, command = wire.new_state(), wire.new_command()
    state["robot_mode"] = int(mode)
    state["message_id"] = 123456789012
    command["q_c"][:7] = np.linspace(-1.0, 1.0, 7)
    command["message_id"] = 5
    return state, command


def test_a_held_answer_carries_the_states_id_and_the_held_command():
    state, command = records()
    link, held = Sent(), command.copy()
    answer = HeldAnswer(state, command)
    assert answer(link)
    state["message_id"] += 1
    assert answer(link)
    assert [int(c["message_id"]) for c in link.sent] == [123456789012, 123456789013]
    for c in link.sent:
        assert np.array_equal(c["q_c"], held["q_c"])
        assert np.array_equal(c["toolTobase_pos_c"], held["toolTobase_pos_c"])


@pytest.mark.parametrize("why", ["StopMove arrived", "an error bit"])
def test_a_held_answer_stops_once_the_motion_is_closed(why):
    state, command = records(wire.RobotMode.IDLE if why == "StopMove arrived"
                             else wire.RobotMode.MOVE)
    if why == "an error bit":
        state["errors"][19] = 1
    link = Sent()
    assert not HeldAnswer(state, command)(link)
    assert link.sent == []
