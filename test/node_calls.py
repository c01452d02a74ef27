"""Calls on a running node rig (node_harness.NodeUnderTest) that the node and fault tests share:
status, waits, a reset between tests, controller switches, actions.
"""

from __future__ import annotations

import time

import numpy as np
from geometry_msgs.msg import Pose
from helpers import poll_until
from node_harness import wait_future
from std_srvs.srv import Trigger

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
    """The first simulator status that satisfies predicate (AssertionError naming `what`)."""
    seen: list[dict] = []

    def holds() -> bool:
        seen[:] = [status(rig)]
        return predicate(seen[0])

    poll_until(holds, timeout, what or str(predicate), interval=0.02,
               detail=lambda: f"{seen[0]['robot_mode']}, errors {seen[0]['errors']}, "
                              f"q {seen[0]['q']}")
    return seen[0]


def reset(rig) -> None:
    """No controller, no errors, no faults, motors on, the initial pose; the rig's recorders
    (controller_state, diagnostics, robot_state where it has them) emptied."""
    try:
        rig.call(Trigger, "stop_move")
    except TimeoutError as e:
        raise AssertionError(f"{e}; node output:\n{rig.output()[-3000:]}") from None
    rig.sim.control.release_estop()
    rig.sim.control.reset(motors_on=True)
    wait_for(lambda s: not s["errors"] and s["motor_on"], rig, what="a reset simulator")
    for name in ("controller_state", "diagnostics", "robot_state"):
        if hasattr(rig, name):
            getattr(rig, name).clear()


def wait_subscribed(*publishers, timeout: float = 5.0) -> None:
    """Each publisher has matched a subscription (discovery done: what it publishes now is
    delivered, where a message published before discovery is lost)."""
    for pub in publishers:
        poll_until(pub.get_subscription_count, timeout, f"a subscriber of {pub.topic_name}")


def set_params_ok(rig, **values) -> None:
    """Set node parameters that must be accepted: a restore in a `finally` that failed unseen
    would leave the module's next test another node."""
    results = rig.set_params(**values)
    assert all(r.successful for r in results), [(k, r.reason) for k, r in zip(values, results)]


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

