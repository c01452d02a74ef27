"""The protocol layer: every byte layout of RCI, and the numbering and names that go with it.

It owns the enums (enums.py), the RobotState's error bits (error_bits.py), the 1 kHz UDP packets
(udp.py) and the TCP command frames (tcp.py); it is the only code that knows offsets and sizes.
Pure: no sockets, no clocks, so the client and the simulated controller share it and cannot
disagree. It imports only the bottom modules. Callers use it as `from rci_driver import protocol
as wire` and `wire.X`, so every public name of the modules is re-exported here.
"""

from rci_driver.protocol.enums import (
    START_TO_STATE_MOTION,
    ControllerMode,
    DigitalInput,
    DigitalOutput,
    DragSpace,
    DragType,
    FcFrameType,
    MotionGeneratorMode,
    RobotMode,
    SafetyStopState,
    StartMotionMode,
    WireError,
    from_manual_numbering,
)
from rci_driver.protocol.error_bits import ERROR_NAMES, N_ERRORS, ErrorBit, error_names
from rci_driver.protocol.tcp import (
    COMMANDS,
    HEADER,
    HEADER_SIZE,
    MAX_FRAME,
    STATUS_TEXT,
    SUCCESS_CODES,
    VALUE_REPLIES,
    Command,
    CommandSpec,
    Field,
    Frame,
    FrameError,
    FrameReader,
    Layout,
    command_title,
    decode_reply,
    decode_request,
    encode_reply,
    encode_request,
    status_text,
)
from rci_driver.protocol.udp import (
    COMMAND_DTYPE,
    COMMAND_SIZE,
    JOINT_FIELDS,
    POSE_FIELDS,
    STATE_DTYPE,
    STATE_SIZE,
    JointPacking,
    RobotState,
    StateProbe,
    decode_command,
    decode_state,
    encode,
    new_command,
    new_state,
)

__all__ = [
    "COMMANDS", "COMMAND_DTYPE", "COMMAND_SIZE", "ERROR_NAMES", "HEADER", "HEADER_SIZE",
    "JOINT_FIELDS", "MAX_FRAME", "N_ERRORS", "POSE_FIELDS", "START_TO_STATE_MOTION",
    "STATE_DTYPE", "STATE_SIZE", "STATUS_TEXT", "SUCCESS_CODES", "VALUE_REPLIES",
    "Command", "CommandSpec", "ControllerMode", "DigitalInput", "DigitalOutput", "DragSpace",
    "DragType", "ErrorBit", "FcFrameType", "Field", "Frame", "FrameError", "FrameReader",
    "JointPacking", "Layout", "MotionGeneratorMode", "RobotMode", "RobotState",
    "SafetyStopState", "StartMotionMode", "StateProbe", "WireError",
    "command_title", "decode_command", "decode_reply", "decode_request", "decode_state",
    "encode", "encode_reply", "encode_request", "error_names", "from_manual_numbering",
    "new_command", "new_state", "status_text",
]
