"""Shared by the fault tests (test_faults_*.py): a simulator + node rig with the test plugins,
and small readers of what the node reports (controller_state, diagnostics, robot_state).

The rigs run the loop at SCHED_FIFO and give the simulated controller a loss threshold of 50
cycles instead of a real one's 10-20, so that a scheduling hiccup of this shared 2-core machine
does not trip a test about something else; the bursts and delays are chosen around 50.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray
from node_calls import PARAMS as NODE_PARAMS
from node_calls import reset, status, switch, wait_for
from node_harness import NodeUnderTest, rig_fixture, start_rig
from std_srvs.srv import Trigger

from rci_msgs import msg as M
from rci_msgs import srv as S

__all__ = ["LOSS_THRESHOLD", "PARAMS", "Trigger", "M", "S", "status", "switch", "wait_for",
           "make_rig", "fault_rig", "reset", "since", "diagnostic", "wait_diagnostic",
           "failed_state", "recover"]

LOSS_THRESHOLD = 50
PARAMS = {**NODE_PARAMS, "io_rate": 10.0}
# what every fault rig records: the tests read failures, diagnostics and states from these
RECORDED = {"controller_state": (M.ControllerState, "controller_state"),
            "diagnostics": (DiagnosticArray, "diagnostics"),
            "robot_state": (M.RobotState, "robot_state")}


def fault_options(**kw) -> dict:
    """NodeUnderTest arguments of a fault rig: PARAMS, LOSS_THRESHOLD and RECORDED, with the
    caller's params and recorders added."""
    return {"model": "xMatePro7", "loss_threshold": LOSS_THRESHOLD, **kw,
            "params": {**PARAMS, **kw.get("params", {})},
            "record": {**RECORDED, **kw.get("record", {})}}


def make_rig(**kw) -> NodeUnderTest:
    """A started fault rig (see fault_options)."""
    return start_rig(**fault_options(**kw))


def fault_rig(**kw):
    """The module's fault rig as a fixture (rig_fixture of fault_options)."""
    return rig_fixture(**fault_options(**kw))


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


def failed_state(rig: NodeUnderTest, name: str, timeout: float = 5.0, after: int | None = None):
    """The controller_state message that reports `name` failed: received after the mark `after`
    (rig.controller_state.mark() taken before the fault) or, without one, after the newest
    message that reported it running - never a failure from before a recovery."""
    states = rig.controller_state
    if after is None:
        msgs = list(states.messages)
        after = next((i + 1 for i in range(len(msgs) - 1, -1, -1)
                      if msgs[i].name == name and msgs[i].status == "running"), 0)
    return states.wait(lambda m: m.name == name and m.status == "failed", timeout=timeout,
                       after=after)


def recover(rig: NodeUnderTest, restored: str | None = None):
    """error_recovery, which must succeed (and restore `restored` when given)."""
    mark = rig.controller_state.mark()
    r = rig.call(Trigger, "error_recovery")
    assert r.success, r.message
    if restored:
        assert f"restored: started {restored}" in r.message, r.message
        rig.controller_state.wait(lambda m: m.name == restored and m.status == "running",
                                  after=mark)
        wait_for(lambda s: s["moving"] and not s["errors"], rig, what=f"{restored} moving")
    return r
