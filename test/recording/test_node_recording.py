"""The node's session bag, end to end: the simulator and the node (namespace /rec, recording on)
as processes, a short session through real rclpy clients, SIGINT, then the bag read back with
rosbags (its embedded schemas only) and compared with what this process received and what the
node said: every topic with its QoS, every service call and action goal, every log line.

Slack, where there is any: a subscriber here may miss a few messages the node published (at
most max(2, 1 %) per topic inside the time it was subscribed); the bag must hold every message
that was received, and the start and stop edges (before the subscription, after the last
message here) are not compared.
"""

from __future__ import annotations

import collections
import re
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from node_harness import start_rig, wait_future

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped, WrenchStamped  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray, String  # noqa: E402

from rci_msgs import msg as M  # noqa: E402
from rci_msgs import srv as S  # noqa: E402

NS = "/rec"
NODE = f"{NS}/rci_driver"
LOGGER = "rec.rci_driver"
RATES = {"joint_states_rate": 250.0, "robot_state_rate": 100.0, "wrench_rate": 50.0,
         "tcp_pose_rate": 20.0, "io_rate": 10.0, "diagnostics_rate": 4.0}
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     reliability=ReliabilityPolicy.RELIABLE)
STAMPED = {"joint_states": JointState, "robot_state": M.RobotState, "wrench": WrenchStamped,
           "wrench_fc": WrenchStamped, "tcp_pose": PoseStamped, "io": M.IOState,
           "diagnostics": DiagnosticArray, "link_statistics": M.LinkStatistics,
           "controller_state": M.ControllerState}
