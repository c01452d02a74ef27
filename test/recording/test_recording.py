"""The session recorder (rci_driver.recording): bags that independent readers accept, service
calls, a full queue, a hard-killed writer recovered, the report.

Independent readers: rosbags' AnyReader with the bag's embedded schemas only (it also checks
each type's RIHS01 hash against the definitions), mcap's own reader, and mcap-ros2-support's
decoder (a third parser of the ros2msg schema text).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rclpy.serialization import deserialize_message, serialize_message

from rci_driver import protocol as wire
from rci_driver.realtime.rtprocess import LOG_DTYPE
from rci_driver.recording import Recorder, bagmeta, loopcycle
from rci_driver.recording.cdrsize import cdr_size, serialize
from rci_driver.spec import load_spec
from rci_driver.tools.recover import recover

MODEL = "xMate3"  # 6 joints: the loop records' packing is exercised
HERE = Path(__file__).resolve().parent


def log_records(n: int, t0: float, seed: int = 1, n_joints: int = 6) -> np.ndarray:
    """LOG_DTYPE records as the real-time child writes them: a smooth motion, every 3rd cycle
    idle (no command; its command fields hold stale values the recorder must not store)."""
    rng = np.random.default_rng(seed)
    r = np.zeros(n, LOG_DTYPE)
    r["t_recv"] = t0 + np.arange(n) * 1e-3
    r["response_ns"] = rng.integers(50_000, 400_000, n)
    r["response_ns"][::3] = -1
    s, c = r["state"], r["command"]
    s["message_id"] = 1000 + np.arange(n)
    phase = np.linspace(0, 2 * math.pi, n)[:, None] + np.arange(7)[None, :]
    s["q"] = 0.5 * np.sin(phase)
    s["dq_m"] = 0.5 * np.cos(phase)
    s["tau_m"] = rng.normal(size=(n, 7))
    s["tau_ext_in_base"] = rng.normal(size=(n, 6))
    s["toolTobase_pos_m"] = rng.normal(size=(n, 16))
    s["control_command_success_rate"] = 1.0
    s["robot_mode"] = wire.RobotMode.MOVE
    s["errors"][n // 2:, 3] = 1  # an error appears half way
    c["q_c"] = s["q"] + 1e-3
    c["tau_c"] = rng.normal(size=(n, 7))
    c["toolTobase_pos_c"] = rng.normal(size=(n, 16))
    if n_joints == 6:
        for part, name in ((s, "q"), (s, "dq_m"), (s, "tau_m"), (c, "q_c"), (c, "tau_c")):
            part[name][:, 6] = 0.0
    return r


def joint_state(i: int, t_ns: int):
    from sensor_msgs.msg import JointState

    m = JointState(name=[f"joint{k + 1}" for k in range(6)], position=[0.001 * i] * 6,
                   velocity=[0.0] * 6, effort=[float(i)] * 6)
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    m.header.frame_id = "base"
    return m


def reader(path, typestore=False):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY) if typestore else None
    return AnyReader([path], default_typestore=store)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """A bag of real rclpy messages and loop records; what was written, for comparison."""
    from rcl_interfaces.msg import Log
    from std_srvs.srv import SetBool

    from rci_msgs.msg import LinkStatistics, RobotState
    from rci_msgs.srv import SetJointImpedance

    folder = tmp_path_factory.mktemp("bags")
    t0 = time.time_ns()
    rec = Recorder(folder, "unit", model=MODEL)
    spec = load_spec(MODEL)
    rec.write_robot_model(spec, t0)
    rec.write_parameters({"robot_model": MODEL, "joint_states_rate": 1000.0,
                          "at_connect.collision.thresholds": [1.0] * 6}, t0)
    records = log_records(1500, t0 * 1e-9)
    for i in range(0, len(records), 100):  # as the node drains the ring
        assert rec.write_loop_records(records[i:i + 100])
    n_js = 1000
    for i in range(n_js):
        t = t0 + i * 1_000_000
        assert rec.write("joint_states", joint_state(i, t), t)
    rs = RobotState(model=MODEL, q=[0.1] * 6, errors=[False] * 20)
    rec.add_topic("/robot_state", "rci_msgs/msg/RobotState")
    for i in range(100):  # pre-serialized bytes (exact CDR: serialize_message pads)
        rs.message_id = i
        assert rec.write("/robot_state", serialize(rs), t0 + i * 10_000_000)
    rec.write("/link_statistics", LinkStatistics(success_rate=0.99, cycles=1000), t0)
    rec.write_log(Log.ERROR, "collision detected", t_ns=t0 + 500_000_000)
    req = SetJointImpedance.Request(stiffness=[100.0] * 6)
    res = SetJointImpedance.Response(success=True, message="")
    rec.write_service("/rci/set_joint_impedance", req, res, t0 + 1_000_000)
    rec.write_service("/rci/set_bool", SetBool.Request(data=True),
                      SetBool.Response(success=False, message="refused: moving"),
                      t0 + 2_000_000)
    path = rec.close()
    expected = {"/joint_states": n_js, "/rci/loop": len(records), "/robot_state": 100,
                "/link_statistics": 1, "/rosout": 1, "/rci/service_calls": 2,
                "/rci/parameters": 1, "/rci/robot_model": 1}
    return {"path": path, "rec": rec, "records": records, "expected": expected, "t0": t0}


def test_rosbags_reads_everything_with_exact_counts(session):
    path, expected = session["path"], session["expected"]
    counts: dict[str, int] = {}
    with reader(path) as r:  # no default typestore: the bag's own schemas only
        assert {c.topic: c.msgcount for c in r.connections} == expected
        for c, _t, raw in r.messages():
            r.deserialize(raw, c.msgtype)  # rosbags refuses a size mismatch
            counts[c.topic] = counts.get(c.topic, 0) + 1
    assert counts == expected


def test_loop_cycles_are_the_records(session):
    """Commanded and measured per cycle, in n joints, idle cycles with no stale command."""
    records = session["records"]
    slots = load_spec(MODEL).wire_slots
    sent = records["response_ns"] >= 0
    with reader(path := session["path"]) as r:
        conns = [c for c in r.connections if c.topic == "/rci/loop"]
        msgs = [(t, r.deserialize(raw, "rci_msgs/msg/LoopCycle"))
                for _c, t, raw in r.messages(connections=conns)]
    assert len(msgs) == len(records)
    for i, (t, m) in enumerate(msgs):
        assert t == round(records["t_recv"][i] * 1e9)
        assert m.message_id == records["state"]["message_id"][i]
        assert m.header.frame_id == "base"
        np.testing.assert_array_equal(m.q, records["state"]["q"][i][slots])
        np.testing.assert_array_equal(m.tau_m, records["state"]["tau_m"][i][slots])
        assert m.command_sent == sent[i]
        assert m.response_ns == records["response_ns"][i]
        if sent[i]:
            np.testing.assert_array_equal(m.q_c, records["command"]["q_c"][i][slots])
            np.testing.assert_array_equal(m.pose_c, records["command"]["toolTobase_pos_c"][i])
        else:
            assert not np.any(m.q_c) and not np.any(m.pose_c)
        assert list(m.errors) == list(records["state"]["errors"][i].astype(bool))
    cols = loopcycle_columns(path)
    np.testing.assert_array_equal(cols["q"], records["state"]["q"][:, slots])


def test_loop_cycles_read_in_blocks_and_strided(session, monkeypatch):
    """Long bags are read in blocks, joint columns every k-th cycle, events at every cycle."""
    from rci_driver.recording import bagread

    monkeypatch.setattr(bagread, "BLOCK", 400)
    records, slots = session["records"], load_spec(MODEL).wire_slots
    cols = bagread.loop_cycles(session["path"], stride=7)
    np.testing.assert_array_equal(cols["index"], np.arange(0, len(records), 7))
    np.testing.assert_array_equal(cols["q"], records["state"]["q"][::7][:, slots])
    np.testing.assert_array_equal(cols["response_ns"], records["response_ns"])
    np.testing.assert_array_equal(cols["errors"], records["state"]["errors"].astype(bool))


def loopcycle_columns(path):
    from rci_driver.recording import bagread

    return bagread.loop_cycles(path)


def test_mcap_reader_validates_the_file(session):
    from mcap_ros2.decoder import DecoderFactory

    path = session["path"]
    mcap_file = next(path.glob("*.mcap"))
    with open(mcap_file, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        assert r.get_header().profile == "ros2"
        summary = r.get_summary()
        assert summary.statistics.message_count == sum(session["expected"].values())
        assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
        for s in summary.schemas.values():
            assert s.encoding == "ros2msg" and s.name.count("/") == 2 and "/msg/" in s.name
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr"
            assert set(ch.metadata) == {"offered_qos_profiles", "topic_type_hash"}
            assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
            assert isinstance(yaml.safe_load(ch.metadata["offered_qos_profiles"]), list)
        loop_schema = next(s for s in summary.schemas.values()
                           if s.name == "rci_msgs/msg/LoopCycle")
        assert f"{'=' * 80}\nMSG: std_msgs/Header\n" in loop_schema.data.decode()
        meta = {m.name: m.metadata for m in r.iter_metadata()}
        decoded = sum(1 for _ in r.iter_decoded_messages())
    assert decoded == sum(session["expected"].values())
    assert meta["rci_recorder"]["dropped"] == "0"
    assert yaml.safe_load(meta["robot_model"]["model"]) == MODEL
    on_disk = bagmeta.read_yaml(path)
    assert on_disk["version"] == 9 and on_disk["storage_identifier"] == "mcap"
    assert yaml.safe_load(meta["rosbag2"]["serialized_metadata"]) == on_disk
    assert {t["topic_metadata"]["name"]: t["message_count"]
            for t in on_disk["topics_with_message_count"]} == session["expected"]
    assert on_disk["relative_file_paths"] == [mcap_file.name]


def test_service_calls_have_request_and_response(session):
    with reader(session["path"]) as r:
        conns = [c for c in r.connections if c.topic == "/rci/service_calls"]
        calls = [r.deserialize(raw, "rci_msgs/msg/ServiceCall")
                 for _c, _t, raw in r.messages(connections=conns)]
    first, second = calls
    assert first.service == "/rci/set_joint_impedance"
    assert first.service_type == "rci_msgs/srv/SetJointImpedance"
    assert yaml.safe_load(first.request_yaml) == {"stiffness": [100.0] * 6}
    assert yaml.safe_load(first.response_yaml) == {"success": True, "message": ""}
    assert first.success
    assert second.service_type == "std_srvs/srv/SetBool"
    assert yaml.safe_load(second.response_yaml)["message"] == "refused: moving"
    assert not second.success


@pytest.mark.unit
@pytest.mark.parametrize("slots", [range(7), [0, 1, 2, 3, 4, 5], [0, 1, 2, 4, 5, 6]])
def test_loopcycle_bytes_are_rclpy_cdr(slots):
    """Every byte but the padding equals what rclpy serializes for the same message."""
    from rci_msgs.msg import LoopCycle

    enc = loopcycle.LoopCycleEncoder(slots, "base_link")
    covered = np.zeros(enc.size, dtype=bool)
    for dt, off in (f[:2] for f in enc.dtype.fields.values()):
        covered[off:off + dt.itemsize] = True
    fields = [name for name, _k, _s in loopcycle.FIELDS if name not in ("sec", "nanosec",
                                                                        "frame_id")]
    assert fields == list(LoopCycle.get_fields_and_field_types())[1:]
    records = log_records(30, time.time())
    times, msgs = enc.encode(records)
    for data in msgs:
        again = np.frombuffer(serialize_message(deserialize_message(data, LoopCycle)), np.uint8)
        mine = np.frombuffer(data, np.uint8)
        assert len(again) == len(mine)
        np.testing.assert_array_equal(again[covered], mine[covered])
    # decode (the report's fast path) reads the layout back from the bytes: the records again
    decoded = loopcycle.decode(msgs)
    assert decoded is not None and decoded.dtype == enc.dtype and len(decoded) == len(msgs)
    np.testing.assert_array_equal(decoded["message_id"], records["state"]["message_id"])
    np.testing.assert_array_equal(decoded["command_sent"], records["response_ns"] >= 0)
    np.testing.assert_array_equal(decoded["q"], records["state"]["q"][:, enc.slots])


@pytest.mark.unit
def test_cdr_size_is_exact():
    """serialize() cuts rmw's estimate to the real length (rosbags' own serializer agrees)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rcl_interfaces.msg import Log
    from rosbags.typesys import Stores, get_typestore
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Empty

    store = get_typestore(Stores.ROS2_JAZZY)
    for m in (JointState(name=["a", "bb"], position=[1.0, 2.0]), JointState(), Empty(),
              Log(name="x", msg="héllo"),
              DiagnosticArray(status=[DiagnosticStatus(values=[KeyValue(key="k")])])):
        typ = f"{type(m).__module__.split('.')[0]}/msg/{type(m).__name__}"
        data = serialize(m)
        assert len(data) == cdr_size(m) <= len(serialize_message(m))
        again = store.serialize_cdr(store.deserialize_cdr(data, typ), typ)
        assert len(again) == len(data), typ


