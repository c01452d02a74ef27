"""robot_description and TF from the real node against the real simulator (both processes), read
by an rclpy client: /tf composes to the measured tcp_pose, the latched topics reach late
subscribers, the description follows set_tcp, frames and joints carry the prefix.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from node_harness import rig_fixture, start_rig

rclpy = pytest.importorskip("rclpy")

from geometry_msgs.msg import Pose, PoseStamped  # noqa: E402
from rcl_interfaces.srv import GetParameters  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402
from urdf_parser_py.urdf import URDF  # noqa: E402

from rci_driver.description import frame_names, joint_names, urdf  # noqa: E402
from rci_driver.geometry import xyz_quat_to_pose  # noqa: E402
from rci_driver.kinematics import RobotModel, dh_placement  # noqa: E402
from rci_driver.spec import load_spec  # noqa: E402
from rci_msgs import srv as S  # noqa: E402

MODEL, PREFIX = "xMate3", "left_"
SPEC = load_spec(MODEL)
TOL = 1e-9
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     reliability=ReliabilityPolicy.RELIABLE)
TF_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
# RIHS01 of tf2_msgs/msg/TFMessage as ROS 2 Jazzy's own tf2_msgs has it (seen in the type hash
# of /tf and /tf_static endpoints of Jazzy nodes, e.g. static_transform_publisher).
UPSTREAM_TFMESSAGE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"


rig = rig_fixture(MODEL, plugins=False, params={
    "realtime.priority": 0, "joint_prefix": PREFIX, "joint_states_rate": 50.0,
    "tcp_pose_rate": 50.0, "robot_state_rate": 10.0, "wrench_rate": 0.0,
    # config/driver.yaml's joint arrays are 7 wide (xMatePro7): one value per joint here
    "at_connect.collision.thresholds": SPEC.collision_max.tolist(),
    "at_connect.joint_impedance.stiffness": SPEC.joint_impedance_max.tolist(),
    "controllers.joint_impedance.stiffness": (SPEC.joint_impedance_max / 2).tolist()})


def stamp_of(msg) -> tuple[int, int]:
    return msg.header.stamp.sec, msg.header.stamp.nanosec


def matrix(t) -> np.ndarray:
    """4x4 of a geometry_msgs Transform or Pose."""
    if hasattr(t, "translation"):
        p, o = t.translation, t.rotation
    else:
        p, o = t.position, t.orientation
    return xyz_quat_to_pose((p.x, p.y, p.z), (o.x, o.y, o.z, o.w))


def compose(dynamic: TFMessage, static: TFMessage, root: str, tip: str) -> np.ndarray:
    """root -> tip through the tree both messages describe (every frame has one parent)."""
    parent = {t.child_frame_id: t for t in [*dynamic.transforms, *static.transforms]}
    T, frame = np.eye(4), tip
    while frame != root:
        t = parent[frame]
        T = matrix(t.transform) @ T
        frame = t.header.frame_id
    return T


def parameter(rig, name: str) -> str:
    return rig.call(GetParameters, "get_parameters", names=[name]).values[0].string_value


def pose(xyz, quat) -> Pose:
    p = Pose()
    p.position.x, p.position.y, p.position.z = xyz
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = quat
    return p


def test_our_tf2_msgs_has_upstreams_type_hash():
    import tf2_msgs

    share = Path(tf2_msgs.__file__).resolve().parents[4] / "share" / "tf2_msgs" / "msg"
    data = json.loads((share / "TFMessage.json").read_text())
    hashes = {h["type_name"]: h["hash_string"] for h in data["type_hashes"]}
    assert hashes["tf2_msgs/msg/TFMessage"] == UPSTREAM_TFMESSAGE_HASH
    assert (share / "TFMessage.msg").read_text().split() == [
        "geometry_msgs/TransformStamped[]", "transforms"]
    assert Path(sys.prefix).resolve() in share.parents or "/opt/ros" in str(share)


def test_description_and_tf_static_reach_a_late_subscriber(rig):
    """Both were published when the node started (before its services answered)."""
    desc = rig.record(String, "robot_description", LATCHED).wait(timeout=10.0)
    assert desc.data == urdf(SPEC, PREFIX)
    assert parameter(rig, "robot_description") == desc.data
    static = rig.record(TFMessage, "/tf_static", LATCHED).wait(timeout=10.0)
    frames = frame_names(SPEC.n, PREFIX)
    assert [(t.header.frame_id, t.child_frame_id) for t in static.transforms] == [
        (frames[SPEC.n], frames[SPEC.n + 1])]
    i = SPEC.n - 1
    flange = dh_placement(SPEC.dh_a[i], SPEC.dh_alpha[i], SPEC.dh_d[i], SPEC.dh_theta[i])
    assert np.abs(matrix(static.transforms[0].transform) - flange.homogeneous).max() < TOL
    robot = URDF.from_xml_string(desc.data.encode())
    js = rig.record(JointState, "joint_states").wait(timeout=10.0)
    moving = [j.name for j in robot.joints if j.type != "fixed"]
    assert list(js.name) == moving == joint_names(SPEC.n, PREFIX)
    assert js.header.frame_id in ("base_link", f"{PREFIX}base_link")


def test_tf_composes_to_the_measured_tcp_pose(rig):
    """At random joint angles and with a tool: base_link -> tcp through /tf and /tf_static equals
    tcp_pose of the same state (same stamp) to 1e-9; every joint_states stamp has its /tf."""
    rng = np.random.default_rng(5)
    ours = RobotModel(SPEC)
    static = rig.record(TFMessage, "/tf_static", LATCHED).wait(timeout=10.0)
    frames = frame_names(SPEC.n, PREFIX)
    tool = (0.02, -0.01, 0.12), (math.sin(0.2), 0.0, 0.0, math.cos(0.2))
    try:
        for k in range(4):
            if k == 2:  # a tool from here on
                r = rig.call(S.SetTcp, "set_tcp", flange_to_tcp=pose(*tool))
                assert r.success, r.message
                ours.set_tcp(xyz_quat_to_pose(*tool))
            q = rng.uniform(SPEC.q_min, SPEC.q_max) * 0.8
            tf = rig.record(TFMessage, "/tf", TF_QOS)
            tcp = rig.record(PoseStamped, "tcp_pose")
            js = rig.record(JointState, "joint_states")
            rig.sim.control.set_joint_positions(q.tolist())
            want = ours.fk(q)
            measured = tcp.wait(lambda m, w=want: np.abs(matrix(m.pose) - w).max() < 1e-6,
                                timeout=10.0)
            at = stamp_of(measured)
            dynamic = tf.wait(lambda m, at=at: stamp_of(m.transforms[0]) == at, timeout=10.0)
            assert {t.header.stamp.sec for t in dynamic.transforms} == {measured.header.stamp.sec}
            T = compose(dynamic, static, frames[0], frames[-1])
            err = np.abs(T - matrix(measured.pose)).max()
            assert err < TOL, (k, err)
            assert measured.header.frame_id in (frames[0], "base_link")
            last = stamp_of(js.wait(lambda m, at=at: stamp_of(m) > at, timeout=10.0))
            tf.wait(lambda m, last=last: stamp_of(m.transforms[0]) == last, timeout=10.0)
    finally:
        r = rig.call(S.SetTcp, "set_tcp", flange_to_tcp=pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
        assert r.success, r.message


def test_description_follows_set_tcp_and_is_read_only(rig):
    early = rig.record(String, "robot_description", LATCHED)
    early.wait(lambda m: m.data == urdf(SPEC, PREFIX), timeout=10.0)  # no tool (yet)
    xyz, quat = (0.0, 0.0, 0.15), (0.0, 0.0, math.sin(0.3), math.cos(0.3))
    T = xyz_quat_to_pose(xyz, quat)
    want = urdf(SPEC, PREFIX, T)
    try:
        assert rig.call(S.SetTcp, "set_tcp", flange_to_tcp=pose(xyz, quat)).success
        early.wait(lambda m: m.data == want, timeout=10.0)  # re-published to who listens
        late = rig.record(String, "robot_description", LATCHED).wait(timeout=10.0)
        assert late.data == want  # and latched for who comes later
        assert parameter(rig, "robot_description") == want
        joint = URDF.from_xml_string(late.data.encode()).joint_map[f"{PREFIX}tcp_joint"]
        assert joint.origin.xyz == list(xyz) and abs(joint.origin.rpy[2] - 0.6) < 1e-12
        res = rig.set_params(robot_description="<robot name='x'/>")
        assert not res[0].successful and "generated from config/robots" in res[0].reason
        assert parameter(rig, "robot_description") == want
    finally:
        r = rig.call(S.SetTcp, "set_tcp", flange_to_tcp=pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
        assert r.success, r.message
    early.wait(lambda m: m.data == urdf(SPEC, PREFIX), timeout=10.0)


def test_tf_and_description_in_the_session_bag(tmp_path):
    """Recording on: /tf goes out as the pre-serialized bytes through the recording publisher;
    what a subscriber got over DDS, the bag holds too (read back by rosbags from its embedded
    schemas), and /tf_static and robot_description are there."""
    from rosbags.highlevel import AnyReader

    rig = start_rig("xMatePro7", plugins=False, recording=tmp_path, namespace="/bagged",
                    params={"realtime.priority": 0, "joint_prefix": "r_",
                            "joint_states_rate": 100.0})
    try:
        tf = rig.record(TFMessage, "/tf", TF_QOS)  # /tf is global: other arms' too

        def ours(m) -> bool:
            return m.transforms[0].header.frame_id == "r_base_link"
        got = [tf.wait(ours, timeout=10.0)]
        first = stamp_of(got[0].transforms[0])
        got.append(tf.wait(lambda m: ours(m) and stamp_of(m.transforms[0]) > first,
                           timeout=10.0))
    finally:
        rc = rig.stop()
    assert rc == 0, rig.output()
    (bag,) = list(tmp_path.iterdir())
    with AnyReader([bag]) as r:
        topics = {c.topic: c.msgtype for c in r.connections}
        assert topics["/tf"] == topics["/tf_static"] == "tf2_msgs/msg/TFMessage"
        assert topics["/bagged/robot_description"] == "std_msgs/msg/String"
        recorded = {}
        for conn, _t, raw in r.messages(connections=[c for c in r.connections
                                                     if c.topic in ("/tf", "/tf_static")]):
            m = r.deserialize(raw, conn.msgtype)
            key = (conn.topic, m.transforms[0].header.stamp.sec,
                   m.transforms[0].header.stamp.nanosec)
            recorded[key] = [(t.header.frame_id, t.child_frame_id,
                              t.transform.rotation.x, t.transform.rotation.w) for t in m.transforms]
    assert sum(1 for k in recorded if k[0] == "/tf_static") == 1
    for m in got:
        key = ("/tf", *stamp_of(m.transforms[0]))
        assert recorded[key] == [(t.header.frame_id, t.child_frame_id, t.transform.rotation.x,
                                  t.transform.rotation.w) for t in m.transforms]
    assert recorded[key][0][:2] == ("r_base_link", "r_link1")
    assert recorded[key][-1][:2] == ("r_flange", "r_tcp")


def test_description_follows_set_load(rig):
    """The payload enters the last link's inertial (as the model adds it): mass and centre."""
    desc = rig.record(String, "robot_description", LATCHED)
    last = f"{PREFIX}link{SPEC.n}"
    base_mass = SPEC.links[-1].mass

    def mass_of(m) -> float:
        return URDF.from_xml_string(m.data.encode()).link_map[last].inertial.mass

    desc.wait(lambda m: mass_of(m) == base_mass, timeout=10.0)
    try:
        r = rig.call(S.SetLoad, "set_load", mass=1.5, center=[0.0, 0.0, 0.05],
                     inertia=[0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.01])
        assert r.success, r.message
        m = desc.wait(lambda m: abs(mass_of(m) - base_mass - 1.5) < 1e-12, timeout=10.0)
        com = URDF.from_xml_string(m.data.encode()).link_map[last].inertial.origin.xyz
        flange_z = SPEC.dh_d[-1] + 0.05  # the load's centre in the link frame
        want = (base_mass * SPEC.links[-1].com[2] + 1.5 * flange_z) / (base_mass + 1.5)
        assert abs(com[2] - want) < 1e-12
        assert parameter(rig, "robot_description") == m.data
    finally:
        r = rig.call(S.SetLoad, "set_load", mass=0.0, center=[0.0, 0.0, 0.0],
                     inertia=[0.0] * 9)  # the field is float64[9]
        assert r.success, r.message
    desc.wait(lambda m: mass_of(m) == base_mass, timeout=10.0)
