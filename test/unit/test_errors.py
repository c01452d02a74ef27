"""The client's exception texts: what a user in front of the arm reads."""

from __future__ import annotations

import pytest

from rci_driver import protocol as wire
from rci_driver.errors import ArgumentError, CommandRejected, ControlError, RciError

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("command,status,text", [
    (wire.Command.START_MOVE, 5, "StartMove rejected: invalid argument (status 5)"),
    (wire.Command.SET_DO, 1, "SetDO rejected: command not possible (status 1)"),
    (wire.Command.AUTOMATIC_ERROR_RECOVERY, 2,
     "AutomaticErrorRecovery rejected: manual error recovery required (status 2)"),
    (wire.Command.STOP_MOVE, 9, "StopMove rejected: unknown status 9 (status 9)"),
])
def test_command_rejected_says_the_status_in_words(command, status, text):
    e = CommandRejected(command, status, wire.command_title(command),
                        wire.status_text(command, status))
    assert str(e) == text and isinstance(e, RciError)
    assert e.command is command and e.status == status
    assert e.title == wire.command_title(command) and e.text == wire.status_text(command, status)


def test_command_titles_are_the_vendors():
    assert wire.command_title(wire.Command.GET_DI_STATE) == "GetDIState"
    assert wire.command_title(wire.Command.SET_MOTOR_POWER) == "SetMotorPower"
    assert wire.command_title(int(wire.Command.SET_FC_COOR)) == "SetFcCoor"


def test_argument_error_text():
    e = ArgumentError("q", 4.0, "-3.05..3.05 rad", index=2)
    assert str(e) == "q[2] = 4.0 is out of range; allowed: -3.05..3.05 rad"
    assert isinstance(e, ValueError) and (e.argument, e.index, e.value) == ("q", 2, 4.0)
    shaped = ArgumentError("frame", None, "a 4x4 matrix", detail="has shape (3, 3)")
    assert str(shaped) == "frame has shape (3, 3); allowed: a 4x4 matrix"


def test_control_error_text():
    assert str(ControlError([], message="gave up")) == "gave up"
    assert str(ControlError([])) == "control stopped (no error bit set)"
    assert str(ControlError(["kCollision"], message="move")) == (
        "move: control stopped by the controller: kCollision")
