"""The wire format against its tables (offsets, sizes, error bits), restated here independently
of rci_driver.protocol so a slip in either shows."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rci_driver import protocol as wire

pytestmark = pytest.mark.unit  # the fast tier: no sockets, no processes

# Offset and size of every RobotState field (bytes).
STATE_TABLE = [
    ("message_id", 0, 8), ("q", 8, 56), ("q_c", 64, 56), ("dq_m", 120, 56), ("dq_c", 176, 56),
    ("ddq_c", 232, 56), ("toolTobase_pos_m", 288, 128), ("toolTobase_pos_c", 416, 128),
    ("toolTobase_vel_c", 544, 48), ("toolTobase_acc_c", 592, 48), ("psi_m", 640, 8),
    ("psi_c", 648, 8), ("psi_vel_c", 656, 8), ("psi_acc_c", 664, 8), ("tau_m", 672, 56),
    ("tau_m_filtered", 728, 56), ("tau_c", 784, 56), ("tau_vel_c", 840, 56),
    ("tau_ext_in_base", 896, 48), ("tau_ext_in_stiff", 944, 48), ("theta_m", 992, 56),
    ("theta_vel_m", 1048, 56), ("motor_tau", 1104, 56), ("motor_tau_filtered", 1160, 56),
    ("errors", 1216, 20), ("control_command_success_rate", 1236, 8),
    ("motion_generator_mode", 1244, 1), ("controller_mode", 1245, 1), ("robot_mode", 1246, 1),
]
# Offset and size of every RobotCommand field (bytes).
COMMAND_TABLE = [
    ("message_id", 0, 8), ("q_c", 8, 56), ("toolTobase_pos_c", 64, 128), ("psi_valid", 192, 1),
    ("psi_c", 193, 8), ("motion_generation_finished", 201, 1), ("dynamic_wall", 202, 32),
    ("tau_c", 234, 56),
]
# Every TCP command: (id, request bytes, reply bytes), the 10-byte header included.
TCP_TABLE = [
    (0, 12, 11), (1, 11, 11), (2, 10, 11), (3, 12, 11), (4, 10, 11), (5, 163, 11), (6, 122, 11),
    (7, 66, 11), (8, 66, 11), (9, 58, 11), (10, 138, 11), (11, 114, 11), (12, 58, 11),
    (13, 34, 11), (14, 18, 11), (15, 10, 11), (16, 10, 1291), (17, 139, 11), (18, 59, 11),
    (19, 12, 11), (20, 11, 12), (21, 12, 11), (22, 10, 11), (23, 10, 11), (24, 10, 11),
]

# The RobotState's error bits: (bit, ErrorBit member, the vendor's name).
ERROR_TABLE = [
    (0, "ACTUAL_JOINT_POSITION", "kActualJointPositionLimitsViolation"),
    (1, "ACTUAL_CARTESIAN_POSITION", "kActualCartesianPositionLimitsViolation"),
    (2, "ACTUAL_ELBOW", "kActualCartesianMotionGeneratorElbowLimitViolation"),
    (3, "ACTUAL_JOINT_VELOCITY", "kActualJointVelocityLimitsViolation"),
    (4, "ACTUAL_CARTESIAN_VELOCITY", "kActualCartesianVelocityLimitsViolation"),
    (5, "ACTUAL_JOINT_ACCELERATION", "kActualJointAccelerationLimitsViolation"),
    (6, "ACTUAL_CARTESIAN_ACCELERATION", "kActualCartesianAccelerationLimitsViolation"),
    (7, "COMMAND_JOINT_POSITION", "kCommandJointPositionLimitsViolation"),
    (8, "COMMAND_CARTESIAN_POSITION", "kCommandCartesianPositionLimitsViolation"),
    (9, "COMMAND_ELBOW", "kCommandCartesianMotionGeneratorElbowLimitViolation"),
    (10, "COMMAND_JOINT_VELOCITY", "kCommandJointVelocityLimitsViolation"),
    (11, "COMMAND_CARTESIAN_VELOCITY", "kCommandCartesianVelocityLimitsViolation"),
    (12, "COMMAND_JOINT_ACCELERATION", "kCommandJointAccelerationLimitsViolation"),
    (13, "COMMAND_CARTESIAN_ACCELERATION", "kCommandCartesianAccelerationLimitsViolation"),
    (14, "COMMAND_JOINT_JERK", "kCommandJointAccelerationDiscontinuity"),
    (15, "COLLISION", "kCollision"),
    (16, "INVALID_FRAME", "kCartesianPositionMotionGeneratorInvalidFrame"),
    (17, "COMMAND_TORQUE_RATE", "kCommandTorqueDiscontinuity"),
    (18, "COMMAND_TORQUE_RANGE", "kCommandTorqueRangeViolation"),
    (19, "INSTABILITY", "kInstabilityDetection"),
]


def test_error_bits_one_table():
    """ErrorBit and ERROR_NAMES name the same error at every bit, and both match the table."""
    assert wire.N_ERRORS == len(wire.ERROR_NAMES) == len(wire.ErrorBit) == len(ERROR_TABLE)
    assert wire.STATE_DTYPE["errors"].shape == (wire.N_ERRORS,)
    for bit, member, vendor in ERROR_TABLE:
        b = wire.ErrorBit[member]
        assert int(b) == bit and wire.ErrorBit(bit) is b, member
        assert wire.ERROR_NAMES[b] == b.vendor_name == vendor, member
    for b in wire.ErrorBit:  # and each member's name is the one at its own bit
        errors = np.zeros(wire.N_ERRORS, np.uint8)
        errors[b] = 1
        assert wire.error_names(errors) == [b.vendor_name]


@pytest.mark.parametrize("dtype,table,size", [
    (wire.STATE_DTYPE, STATE_TABLE, 1247), (wire.COMMAND_DTYPE, COMMAND_TABLE, 290)])
def test_udp_layout_offsets(dtype, table, size):
    assert dtype.itemsize == size
    assert list(dtype.names) == [name for name, _, _ in table]
    for name, offset, nbytes in table:
        assert dtype.fields[name][1] == offset, name
        assert dtype.fields[name][0].itemsize == nbytes, name


def test_udp_byte_order():
    rec = wire.new_state()
    rec["message_id"] = 0x0102030405060708
    rec["q"][0] = 1.5
    rec["robot_mode"] = wire.RobotMode.MOVE
    data = wire.encode(rec)
    assert data[:8] == bytes.fromhex("0102030405060708")  # big-endian id
    assert struct.unpack_from("<d", data, 8)[0] == 1.5  # little-endian doubles
    assert data[1246] == 2


@pytest.mark.parametrize("command,req,rep", TCP_TABLE)
def test_tcp_sizes(command, req, rep):
    spec = wire.COMMANDS[wire.Command(command)]
    assert (spec.request_size, spec.reply_size) == (req, rep)


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=50, deadline=None)
@given(
    mid=st.integers(0, 2**64 - 1), q=st.lists(finite, min_size=7, max_size=7),
    errors=st.lists(st.integers(0, 1), min_size=20, max_size=20),
    modes=st.tuples(st.integers(0, 4), st.integers(0, 5), st.integers(0, 6)),
)
def test_state_round_trip(mid, q, errors, modes):
    rec = wire.new_state()
    rec["message_id"] = mid
    rec["q"] = q
    rec["tau_ext_in_base"] = q[:6]
    rec["errors"] = errors
    rec["motion_generator_mode"], rec["controller_mode"], rec["robot_mode"] = modes
    back = wire.decode_state(wire.encode(rec))
    assert back.tobytes() == rec.tobytes()
    assert int(back["message_id"]) == mid
    assert wire.error_names(back["errors"]) == [
        wire.ERROR_NAMES[i] for i in range(20) if errors[i]]


@settings(max_examples=50, deadline=None)
@given(mid=st.integers(0, 2**64 - 1), q=st.lists(finite, min_size=7, max_size=7),
       psi=finite, flags=st.tuples(st.integers(0, 1), st.integers(0, 1)))
def test_command_round_trip(mid, q, psi, flags):
    rec = wire.new_command()
    rec["message_id"], rec["q_c"], rec["psi_c"] = mid, q, psi
    rec["psi_valid"], rec["motion_generation_finished"] = flags
    out = wire.new_command()
    wire.decode_command(wire.encode(rec), out)
    assert out.tobytes() == rec.tobytes()


@pytest.mark.parametrize("size", [0, 1, 1246, 1248, 290])
def test_state_wrong_size(size):
    with pytest.raises(wire.WireError, match=f"expected 1247 bytes, got {size}"):
        wire.decode_state(bytes(size))


@pytest.mark.parametrize("offset,value,field", [
    (1244, 5, "motion_generator_mode"), (1245, 6, "controller_mode"), (1246, 7, "robot_mode"),
    (1220, 2, "errors")])
def test_state_bad_enum(offset, value, field):
    data = bytearray(wire.encode(wire.new_state()))
    data[offset] = value
    out = wire.new_state()
    out["q"][0] = 3.0
    with pytest.raises(wire.WireError, match=field):
        wire.decode_state(bytes(data), out)
    assert out["q"][0] == 3.0  # untouched on error


def test_command_bad_flag():
    data = bytearray(wire.encode(wire.new_command()))
    data[192] = 7
    with pytest.raises(wire.WireError, match="psi_valid"):
        wire.decode_command(bytes(data))
    with pytest.raises(wire.WireError, match="expected 290"):
        wire.decode_command(bytes(289))


def _sample_fields(command: wire.Command) -> dict:
    out = {}
    for f in wire.COMMANDS[command].request.fields:
        out[f.name] = np.arange(f.count, dtype=float) + 0.5 if f.code == "d" else 1
    return out


@pytest.mark.parametrize("command", list(wire.Command))
def test_tcp_request_reply_round_trip(command):
    fields = _sample_fields(command)
    data = wire.encode_request(command, 0xDEADBEEF, **fields)
    assert len(data) == wire.COMMANDS[command].request_size
    assert struct.unpack_from(">HII", data) == (len(data), 0xDEADBEEF, int(command))
    frame = wire.decode_request(data)
    assert frame.command is command and frame.command_id == 0xDEADBEEF
    for k, v in fields.items():
        np.testing.assert_array_equal(frame.fields[k], v)
    reply_fields = {f.name: (np.zeros(f.count) if f.code == "d" else 1)
                    for f in wire.COMMANDS[command].reply.fields}
    rep = wire.encode_reply(command, 7, **reply_fields)
    assert len(rep) == wire.COMMANDS[command].reply_size
    assert wire.decode_reply(rep).fields["status"] == 1


def test_connect_port_is_big_endian():
    data = wire.encode_request(wire.Command.CONNECT, 1, udp_port=1337)
    assert data[10:12] == (1337).to_bytes(2, "big")


def test_set_load_layout():
    data = wire.encode_request(wire.Command.SET_LOAD, 3, mass=2.0, center=[0.1, 0.2, 0.3],
                               inertia=np.eye(3).ravel())
    assert struct.unpack_from("<d", data, 10)[0] == 2.0
    assert struct.unpack_from("<3d", data, 18) == (0.1, 0.2, 0.3)
    assert struct.unpack_from("<9d", data, 42)[0] == 1.0


def test_tcp_errors():
    with pytest.raises(wire.WireError, match="unknown command id 99"):
        wire.decode_request(struct.pack(">HII", 10, 1, 99))
    with pytest.raises(wire.WireError, match="shorter than the 10-byte header"):
        wire.decode_request(b"\x00\x0a")
    with pytest.raises(wire.WireError, match="len field 11, expected 10"):
        wire.decode_request(struct.pack(">HII", 11, 1, 4) + b"\x00")
    with pytest.raises(wire.WireError, match="expected 7 values, got 6"):
        wire.encode_request(wire.Command.SET_JOINT_IMPEDANCE, 1, stiffness=[1.0] * 6)
    with pytest.raises(wire.WireError, match="missing field 'power'"):
        wire.encode_request(wire.Command.SET_MOTOR_POWER, 1)
    with pytest.raises(wire.WireError, match="'udp_port': inf is not a single number"):
        wire.encode_request(wire.Command.CONNECT, 1, udp_port=float("inf"))


def test_frame_reader_split_and_joined():
    a = wire.encode_request(wire.Command.SET_COOR, 1, tcp=np.eye(4).ravel())
    b = wire.encode_request(wire.Command.STOP_MOVE, 2)
    stream = a + b
    reader = wire.FrameReader()
    got = []
    for i in range(0, len(stream), 7):  # arbitrary split points
        got += reader.feed(stream[i:i + 7])
    assert got == [a, b] and reader.pending == 0
    reader.close()


def test_frame_reader_bad_length_and_truncation():
    reader = wire.FrameReader()
    with pytest.raises(wire.WireError, match="outside 10..1291"):
        reader.feed(struct.pack(">HII", 5000, 1, 1))
    reader = wire.FrameReader()
    assert reader.feed(wire.encode_request(wire.Command.SET_FILTERS, 1, joint_position=1,
                                           cartesian_position=2, torque=3)[:20]) == []
    with pytest.raises(wire.WireError, match="ended inside a frame"):
        reader.close()


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=1400))
def test_random_bytes_never_misread(data):
    """Random datagrams are either rejected with WireError or decode to exactly their bytes."""
    for decode, size in ((wire.decode_state, 1247), (wire.decode_command, 290)):
        try:
            rec = decode(data)
        except wire.WireError:
            continue
        assert len(data) == size and rec.tobytes() == data
    reader = wire.FrameReader()
    try:
        for frame in reader.feed(data):
            try:
                wire.decode_request(frame)
            except wire.WireError:
                pass
    except wire.WireError:
        pass


def test_joint_packing_and_state_view():
    p6 = wire.JointPacking(range(6))
    rec = wire.new_state()
    rec["q"] = [1, 2, 3, 4, 5, 6, 9]
    rec["toolTobase_pos_m"] = np.eye(4).ravel()
    view = wire.RobotState(rec, p6)
    assert view.q.tolist() == [1, 2, 3, 4, 5, 6]
    assert view.toolTobase_pos_m.shape == (4, 4)
    assert view.robot_mode == 0 and view.errors.dtype == bool
    wide = np.full(7, 5.0)
    p6.pack(wide, np.arange(6))
    assert wide.tolist() == [0, 1, 2, 3, 4, 5, 0]
    with pytest.raises(AttributeError):
        view.no_such_field  # noqa: B018