@pytest.mark.unit
def test_an_unknown_compression_is_refused_naming_the_choices(tmp_path):
    with pytest.raises(ValueError, match=r"compression 'gzip': expected one of zstd, lz4, none$"):
        Recorder(tmp_path, compression="gzip")
    assert not any(tmp_path.iterdir())  # refused before anything was written


def test_loop_batches_between_published_messages_are_encoded_together(tmp_path, monkeypatch):
    """The node queues one small loop batch a ms with the published messages between them:
    a drain encodes its batches in one call (numpy's per-call cost is what a small batch
    costs), and every cycle is still written, in order."""
    calls = []
    encode = loopcycle.LoopCycleEncoder.encode
    monkeypatch.setattr(loopcycle.LoopCycleEncoder, "encode",
                        lambda self, records: calls.append(len(records)) or encode(self, records))
    rec = Recorder(tmp_path, "interleaved", model=MODEL, flush_interval=10.0, fsync=False)
    records = log_records(600, time.time())
    t0 = time.time_ns()
    for i in range(0, len(records), 2):  # as the publisher thread drains the ring
        assert rec.write_loop_records(records[i:i + 2])
        assert rec.write("joint_states", joint_state(i, t0 + i * 1_000_000), t0 + i * 1_000_000)
    rec.close()
    assert sum(calls) == len(records)
    assert len(calls) < len(records) // 2 // 10, calls  # not one call per batch (300 of them)
    with reader(rec.path) as r:
        ids = [r.deserialize(raw, c.msgtype).message_id
               for c, _t, raw in r.messages() if c.topic == "/rci/loop"]
    assert ids == records["state"]["message_id"].tolist()


