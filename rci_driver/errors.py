"""The client's exceptions: one base class, and one subclass per way a call can fail.

Every message says what to look at (the argument and its range, the controller's status in
words, the address that did not answer), because a robot driver's user is usually in front of
the arm, not the code.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import IntEnum


class RciError(Exception):
    """Base class of every error raised by the RCI client."""


class ArgumentError(RciError, ValueError):
    """A command argument refused before anything was sent (the vendor client would clamp it).

    `argument` names the parameter, `index` the element (None for a scalar or the whole value),
    `value` the offending value, `allowed` the allowed range or values in words.
    """

    def __init__(self, argument: str, value, allowed: str, index: int | None = None,
                 problem: str = "is out of range", detail: str | None = None) -> None:
        self.argument = argument
        self.index = index
        self.value = value
        self.allowed = allowed
        where = argument if index is None else f"{argument}[{index}]"
        # `detail` replaces "= value problem" where the value itself says little (a shape, ...)
        self.problem = detail if detail is not None else f"= {value!r} {problem}"
        super().__init__(f"{where} {self.problem}; allowed: {allowed}")


class CommandRejected(RciError):
    """The controller answered a command with a failure status.

    `command` is the protocol's Command, `title` its vendor name ('StartMove') and `text` what
    the status means: the protocol layer knows both (protocol.command_title, status_text), this
    bottom module does not.
    """

    def __init__(self, command: IntEnum, status: int, title: str, text: str) -> None:
        self.command = command
        self.status = int(status)
        self.title = title
        self.text = text
        super().__init__(f"{title} rejected: {text} (status {self.status})")


class CommandTimeout(RciError):
    """No reply (or no expected state) arrived in time; the connection may still be usable."""


class NotConnected(RciError):
    """The controller is not reachable: no TCP connection (a lost one is closed), or no state
    stream on UDP."""


class ProtocolError(RciError):
    """The controller sent bytes that are not valid RCI (the TCP stream cannot be trusted after)."""


class ControlError(RciError):
    """Real-time control stopped: the controller reported error bits (or the loop gave up).

    `error_bits` are the vendor's names of the set bits; `log` holds the last states
    and commands before the error (the real-time loop fills it, up to 50 of each), for post-mortem.
    """

    def __init__(self, error_bits: Sequence[str], log: Sequence = (), message: str = "") -> None:
        self.error_bits = list(error_bits)
        self.log = list(log)
        if self.error_bits:
            text = "control stopped by the controller: " + ", ".join(self.error_bits)
            text = f"{message}: {text}" if message else text
        else:
            text = message or "control stopped (no error bit set)"
        super().__init__(text)


class MotionEnded(ControlError):
    """The robot left MOVE during control without an error bit (e.g. motors off from outside)."""


class LinkGap(ControlError):
    """A gap in the commands longer than the robot coasts through (LoopConfig.coast_cycles: the
    host stalled the loop, or states were lost), at a speed at which the answer would be a step
    over LoopConfig.max_gap_step: no command may follow. StopMove alone ends the motion (not
    the hold of the last command, which the robot's target has by then left behind)."""
