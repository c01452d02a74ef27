"""Holding the arm from the end of a motion until the controller has taken StopMove.

The vendor client stops answering when a motion finishes and only then sends StopMove over TCP;
the controller counts every cycle in between as missed. A StopMove that takes longer than the
loss threshold (a busy host, a slow network, a descheduled process) then ends the motion in the
instability reflex (bit 19), and the next StartMove is refused ("reflex aborted"). Answering
each state with the motion's last command - at rest: the loop brought the arm there before it
returned - until StopMove is acknowledged removes that race at no cost.
"""

from __future__ import annotations

import struct
import threading

import numpy as np

from rci_driver import protocol as wire

POLL = 0.005  # s: how long one wait for a state may take (the stop is seen within it)


class HeldAnswer:
    """Answers `state` with the held `command` while the motion is still open on the controller
    (robot_mode MOVE, no error bits); False, sending nothing, once StopMove or a reflex ended it.
    The rule both holds follow: this one (the Python API) and the real-time child's. On the
    records' bytes (StateProbe, struct), as the loop's own cycle: numpy's field reads and
    writes on the cold cache of a halted vCPU made the held answers 55-80 µs (20-30 in the
    loop), the slowest cycles of session 17's demo."""

    _ID = struct.Struct(">Q")

    def __init__(self, state: np.ndarray, command: np.ndarray) -> None:
        """`state`: the record each receive writes into; `command`: the held command (a copy
        of the last one sent, whose message_id this overwrites)."""
        self._probe = wire.StateProbe(state)
        self._command = memoryview(command.reshape(1).view(np.uint8))
        self._id_at = wire.COMMAND_DTYPE.fields["message_id"][1]

    def __call__(self, link) -> bool:
        probe = self._probe
        if probe.robot_mode() != _MOVE or probe.has_errors():
            return False
        self._ID.pack_into(self._command, self._id_at, probe.message_id())
        link.send_command(self._command)
        return True


_MOVE = int(wire.RobotMode.MOVE)


class HoldUntilStopped:
    """`with HoldUntilStopped(robot.udp, loop.command_record): robot.stop_move()`."""

    def __init__(self, link, last_command: np.ndarray) -> None:
        self._link = link
        self._command = np.array(last_command, copy=True)
        self._state = wire.new_state()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rci-hold", daemon=True)

    def __enter__(self) -> HoldUntilStopped:
        self._thread.start()
        return self

    def __exit__(self, *_exc) -> None:
        self._stop.set()
        self._thread.join(1.0)

    def _run(self) -> None:
        link, state = self._link, self._state
        answer = HeldAnswer(state, self._command)
        try:
            while not self._stop.is_set():
                if link.recv_state(state, POLL) and not answer(link):
                    return
        except Exception:  # noqa: BLE001 - a closed link ends the hold; StopMove says the rest
            return