def test_a_drain_stops_by_its_until_and_the_next_goes_on_in_order(tmp_path, monkeypatch):
    """Recorder.nudge(until): a drain writes for MIN_SLICE (and one item) at least, then stops
    by `until` with the rest kept (`behind`), ahead of what is queued later; nothing is lost
    or reordered. The drains are the test's own here (no writer thread), so are the slices."""
    monkeypatch.setattr(Recorder, "_run", lambda self: None)
    rec = Recorder(tmp_path, "sliced", model=MODEL, flush_interval=10.0, fsync=False)
    records = log_records(2000, time.time())
    t0 = time.time_ns()

    def queue(lo: int, hi: int) -> None:
        for i in range(lo, hi, 2):  # as the publisher thread queues them
            assert rec.write_loop_records(records[i:i + 2])
            assert rec.write("joint_states", joint_state(i, t0 + i * 1_000_000), t0 + i * 1_000_000)

    queue(0, 1000)  # 1500 messages: far more than MIN_SLICE of writing
    assert rec._drain(until=0.0) is False  # long past: MIN_SLICE of writing, then stop
    assert rec.behind and rec.written < 1500, rec.written
    queue(1000, 2000)
    drains = 1
    while not rec._drain(until=0.0):
        drains += 1
        assert drains < 100_000, "a drain wrote nothing"
    assert not rec.behind and rec.written == 3000 and rec.queued == 0
    rec.close()
    with reader(rec.path) as r:
        got = [(c.topic, r.deserialize(raw, c.msgtype)) for c, _t, raw in r.messages()]
    ids = [m.message_id for topic, m in got if topic == "/rci/loop"]
    positions = [m.position[0] for topic, m in got if topic == "/joint_states"]
    assert ids == records["state"]["message_id"].tolist()
    assert positions == [0.001 * i for i in range(0, 2000, 2)]


