"""joint_states and robot_state written into their serialized bytes (node/cdr_writers.py) are
what rclpy serializes from the filled messages, for every model and for random states: the same
length, and the same message when deserialized (rclpy leaves the alignment padding undefined, so
the bytes can differ there only); a state with an error bit is left to the message path (its
error_names change the layout)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")

from sensor_msgs.msg import JointState  # noqa: E402

from rci_driver import protocol as wire  # noqa: E402
from rci_driver.node import convert  # noqa: E402
from rci_driver.node.cdr_writers import JointStateWriter, RobotStateWriter  # noqa: E402
from rci_driver.recording.cdrsize import data_offsets, serialize  # noqa: E402
from rci_driver.spec import MODELS, load_spec  # noqa: E402

pytestmark = pytest.mark.unit


def random_state(rng: np.random.Generator) -> np.ndarray:
    """A state record with every float field random."""
    rec = wire.new_state()
    for name in wire.STATE_DTYPE.names:
        if wire.STATE_DTYPE[name].base == np.float64:
            rec[name] = rng.uniform(-1e3, 1e3, wire.STATE_DTYPE[name].shape)
    rec["message_id"] = int(rng.integers(0, 2**63))
    for name in ("motion_generator_mode", "controller_mode", "robot_mode"):
        rec[name] = int(rng.integers(0, 7))
    return rec


def same(data: bytes, msg, k: int) -> None:
    from rclpy.serialization import deserialize_message

    assert len(data) == len(serialize(msg)), k
    assert deserialize_message(data, type(msg)) == msg, k


# every model, and joints in wire slots with a gap (no model has one: the unpacking path)
CASES = [(m, None) for m in MODELS] + [("xMate3", (0, 1, 2, 3, 4, 6))]


@pytest.mark.parametrize(("model", "slots"), CASES)
def test_written_bytes_are_rclpys_serialization(model, slots):
    spec = load_spec(model)
    packing = wire.JointPacking(spec.wire_slots if slots is None else slots)
    names = [f"left_joint{i + 1}" for i in range(spec.n)]
    js_writer = JointStateWriter(packing, names, "left_base_link")
    rs_writer = RobotStateWriter(packing, model, "left_base_link")
    filler = convert.RobotStateFiller(packing, model)
    from rci_msgs.msg import RobotState

    rng = np.random.default_rng(1)
    for k in range(200):
        rec = random_state(rng)
        sec, nsec = int(rng.integers(0, 2**31)), int(rng.integers(0, 10**9))
        js = JointState()
        js.header.frame_id = "left_base_link"
        js.name = names
        js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
        convert.fill_joint_state(js, wire.RobotState(rec, packing))
        same(js_writer.write(rec, sec, nsec), js, k)
        power, stop, connected = bool(k % 2), k % 3, bool(k % 5)
        rs = RobotState()
        rs.header.frame_id = "left_base_link"
        rs.header.stamp.sec, rs.header.stamp.nanosec = sec, nsec
        filler.fill(rs, rec, power, stop, connected)
        same(rs_writer.write(rec, sec, nsec, power, stop, connected), rs, k)


def test_a_state_with_an_error_bit_is_left_to_the_message_path():
    packing = wire.JointPacking(load_spec("xMatePro7").wire_slots)
    writer = RobotStateWriter(packing, "xMatePro7", "base")
    rec = wire.new_state()
    assert writer.write(rec, 1, 2, True, 0, True) is not None
    rec["errors"][3] = 1
    assert writer.write(rec, 1, 2, True, 0, True) is None


def test_offsets_point_at_each_fields_data():
    msg = JointState()
    msg.header.frame_id = "base"
    msg.name = ["a", "bb", "ccc"]
    msg.position, msg.velocity, msg.effort = [1.5, 2.5, 3.5], [4.5, 5.5, 6.5], [7.5, 8.5, 9.5]
    msg.header.stamp.sec, msg.header.stamp.nanosec = 123, 456
    data = serialize(msg)
    at = data_offsets(msg)
    assert at[""] == len(data)
    assert np.frombuffer(data, "<i4", 1, at["header.stamp.sec"])[0] == 123
    assert np.frombuffer(data, "<u4", 1, at["header.stamp.nanosec"])[0] == 456
    for name, values in (("position", msg.position), ("velocity", msg.velocity),
                         ("effort", msg.effort)):
        assert np.frombuffer(data, "<f8", 3, at[name]).tolist() == list(values)
    assert data[at["header.frame_id"]:at["header.frame_id"] + 9] == b"\x05\x00\x00\x00base\x00"
