"""Network faults on the UDP link between the simulated controller and the node, during a
motion: random loss (1, 5, 20 %), bursts shorter and longer than the controller's loss
threshold, delay with jitter, duplicated and reordered datagrams.

Below the threshold the motion goes on and the node's diagnostics show the degradation; above
it the controller raises bit 19 (kInstabilityDetection), the node names it, holds, stays up,
and error_recovery brings the motion back.
"""

from __future__ import annotations

import time

import pytest

rclpy = pytest.importorskip("rclpy")

from fault_support import (  # noqa: E402
    LOSS_THRESHOLD,
    M,
    failed_state,
    fault_rig,
    recover,
    reset,
    since,
    status,
    switch,
    wait_diagnostic,
    wait_for,
)

BIT19 = "kInstabilityDetection"
# loss counted against thresholds while test_sine runs at 1 kHz: a host stall adds misses
pytestmark = pytest.mark.host_timing


rig = fault_rig(record={"link": (M.LinkStatistics, "link_statistics")})


@pytest.fixture(autouse=True)
def moving(rig):
    """Each test runs with test_sine moving joint 1 and the counters at zero."""
    reset(rig)
    switch(rig, "test_sine")
    rig.sim.control.reset_counters()
    since(rig.link)
    yield
    rig.sim.control.clear_faults()


def still_moving(rig) -> dict:
    """The motion went on: no error bit, the controller running, the node up."""
    s = status(rig)
    assert s["moving"] and not s["errors"], (s["errors"], s["last_error"])
    assert rig.proc.poll() is None
    m = since(rig.controller_state).wait(timeout=2.0)
    assert (m.name, m.status) == ("test_sine", "running"), m
    return s


@pytest.mark.slow
@pytest.mark.parametrize("rate,level", [(0.01, 0), (0.05, 1), (0.20, 2)])
def test_random_loss_below_the_threshold(rig, rate, level):
    rig.sim.control.set_packet_loss(rate, seed=7, direction="both")
    time.sleep(1.5)  # the scenario: 1500 cycles under loss (the bounds below count on them)
    s = still_moving(rig)
    missed = s["counters"]["missed_cycles"]
    # both directions lose; on a busy machine a few dozen cycles are missed without loss too
    assert 0.5 * rate * 1500 < missed < 4 * rate * 1500 + 60, missed
    assert s["counters"]["longest_miss_run"] < LOSS_THRESHOLD
    lvl, msg, values = wait_diagnostic(rig, "link", lambda lvl, msg, v: int(
        v.get("missed cycles", 0)) > 0 and v["moving"] == "True")
    assert float(values["robot success rate"]) < 1.0
    # 1 % stays OK (>= 95 %), 5 % is a WARN or worse, 20 % an ERROR (< 90 %)
    if level:
        wait_diagnostic(rig, "link", lambda lvl, msg, v: lvl >= level and "success rate" in msg)
    ls = rig.link.wait(lambda m: m.missed_cycles > 0)
    assert ls.success_rate < 1.0


def test_burst_shorter_than_the_threshold(rig):
    n = LOSS_THRESHOLD - 20
    rig.sim.control.loss_burst(n, direction="state")
    wait_for(lambda s: s["faults"]["state"]["burst_remaining"] == 0, rig, what="the burst's end")
    s = still_moving(rig)
    assert s["faults"]["state"]["dropped"] == n
    ls = rig.link.wait(lambda m: m.longest_miss_run >= n)
    assert ls.longest_miss_run < LOSS_THRESHOLD
    rig.sim.control.loss_burst(n, direction="command")
    wait_for(lambda s: s["faults"]["command"]["burst_remaining"] == 0
             and s["counters"]["longest_miss_run"] >= n, rig, what="the burst's end, counted")
    s = still_moving(rig)
    assert n <= s["counters"]["longest_miss_run"] < LOSS_THRESHOLD


@pytest.mark.parametrize("fault", ["command burst", "state burst", "command delay"])
def test_beyond_the_threshold_bit19_named_held_recovered(rig, fault):
    c = rig.sim.control
    if fault == "command burst":
        c.loss_burst(LOSS_THRESHOLD * 3, direction="command")
    elif fault == "state burst":  # far shorter than the loop's 100 ms without any state (by
        # 45 ms: with a 20 ms margin a stalled host made it the client's timeout in a CI run)
        c.loss_burst(LOSS_THRESHOLD + 5, direction="state")
    else:  # every command arrives too late to be executed
        c.set_delay(5.0, direction="command")
    m = failed_state(rig, "test_sine")
    assert BIT19 in m.message, m.message
    c.clear_faults()
    s = status(rig)
    assert s["errors"] == [BIT19] and not s["moving"]
    wait_diagnostic(rig, "robot", lambda lvl, msg, v: lvl == 2 and BIT19 in msg)
    assert rig.proc.poll() is None
    recover(rig, restored="test_sine")
    time.sleep(0.3)  # the scenario: the recovered motion runs a while
    still_moving(rig)


def not_answered(values: dict) -> int:
    """States the loop did not answer: older than one answered (a copy or a reordered one), or
    queued behind a newer one when it read them (a copy that came in the same cycle)."""
    return int(values.get("stale states skipped", 0)) + int(values.get("states passed over", 0))


@pytest.mark.parametrize("fault", ["delay", "duplicate", "reorder"])
def test_delay_duplicates_reordering_below_the_threshold(rig, fault):
    c = rig.sim.control
    if fault == "delay":
        c.set_delay(0.3, jitter_ms=0.3, direction="both")
    elif fault == "duplicate":
        c.set_duplicate_rate(0.2, direction="both")
    else:
        c.set_reorder_rate(0.2, direction="both")
    time.sleep(1.0)  # the scenario: 1000 cycles under the fault
    s = still_moving(rig)
    faults = s["faults"]
    if fault == "delay":
        assert faults["state"]["delayed"] > 500 and faults["command"]["delayed"] > 500
    elif fault == "duplicate":
        assert s["counters"]["duplicate_commands"] > 50  # the controller ignored the copies
        wait_diagnostic(rig, "link", lambda lvl, msg, v: not_answered(v) > 50)
    else:
        assert faults["state"]["reordered"] > 50
        wait_diagnostic(rig, "link", lambda lvl, msg, v: not_answered(v) > 20)