def test_service_yaml_is_safe_dumpers_text_and_reads_back():
    """one_line_yaml (libyaml's emitter when there) writes what yaml.safe_dump writes, for the
    strings YAML must quote and the floats it must keep, and safe_load reads it back."""
    from rci_driver.recording.writer import one_line_yaml

    value = {"a": "yes", "b": "", "c": "a: b", "d": "µs ü", "e": [], "f": {}, "h": "it's",
             "g": [1.0000000000000002, -0.0, 1e300, 5e-324], "i": "line\nbreak", "k": None,
             "l": True, "m": "  lead", "n": "#x", "o": "[x]", "q": "null", "r": "0o17", "s": "~"}
    text = one_line_yaml(value)
    assert text == yaml.safe_dump(value, default_flow_style=True, width=1 << 30,
                                  sort_keys=False).strip()
    assert yaml.safe_load(text) == value


def test_full_queue_drops_and_counts(tmp_path):
    from std_msgs.msg import String

    rec = Recorder(tmp_path, "full", queue_limit=50, flush_interval=10.0, fsync=False)
    big = log_records(51, time.time())
    assert rec.write_loop_records(big) is False  # more than the queue holds: dropped whole
    assert rec.dropped == 51
    assert rec.write_loop_records(big[:50])
    total, accepted = 20_000, 0
    for i in range(total):  # far faster than the writer thread drains (it wakes every 50 ms)
        accepted += rec.write("/chatter", String(data=str(i)))
    rec.close()
    assert rec.dropped == 51 + total - accepted
    assert rec.dropped > 51
    assert rec.written == 50 + accepted + 0
    with reader(rec.path) as r:
        assert sum(1 for _ in r.messages()) == rec.written
    info = bagmeta.read_yaml(rec.path)
    assert info["custom_data"]["rci_recorder.dropped"] == str(rec.dropped)
    assert rec.write("/chatter", String(data="late")) is False  # closed: refused, counted


