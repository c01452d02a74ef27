"""Calls on a running node rig (node_harness.NodeUnderTest) that the node and fault tests share:
status, waits, controller switches, actions.
"""

from __future__ import annotations

import time

import numpy as np
from geometry_msgs.msg import Pose
from node_harness import wait_future

from rci_driver.node.convert import quaternion
from rci_msgs import srv as S

# The machine running the tests is shared: the loop gets a real-time priority and the simulated
# controller tolerates longer runs of lost cycles than a real one (20), so that a scheduling
# hiccup does not fail a test about something else. Timing is measured in bench/bench_node.py.
PARAMS = {"realtime.priority": 70, "diagnostics_rate": 5.0,
          "controllers.joint_position.speed_factor": 0.3}



def status(rig) -> dict:
    return rig.sim.control.status()



def wait_for(predicate, rig, timeout: float = 5.0, what: str = "") -> dict:
    deadline = time.monotonic() + timeout
    while True:
        s = status(rig)
        if predicate(s):
            return s
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what or predicate}: {s['robot_mode']}, "
                                 f"errors {s['errors']}, q {s['q']}")
        time.sleep(0.02)



def switch(rig, name: str) -> S.SwitchController.Response:
    r = rig.call(S.SwitchController, "switch_controller", name=name)
    assert r.success, (r.message, status(rig)["last_error"])
    return r



def action(rig, kind, name: str, goal, cancel_after: float | None = None, timeout=30.0):
    client = rig.action_client(kind, name)
    assert client.wait_for_server(10.0)
    feedback = []
    fut = client.send_goal_async(goal, feedback_callback=lambda m: feedback.append(m.feedback))
    handle = wait_future(fut, 10.0, f"{name} goal")
    assert handle.accepted
    if cancel_after is not None:
        time.sleep(cancel_after)  # how far into the motion the cancel comes (not a wait)
        wait_future(handle.cancel_goal_async(), 10.0, f"{name} cancel")
    res = wait_future(handle.get_result_async(), timeout, f"{name} result")
    return res.status, res.result, feedback



def pose_msg(T) -> Pose:
    p = Pose()
    p.position.x, p.position.y, p.position.z = (float(v) for v in T[:3, 3])
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = quaternion(T)
    return p



def tcp(s) -> np.ndarray:
    return np.reshape(s["tcp_pose"], (4, 4))

