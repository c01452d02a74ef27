"""What TF and robot_description cost the node's publisher thread (not the 1 kHz loop, which runs
in the real-time child): TfPublisher.publish per state (quaternions + refill + rclpy publish of one
TFMessage), beside the JointState publish it follows, with a subscriber in a second process-local
node; and the URDF generation (done at start and on set_tcp / set_load).

    .venv/bin/python bench/bench_tf.py [--model xMatePro7] [--calls 20000]
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "test"))

from bench_loop import percentiles_us  # noqa: E402
from helpers import ros_env  # noqa: E402

os.environ.update(ros_env())

import rclpy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from rci_driver import protocol as wire  # noqa: E402
from rci_driver.description import urdf  # noqa: E402
from rci_driver.kinematics import RobotModel  # noqa: E402
from rci_driver.node import convert  # noqa: E402
from rci_driver.node.tf_publisher import TfPublisher  # noqa: E402
from rci_driver.spec import load_spec  # noqa: E402

SUBSCRIBER = """
import rclpy, signal
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from tf2_msgs.msg import TFMessage
n = [0, 0]
rclpy.init()
node = rclpy.create_node("bench_tf_sub")
node.create_subscription(TFMessage, "/tf", lambda m: n.__setitem__(0, n[0] + 1),
                         QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
node.create_subscription(JointState, "joint_states", lambda m: n.__setitem__(1, n[1] + 1), 10)
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
print(n[0], n[1])
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--model", default="xMatePro7")
    ap.add_argument("--calls", type=int, default=20000)
    a = ap.parse_args()
    spec = load_spec(a.model)
    model = RobotModel(spec)
    sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER], stdout=subprocess.PIPE, text=True)
    rclpy.init()
    node = rclpy.create_node("bench_tf")
    tf = TfPublisher(node, spec, "left_", model)
    js_pub = node.create_publisher(JointState, "joint_states", 10)
    js = JointState()
    js.name = [f"left_joint{i + 1}" for i in range(spec.n)]
    packing = wire.JointPacking(spec.wire_slots)
    rec = wire.new_state()
    rng = np.random.default_rng(0)
    t_tf = np.empty(a.calls, dtype=np.int64)
    t_js = np.empty(a.calls, dtype=np.int64)
    deadline = time.monotonic() + 10.0
    while (tf.pub.get_subscription_count() == 0 or js_pub.get_subscription_count() == 0) \
            and time.monotonic() < deadline:
        time.sleep(0.05)
    for k in range(a.calls):
        packing.pack(rec["q"], rng.uniform(spec.q_min, spec.q_max))
        state = wire.RobotState(rec, packing)
        stamp = convert.stamp(time.time())
        t0 = time.perf_counter_ns()
        js.header.stamp = stamp
        convert.fill_joint_state(js, state)
        js_pub.publish(js)
        t1 = time.perf_counter_ns()
        tf.publish(state, stamp)
        t2 = time.perf_counter_ns()
        t_js[k], t_tf[k] = t1 - t0, t2 - t1
        if k % 10 == 9:
            time.sleep(0.001)  # ~1 kHz bursts: the publisher thread's pace at joint_states 1 kHz
    t_urdf = []
    for _ in range(50):
        t0 = time.perf_counter_ns()
        urdf(spec, "left_", model.flange_T_tcp, model.load)
        t_urdf.append(time.perf_counter_ns() - t0)
    time.sleep(1.0)  # let the subscriber drain (no assertion here: a benchmark)
    sub.send_signal(signal.SIGINT)
    got = sub.communicate(timeout=30)[0].split()
    load = os.getloadavg()
    print(f"{a.model}: {a.calls} states, load average {load[0]:.2f} {load[1]:.2f} (2 cores)")
    print(f"  JointState fill+publish : {percentiles_us(t_js)}")
    print(f"  TF publish ({spec.n + 1} transforms): {percentiles_us(t_tf)}")
    print(f"  URDF generation         : {percentiles_us(np.array(t_urdf))}")
    print(f"  received by the subscriber process: /tf {got[0]}, joint_states {got[1]} of "
          f"{a.calls}")
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