WRITER = textwrap.dedent("""
    import sys, time
    import numpy as np
    sys.path.insert(0, {test!r})
    from test_recording import log_records
    from std_msgs.msg import String
    from rci_driver.recording import Recorder
    from rci_driver.recording.cdrsize import serialize
    rec = Recorder({folder!r}, "killed", model="xMate3")
    rec.add_topic("/chatter", "std_msgs/msg/String")
    if {signals}:
        rec.close_on_signals()
    print(rec.mcap_path, flush=True)
    i = 0
    while True:  # 1 kHz: one loop record and one message per ms, stamped now
        now = time.time()
        rec.write_loop_records(log_records(1, now, seed=i))
        rec.write("/chatter", serialize(String(data=str(i))), time.time_ns())
        i += 1
        if i % 100 == 0:
            print("written", i, flush=True)  # both, i times (the test waits on this)
        time.sleep(0.001)  # pacing: about 1 kHz
""")


def start_writer(folder, signals: bool) -> tuple[subprocess.Popen, str]:
    # the writer imports log_records from this module, in this folder
    script = WRITER.format(test=str(HERE), folder=str(folder), signals=signals)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    mcap_path = proc.stdout.readline().strip()
    assert mcap_path, "the writer process did not start"
    return proc, mcap_path


def wait_written(proc: subprocess.Popen, at_least: int, seconds: float) -> int:
    """Until the writer has said it wrote `at_least` of each, and `seconds` have passed (the
    scenario: that much writing, however slow the host makes the writer); its count."""
    t0, written = time.monotonic(), 0
    while written < at_least or time.monotonic() - t0 < seconds:
        line = proc.stdout.readline()
        assert line, f"the writer ended after {written} writes"
        written = int(line.split()[1])
        assert time.monotonic() - t0 < 60, f"the writer wrote only {written} in 60 s"
    return written


