"""TF as robot_state_publisher would send it for our URDF: `/tf` with every joint's transform and
the TCP at the joint_states rate, `/tf_static` with the fixed ones, frames prefixed.

`/tf` (depth 100): `p base_link -> p link1 -> ... -> p link<n>` (each DH placement times Rz(q_i),
q the measured joint angles of the state joint_states carries, same stamp) and `p flange ->
p tcp` (the current tool: SetCoor can change it while the node runs, so it is not static).
`/tf_static` (depth 1, transient local: a late subscriber gets it), once, every fixed transform in
one message: `p link<n> -> p flange`.

Called from the state publisher's thread (not the 1 kHz loop, which runs in the real-time child
process). The /tf message is serialized once; per state only its stamps and rotations change, so
they are written into those bytes in place (struct.pack_into at offsets found once from sentinel
values) and the bytes are published: rclpy's serialization of the 8 nested transforms alone cost
~50 us, this whole call ~10 us (bench/bench_tf.py). The rotations are quaternion products in
numpy: placement quaternion times (0, 0, sin q/2, cos q/2).
"""

from __future__ import annotations

import struct

import numpy as np
from geometry_msgs.msg import TransformStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from tf2_msgs.msg import TFMessage

from rci_driver.description import frame_names
from rci_driver.kinematics import dh_placement
from rci_driver.node import convert
from rci_driver.recording import serialize

TF_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
TF_STATIC_QOS = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                           reliability=ReliabilityPolicy.RELIABLE)


def _transform(parent: str, child: str, xyz=(0.0, 0.0, 0.0), xyzw=(0.0, 0.0, 0.0, 1.0)):
    t = TransformStamped()
    t.header.frame_id = parent
    t.child_frame_id = child
    _set(t, xyz, xyzw)
    return t


def _set(t: TransformStamped, xyz, xyzw) -> None:
    tr, r = t.transform.translation, t.transform.rotation
    tr.x, tr.y, tr.z = (float(v) for v in xyz)
    r.x, r.y, r.z, r.w = (float(v) for v in xyzw)


_STAMP, _ROT, _POSE = struct.Struct("<iI"), struct.Struct("<4d"), struct.Struct("<7d")


def _offset(data: bytes, packed: bytes) -> int:
    at = data.find(packed)
    if at < 0 or data.find(packed, at + 1) >= 0:
        raise RuntimeError("TF message layout: a sentinel value is not unique")  # cannot happen
    return at


class TfPublisher:
    def __init__(self, node, spec, prefix: str, model, create_publisher=None) -> None:
        """model: the RobotModel whose flange_T_tcp is the controller's tool (robot.model)."""
        self.node = node
        self.model = model
        n = self.n = spec.n
        frames = frame_names(n, prefix)
        dh = [dh_placement(spec.dh_a[i], spec.dh_alpha[i], spec.dh_d[i], spec.dh_theta[i])
              for i in range(n)]
        placements = [np.eye(4)] + [M.homogeneous for M in dh[:-1]]  # of joint 1..n
        self._quat = np.array([convert.quaternion(T) for T in placements])  # (n, 4) x y z w
        self._half = np.empty(n)
        self._s = np.empty(n)
        self._c = np.empty(n)
        self._rot = np.empty((n, 4))
        create = create_publisher or node.create_publisher
        self.pub = create(TFMessage, "/tf", TF_QOS)
        self.pub_static = create(TFMessage, "/tf_static", TF_STATIC_QOS)
        # The /tf message with sentinels in every field that changes, serialized; the offsets
        # of those fields in the bytes.
        joints = [_transform(frames[i], frames[i + 1], placements[i][:3, 3],
                             [1e3 + 4 * i + j + 0.125 for j in range(4)]) for i in range(n)]
        tcp = _transform(frames[n + 1], frames[n + 2], [2e3 + j + 0.125 for j in range(3)],
                         [3e3 + j + 0.125 for j in range(4)])
        sentinel_sec = 0x5A5A0000
        for k, tr in enumerate([*joints, tcp]):
            tr.header.stamp.sec, tr.header.stamp.nanosec = sentinel_sec + k, 0x3C3C0000 + k
        data = serialize(TFMessage(transforms=[*joints, tcp]))
        self._buf = bytearray(data)
        self._at_stamp = [_offset(data, _STAMP.pack(sentinel_sec + k, 0x3C3C0000 + k))
                          for k in range(n + 1)]
        self._at_rot = [_offset(data, _ROT.pack(*[1e3 + 4 * i + j + 0.125 for j in range(4)]))
                        for i in range(n)]
        self._at_tcp = _offset(data, _POSE.pack(*[2e3 + j + 0.125 for j in range(3)],
                                                *[3e3 + j + 0.125 for j in range(4)]))
        self._tool = None
        self.published = 0
        static = _transform(frames[n], frames[n + 1], dh[-1].translation,
                            convert.quaternion(dh[-1].homogeneous))
        static.header.stamp = node.get_clock().now().to_msg()
        self.pub_static.publish(TFMessage(transforms=[static]))

    def publish(self, state, stamp) -> None:
        """The transforms of one state (wire.RobotState: state.q measured), stamped `stamp`."""
        buf = self._buf
        tool = self.model.flange_T_tcp
        if tool is not self._tool:  # set_tcp replaces the array
            self._tool = tool
            _POSE.pack_into(buf, self._at_tcp, *tool[:3, 3].tolist(), *convert.quaternion(tool))
        np.multiply(state.q, 0.5, out=self._half)
        np.sin(self._half, out=self._s)
        np.cos(self._half, out=self._c)
        a, s, c, r = self._quat, self._s, self._c, self._rot
        # a (x) (0, 0, s, c)
        r[:, 0] = a[:, 0] * c + a[:, 1] * s
        r[:, 1] = a[:, 1] * c - a[:, 0] * s
        r[:, 2] = a[:, 2] * c + a[:, 3] * s
        r[:, 3] = a[:, 3] * c - a[:, 2] * s
        for at, rot in zip(self._at_rot, r.tolist(), strict=True):
            _ROT.pack_into(buf, at, *rot)
        sec, nsec = stamp.sec, stamp.nanosec
        for at in self._at_stamp:
            _STAMP.pack_into(buf, at, sec, nsec)
        self.pub.publish(bytes(buf))
        self.published += 1
