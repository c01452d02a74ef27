"""TF as robot_state_publisher would send it for our URDF: `/tf` with every joint's transform and
the TCP at the joint_states rate, `/tf_static` with the fixed ones, frames prefixed.

`/tf` (depth 100): `p base_link -> p link1 -> ... -> p link<n>` (each DH placement times Rz(q_i),
q the measured joint angles of the state joint_states carries, same stamp) and `p flange ->
p tcp` (the current tool: SetCoor can change it while the node runs, so it is not static).
`/tf_static` (depth 1, transient local: a late subscriber gets it), once, every fixed transform in
one message: `p link<n> -> p flange`.

Called from the state publisher's thread (not the 1 kHz loop, which runs in the real-time child
process). One message is built once and refilled: only stamps and rotations change per call, the
rotations as quaternion products in numpy (placement quaternion times (0, 0, sin q/2, cos q/2)).
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import TransformStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from tf2_msgs.msg import TFMessage

from rci_driver.description import frame_names
from rci_driver.model import dh_placement

from . import convert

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
        self.msg = TFMessage()
        self._joints = [_transform(frames[i], frames[i + 1], placements[i][:3, 3])
                        for i in range(n)]
        self._tcp = _transform(frames[n + 1], frames[n + 2])
        self._tool = None
        self.msg.transforms = [*self._joints, self._tcp]
        self.published = 0
        static = _transform(frames[n], frames[n + 1], dh[-1].translation,
                            convert.quaternion(dh[-1].homogeneous))
        static.header.stamp = node.get_clock().now().to_msg()
        self.pub_static.publish(TFMessage(transforms=[static]))

    def publish(self, state, stamp) -> None:
        """The transforms of one state (wire.RobotState: state.q measured), stamped `stamp`."""
        tool = self.model.flange_T_tcp
        if tool is not self._tool:  # set_tcp replaces the array
            self._tool = tool
            _set(self._tcp, tool[:3, 3], convert.quaternion(tool))
        np.multiply(state.q, 0.5, out=self._half)
        np.sin(self._half, out=self._s)
        np.cos(self._half, out=self._c)
        a, s, c, r = self._quat, self._s, self._c, self._rot
        # a (x) (0, 0, s, c)
        r[:, 0] = a[:, 0] * c + a[:, 1] * s
        r[:, 1] = a[:, 1] * c - a[:, 0] * s
        r[:, 2] = a[:, 2] * c + a[:, 3] * s
        r[:, 3] = a[:, 3] * c - a[:, 2] * s
        for t, (x, y, z, w) in zip(self._joints, r.tolist(), strict=True):
            t.header.stamp = stamp
            rot = t.transform.rotation
            rot.x, rot.y, rot.z, rot.w = x, y, z, w
        self._tcp.header.stamp = stamp
        self.pub.publish(self.msg)
        self.published += 1
