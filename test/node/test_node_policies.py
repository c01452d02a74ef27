"""The node's motions under both of the simulator's command policies (the real controller's
exact rule for which command runs is not published; docs/sim.md, "Which command runs"), with
the state stream stalling 2-8 ms every few hundred ms. A representative subset of
test_node_control.py (the two actions); the full set under both policies would double that
module's time.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from node_harness import rig_fixture

rclpy = pytest.importorskip("rclpy")

from node_calls import PARAMS, action, pose_msg, reset, status, tcp  # noqa: E402

from rci_msgs.action import MoveCartesian, MoveJoints  # noqa: E402

HICCUPS = dict(every_ms=300, min_ms=2, max_ms=8, mode="burst")


rig = rig_fixture(params=PARAMS, loss_threshold=200,
                  vary=("command_policy", ["arrival", "first-per-id"]))


@pytest.fixture(autouse=True)
def fresh(rig):
    reset(rig)
    rig.sim.control.set_hiccups(**HICCUPS, seed=5)
    yield
    rig.sim.control.clear_faults()


def test_move_joints_and_move_cartesian_with_state_stalls(rig):
    assert status(rig)["command_policy"] == rig.command_policy
    q0 = np.array(status(rig)["q"])
    goal = q0 + np.array([0.15, -0.1, 0.1, 0.1, 0.0, -0.1, 0.2])
    _, res, _ = action(rig, MoveJoints, "move_joints",
                       MoveJoints.Goal(positions=goal.tolist(), speed_factor=0.3))
    assert res.success, (res.message, status(rig)["last_error"])
    np.testing.assert_allclose(status(rig)["q"], goal, atol=2e-3)
    T = tcp(status(rig)).copy()
    T[:3, 3] += (0.03, -0.02, -0.04)
    _, res, _ = action(rig, MoveCartesian, "move_cartesian",
                       MoveCartesian.Goal(target=pose_msg(T), speed_factor=0.5, elbow=math.nan))
    assert res.success, (res.message, status(rig)["last_error"])
    np.testing.assert_allclose(tcp(status(rig))[:3, 3], T[:3, 3], atol=2e-3)
    st = status(rig)
    assert not st["errors"]
    assert st["faults"]["hiccups"]["hiccups"] >= 2  # the stalls happened during the motions
    assert st["command_timing"]["missed"] >= 2  # and the loop sent nothing while they lasted