def test_sigkill_loses_at_most_the_last_second(tmp_path):
    proc, mcap_path = start_writer(tmp_path, signals=False)
    try:
        wait_written(proc, 2000, 2.5)  # a second lost at 1 kHz leaves over 1000 of each
        t_kill = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        proc.kill()
    bag = os.path.dirname(mcap_path)
    assert not os.path.exists(os.path.join(bag, "metadata.yaml"))  # it never closed
    result = recover(bag)
    assert not result.complete and result.messages > 1000
    assert result.last_time_ns >= t_kill - 1.5e9
    with reader(result.bag) as r:
        times = [t for _c, t, raw in r.messages() if r.deserialize(raw, _c.msgtype)]
        topics = {c.topic: c.msgcount for c in r.connections}
    assert len(times) == result.messages
    assert max(times) >= t_kill - 1.5e9
    assert set(topics) == {"/chatter", "/rci/loop"} and min(topics.values()) > 500
    assert bagmeta.read_yaml(result.bag)["message_count"] == result.messages
    from rci_driver.tools.recover import main  # the command line does the same

    assert main([bag, "--out", str(tmp_path / "cli")]) == 0
    assert bagmeta.read_yaml(tmp_path / "cli")["message_count"] == result.messages


def test_sigterm_closes_the_bag(tmp_path):
    proc, mcap_path = start_writer(tmp_path, signals=True)
    try:
        written = wait_written(proc, 600, 1.5)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 128 + signal.SIGTERM
    finally:
        proc.kill()
    with open(mcap_path, "rb") as f:
        summary = make_reader(f).get_summary()  # a finished file has its summary
    info = bagmeta.read_yaml(os.path.dirname(mcap_path))
    # everything written before the signal is in the closed bag
    assert info["message_count"] == summary.statistics.message_count >= 2 * written


def test_report_renders(session, tmp_path):
    from rci_driver.tools.report import build

    rep = build(session["path"], tmp_path / "report")
    names = {p.name for p in rep.images}
    assert names == {"joints.png", "tracking_error.png", "torques.png", "wrench.png",
                     "link.png", "response_histogram.png"}
    for p in rep.images:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000
    page = rep.page.read_text()
    assert all(name in page for name in names)
    kinds = {e.kind for e in rep.events}
    assert kinds == {"error", "service", "log"}  # the error bit, the refused call, the log
    bit3 = wire.error_names(np.eye(wire.N_ERRORS, dtype=np.uint8)[3])[0]
    assert [e.text for e in rep.events if e.kind == "error"] == [bit3]
    assert "/rci/set_bool" in page
