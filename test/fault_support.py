"""Shared by the fault tests (test_faults_*.py): a simulator + node rig with the test plugins,
and small readers of what the node reports (controller_state, diagnostics, robot_state).

The rigs run the loop at SCHED_FIFO and give the simulated controller a loss threshold of 50
cycles instead of a real one's 10-20, so that a scheduling hiccup of this shared 2-core machine
does not trip a test about something else; the bursts and delays are chosen around 50.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray
from node_calls import status, switch, wait_for
from node_harness import NodeUnderTest
from std_srvs.srv import Trigger

from rci_msgs import msg as M
from rci_msgs import srv as S

__all__ = ["LOSS_THRESHOLD", "PARAMS", "Trigger", "M", "S", "status", "switch", "wait_for",
           "make_rig", "reset", "since", "diagnostic", "wait_diagnostic", "failed_state", "recover"]

LOSS_THRESHOLD = 50
PARAMS = {"realtime.priority": 70, "diagnostics_rate": 5.0, "io_rate": 10.0,
          "controllers.joint_position.speed_factor": 0.3}


def make_rig(**kw) -> NodeUnderTest:
    """A started rig that records controller_state, diagnostics and robot_state."""
    params = {**PARAMS, **kw.pop("params", {})}
    rig = NodeUnderTest("xMatePro7", params=params, loss_threshold=LOSS_THRESHOLD, **kw)
    rig.start()
    watch(rig)
    return rig


def watch(rig: NodeUnderTest) -> None:
    rig.controller_state = rig.record(M.ControllerState, "controller_state")
    rig.diagnostics = rig.record(DiagnosticArray, "diagnostics")
    rig.robot_state = rig.record(M.RobotState, "robot_state")


def reset(rig: NodeUnderTest) -> None:
    """No controller, no errors, no faults, motors on, the initial pose."""
    try:
        rig.call(Trigger, "stop_move")
    except TimeoutError as e:
        raise AssertionError(f"{e}; node output:\n{rig.output()[-3000:]}") from None
    rig.sim.control.release_estop()
    rig.sim.control.reset(motors_on=True)
    wait_for(lambda s: not s["errors"] and s["motor_on"], rig)
    for name in ("controller_state", "diagnostics", "robot_state"):
        if hasattr(rig, name):
            getattr(rig, name).clear()


def since(recorder):
    """The recorder, emptied: its next wait() sees only messages from now on."""
    recorder.clear()
    return recorder


def diagnostic(msg, name: str):
    """(level int, message, values dict) of 'rci_driver: <name>' in a DiagnosticArray, or None."""
    for s in msg.status:
        if s.name == f"rci_driver: {name}":
            return s.level[0], s.message, {kv.key: kv.value for kv in s.values}
    return None


def wait_diagnostic(rig: NodeUnderTest, name: str, predicate, timeout: float = 5.0):
    """The first diagnostics entry `name` (level, message, values) that satisfies predicate."""
    m = rig.diagnostics.wait(lambda m: (d := diagnostic(m, name)) is not None and predicate(*d),
                             timeout=timeout)
    return diagnostic(m, name)


def failed_state(rig: NodeUnderTest, name: str, timeout: float = 5.0):
    """The controller_state message that reports `name` failed."""
    return rig.controller_state.wait(lambda m: m.name == name and m.status == "failed",
                                     timeout=timeout)


def recover(rig: NodeUnderTest, restored: str | None = None):
    """error_recovery, which must succeed (and restore `restored` when given)."""
    r = rig.call(Trigger, "error_recovery")
    assert r.success, r.message
    if restored:
        assert f"restored: started {restored}" in r.message, r.message
        rig.controller_state.wait(lambda m: m.name == restored and m.status == "running")
        wait_for(lambda s: s["moving"] and not s["errors"], rig, what=f"{restored} moving")
    return r