LATCHED_TOPICS = ("robot_mode", "safety_stop")
LEVELS = {"DEBUG": 10, "INFO": 20, "WARN": 30, "ERROR": 40, "FATAL": 50}


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def slack(n: int) -> int:
    return max(2, n // 100)


def reader(bag: Path):
    from rosbags.highlevel import AnyReader

    return AnyReader([bag])


def link_value(diag, key: str, status: str = "rci_driver: link") -> str | None:
    for s in diag.status:
        if s.name == status:
            return {kv.key: kv.value for kv in s.values}.get(key)
    return None


class Session:
    """What the test did and saw, and the bag read back."""

    def __init__(self) -> None:
        self.received: dict[str, list] = {}
        self.qos: dict[str, object] = {}
        self.calls: list[tuple[str, str, object, object]] = []  # (service, type, req, resp)
        self.bag: Path | None = None
        self.rc: int | None = None
        self.output = ""
        self.messages: dict[str, list] = collections.defaultdict(list)  # topic -> [(t, msg)]
        self.connections: dict = {}


def call(rig, sess, srv_type, name: str, type_name: str, **fields):
    req = srv_type.Request(**fields)
    resp = rig.call(srv_type, name, req)
    sess.calls.append((f"{NODE}/{name}", type_name, req, resp))
    return resp


def move_joints(rig, sess, positions: list[float]):
    from rci_msgs.action import MoveJoints

    client = rig.action_client(MoveJoints, f"{NODE}/move_joints")
    assert client.wait_for_server(10.0)
    goal = MoveJoints.Goal(positions=positions, speed_factor=0.3)
    handle = wait_future(client.send_goal_async(goal), 30.0, "move_joints goal")
    result = wait_future(handle.get_result_async(), 30.0, "move_joints result").result
    sess.calls.append((f"{NODE}/move_joints", "rci_msgs/action/MoveJoints", goal, result))
    return result


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Session:
    folder = tmp_path_factory.mktemp("bags")
    sess = Session()
    # as test_node_control: a real-time loop, and a simulator tolerant of a busy machine
    rig = start_rig("xMatePro7", params={"realtime.priority": 70, **RATES}, plugins=False,
                    namespace=NS, recording=folder, loss_threshold=200)
    try:
        # deep reader queues: this process's executor may lag behind the DDS thread for a while
        subs = {t: rig.record(cls, t, 1000) for t, cls in STAMPED.items()}
        subs |= {t: rig.record(String, t, LATCHED) for t in LATCHED_TOPICS}
        for r in subs.values():
            r.wait(timeout=10.0)
        # the session: power, a refused request, IO, a move, a command nobody takes
        assert call(rig, sess, S.SetMotorPower, "set_motor_power", "rci_msgs/srv/SetMotorPower",
                    on=True).success
        assert call(rig, sess, S.GetMotorState, "get_motor_state",
                    "rci_msgs/srv/GetMotorState").on
        bad = call(rig, sess, S.SetJointImpedance, "set_joint_impedance",
                   "rci_msgs/srv/SetJointImpedance", stiffness=[1e9] * 7)
        assert not bad.success and "stiffness" in bad.message
        assert call(rig, sess, S.SetDigitalOutput, "set_digital_output",
                    "rci_msgs/srv/SetDigitalOutput", signal=0, state=True).success
        q = np.array(rig.sim.control.status()["q"])
        result = move_joints(rig, sess, (q + 0.1).tolist())
        assert result.success, result.message
        rig.publisher(Float64MultiArray, "~/joint_position/command").publish(
            Float64MultiArray(data=[0.0] * 7))  # no controller runs: dropped with a warning
        assert call(rig, sess, S.ListControllers, "list_controllers",
                    "rci_msgs/srv/ListControllers").success
        time.sleep(1.5)  # the scenario: the session runs on (a bag of > 2 s, >= 10 diagnostics)
        for topic in subs:
            infos = rig.client.get_publishers_info_by_topic(rig.topic(topic))
            sess.qos[topic] = [i.qos_profile for i in infos if i.node_name == "rci_driver"]
    finally:
        sess.rc = rig.stop()
        sess.output = rig.output()
    sess.received = {t: list(r.messages) for t, r in subs.items()}
    bags = list(folder.iterdir())
    assert len(bags) == 1, bags
    sess.bag = bags[0]
    with reader(sess.bag) as r:
        sess.connections = {c.topic: c for c in r.connections}
        for c, t, raw in r.messages():
            sess.messages[c.topic].append((t, r.deserialize(raw, c.msgtype)))
    return sess


def test_node_stops_cleanly_and_bag_is_complete(session):
    assert session.rc == 0, session.output
    bag = session.bag
    assert bag.name.endswith("_rci_driver")
    assert (bag / "rci_driver.mcap").is_file()
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in info["topics_with_message_count"]}
    assert counts == {t: len(m) for t, m in session.messages.items()}
    assert info["custom_data"]["rci_recorder.dropped"] == "0"
    assert info["custom_data"]["rci_recorder.ring_lost"] == "0"
    assert int(info["custom_data"]["rci_recorder.written"]) == sum(counts.values())
    from mcap.reader import make_reader

    with open(bag / "rci_driver.mcap", "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["rci_recorder"]["dropped"] == "0"
    assert {"parameters", "robot_model", "rosbag2"} <= set(meta)


def test_every_topic_with_its_name_and_qos(session):
    conns = session.connections
    for topic in (*STAMPED, *LATCHED_TOPICS):
        name = f"{NS}/{topic}"
        assert name in conns, (name, sorted(conns))
        offered = conns[name].ext.offered_qos_profiles
        live = session.qos[topic]
        assert len(offered) == 1 and len(live) == 1, (topic, offered, live)
        assert offered[0].reliability.name == live[0].reliability.name, topic
        assert offered[0].durability.name == live[0].durability.name, topic
        # discovery does not carry history and depth: those as the node declares them
        assert offered[0].history.name == "KEEP_LAST", topic
        assert offered[0].depth == (1 if topic in LATCHED_TOPICS else 10), topic
    assert conns[f"{NS}/robot_mode"].ext.offered_qos_profiles[0].durability.name == \
        "TRANSIENT_LOCAL"
    for name in ("/rci/loop", "/rci/parameters", "/rci/robot_model", "/rci/service_calls",
                 "/rosout"):
        assert name in conns, name


def test_stamped_topics_match_what_a_subscriber_received(session):
    for topic in STAMPED:
        got = [stamp_ns(m) for m in session.received[topic]]
        in_bag = [stamp_ns(m) for _t, m in session.messages[f"{NS}/{topic}"]]
        assert len(got) >= 3, topic
        missing_from_bag = set(got) - set(in_bag)
        assert not missing_from_bag, (topic, len(missing_from_bag))
        window = [s for s in in_bag if min(got) <= s <= max(got)]
        assert len(window) - len(got) <= slack(len(window)), (topic, len(window), len(got))
        assert len(in_bag) >= len(got)


def test_state_topic_counts_match_what_the_node_reported(session):
    """The node counts what it publishes (diagnostics: published <topic>) in the thread that
    publishes and records: the bag holds exactly that many before each diagnostics message."""
    diags = session.messages[f"{NS}/diagnostics"]
    assert len(diags) >= 10
    t_diag, last = diags[-1]
    for topic in ("joint_states", "robot_state", "wrench", "tcp_pose"):
        reported = int(link_value(last, f"published {topic}"))
        in_bag = sum(1 for t, _m in session.messages[f"{NS}/{topic}"] if t < t_diag)
        assert in_bag == reported, (topic, in_bag, reported)
    assert len(session.messages[f"{NS}/wrench_fc"]) == len(session.messages[f"{NS}/wrench"])
    links = len(session.messages[f"{NS}/link_statistics"])
    assert abs(links - len(diags)) <= 1, (links, len(diags))
    js = session.messages[f"{NS}/joint_states"]
    duration = (js[-1][0] - js[0][0]) * 1e-9
    # decimated to its 250 Hz, never more: each message's state (its stamp is the state's
    # receive time, as /rci/loop's log time) is at least 4 states after the one before
    loop_t = np.array([t for t, _m in session.messages["/rci/loop"]])
    loop_id = np.array([m.message_id for _t, m in session.messages["/rci/loop"]])
    stamps = np.array([stamp_ns(m) for _t, m in js])
    at = np.clip(np.searchsorted(loop_t, stamps), 1, len(loop_t) - 1)
    at -= np.abs(loop_t[at - 1] - stamps) < np.abs(loop_t[at] - stamps)
    assert np.abs(loop_t[at] - stamps).max() < 5_000  # ns: every message is one recorded state
    steps = np.diff(loop_id[at])
    assert steps.min() >= 4, np.bincount(steps)[:8]
    # how close to 250 Hz it keeps under load is bench_node's to measure (a host that stalls the
    # node makes it publish the newest due state, fewer: a fresh-clone CI with 165 s of steal
    # published 49 %); this floor says it kept publishing
    assert 0.2 * 250 * duration <= len(js)


def test_latched_topics(session):
    for topic in LATCHED_TOPICS:
        in_bag = [m.data for _t, m in session.messages[f"{NS}/{topic}"]]
        assert in_bag, topic
        assert in_bag[-1] == session.received[topic][-1].data, topic
    assert session.messages[f"{NS}/safety_stop"][-1][1].data == "NONE"


def test_loop_cycles_cover_the_session(session):
    loop = session.messages["/rci/loop"]
    span = (loop[-1][0] - loop[0][0]) * 1e-9
    js = session.messages[f"{NS}/joint_states"]
    assert span > 2.0 and span >= (js[-1][0] - js[0][0]) * 1e-9 - 0.1
    ids = np.array([m.message_id for _t, m in loop])
    assert np.all(np.diff(ids) >= 1)  # in order, each state once
    # how close to 1 kHz the simulator runs is the host's (a stalled simulator skips cycles: a
    # fresh-clone CI ran 94 %) and bench_loop's to measure: this floor only says it ran
    assert 0.5 * 1000 * span <= ids[-1] - ids[0] + 1, (ids[0], ids[-1], span)
    # every state from the first to the last (the first ones, queued while the node started,
    # arrive in a burst: their count, not their receive times, is what says none is missing)
    assert len(loop) >= 0.999 * (ids[-1] - ids[0] + 1), (len(loop), ids[0], ids[-1])
    moving = [m for _t, m in loop if m.command_sent]
    assert len(moving) > 100  # the MoveJoints goal


def test_service_calls_and_the_action_goal(session):
    rows = [m for _t, m in session.messages["/rci/service_calls"]]
    assert [(r.service, r.service_type) for r in rows] == \
        [(name, kind) for name, kind, _q, _a in session.calls]
    for row, (_name, _kind, req, resp) in zip(rows, session.calls, strict=True):
        request = yaml.safe_load(row.request_yaml)
        response = yaml.safe_load(row.response_yaml)
        assert row.success == resp.success
        assert response["success"] == resp.success and response["message"] == resp.message
        for field in req.get_fields_and_field_types():
            value = getattr(req, field)
            expected = list(value) if not isinstance(value, (bool, int, float, str)) else value
            assert request[field] == pytest.approx(expected), (row.service, field)
    refused = rows[2]
    assert not refused.success and "stiffness" in yaml.safe_load(refused.response_yaml)["message"]
    move = rows[4]
    assert move.success and len(yaml.safe_load(move.response_yaml)["final_positions"]) == 7


def console_lines(output: str) -> list[tuple[int, str]]:
    """(level, first line of the text) of every line the node's logger printed."""
    pattern = re.compile(r"^\[(\w+)\] \[[\d.]+\] \[" + re.escape(LOGGER) + r"\]: (.*)$", re.M)
    return [(LEVELS[m.group(1)], m.group(2).strip()) for m in pattern.finditer(output)]


def test_rosout_holds_every_line_the_node_logged(session):
    printed = console_lines(session.output)
    texts = [t for _lvl, t in printed]
    assert any(t.startswith("recording closed:") for t in texts), session.output
    # everything up to the bag's closing (the line saying so comes after it)
    printed = printed[:next(i for i, (_l, t) in enumerate(printed)
                            if t.startswith("recording closed:"))]
    logged = [(m.level, m.msg.splitlines()[0].strip()) for _t, m in session.messages["/rosout"]
              if m.name == LOGGER]
    assert collections.Counter(logged) == collections.Counter(printed)
    texts = [t for _lvl, t in logged]
    assert sum(t.startswith("rci_driver ready") for t in texts) == 1
    assert any(t.startswith("connected to the xMatePro7") for t in texts)
    assert any(t == f"recording to {session.bag}" for t in texts)
    assert any(lvl == 30 and t.startswith("command dropped:") for lvl, t in logged)


def test_diagnostics_report_the_recorder(session):
    received = [link_value(m, "path", "rci_driver: recording")
                for m in session.received["diagnostics"]]
    assert received and all(p == str(session.bag) for p in received)
    last = session.messages[f"{NS}/diagnostics"][-1][1]
    values = {k: link_value(last, k, "rci_driver: recording")
              for k in ("written", "dropped", "queue", "queue limit", "bytes")}
    assert int(values["written"]) > 1000 and values["dropped"] == "0"
    # the writer keeps up: what waits for it is far below the limit where messages are dropped
    queue, limit = int(values["queue"]), int(values["queue limit"])
    assert 0 <= queue < limit // 2, (queue, limit)
    assert int(values["bytes"]) > 0
    status = next(s for s in last.status if s.name == "rci_driver: recording")
    assert status.level == 0 and status.message == f"recording to {session.bag}"


def test_recording_off_writes_nothing(tmp_path):
    folder = tmp_path / "bags"
    rig = start_rig("xMatePro7", params={"realtime.priority": 0, "diagnostics_rate": 4.0,
                                         "recording.folder": str(folder)}, plugins=False)
    try:
        diag = rig.record(DiagnosticArray, "diagnostics")
        msg = diag.wait(lambda m: any(s.name == "rci_driver: recording" for s in m.status),
                        timeout=10.0)
        status = next(s for s in msg.status if s.name == "rci_driver: recording")
        assert status.message.startswith("off")
        assert rig.call(S.SetMotorPower, "set_motor_power", on=True).success
    finally:
        rc = rig.stop()
    assert rc == 0, rig.output()
    assert not folder.exists() or not any(folder.iterdir())
    assert "recording to" not in rig.output()
