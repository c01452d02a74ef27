"""The session bag through faults: a command burst past the loss threshold (bit 19, then
error_recovery), the state stream pausing, the TCP connection dropped, an e-stop during a motion.
Read back with rosbags: /rci/loop holds every state the controller sent except exactly those the
faults kept from the node (dropped or paused datagrams), from before the first fault to after
the last recovery, with the fault itself (bit 19) in it.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from fault_support import (  # noqa: E402
    LOSS_THRESHOLD,
    Trigger,
    failed_state,
    make_rig,
    recover,
    reset,
    status,
    switch,
    wait_for,
)

from rci_driver.recording import bagread  # noqa: E402


def run_for(rig, commands: int) -> None:
    """The scenario's motion between events: until the simulator has executed `commands` more
    commands (a wall-clock wait gives a host that stalls the simulator fewer)."""
    start = status(rig)["counters"]["commands_executed"]
    wait_for(lambda s: s["counters"]["commands_executed"] >= start + commands, rig, timeout=30.0,
             what=f"{commands} commands executed")


def test_the_bag_keeps_every_state_around_faults(tmp_path):
    rig = make_rig(recording=tmp_path)
    try:
        reset(rig)
        switch(rig, "test_sine")
        run_for(rig, 500)  # the scenario: the bag holds half a second of motion before the faults
        t_first = time.time()
        mark = rig.controller_state.mark()
        rig.sim.control.loss_burst(LOSS_THRESHOLD * 3, direction="command")
        failed_state(rig, "test_sine", after=mark)
        recover(rig, restored="test_sine")
        rig.sim.control.loss_burst(30, direction="state")  # lost on the way: not recorded
        wait_for(lambda s: s["faults"]["state"]["burst_remaining"] == 0, rig,
                 what="the state burst's end")
        run_for(rig, 300)  # the scenario: the motion runs on between the faults
        connections = status(rig)["counters"]["tcp_connections"]
        rig.sim.control.drop_tcp()
        wait_for(lambda s: s["counters"]["tcp_connections"] > connections, rig,
                 what="the node's new TCP connection")
        run_for(rig, 500)  # as above
        mark = rig.controller_state.mark()
        rig.sim.control.estop("ESTOP")
        failed_state(rig, "test_sine", after=mark)
        rig.sim.control.release_estop()
        recover(rig, restored="test_sine")
        assert rig.call(Trigger, "stop_move").success
        rig.sim.control.pause_stream(0.4)  # idle: nothing sent, nothing recorded
        wait_for(lambda s: not s["stream_paused"], rig, what="the pause's end")
        t_last = time.time()
        time.sleep(0.5)  # the scenario: the bag goes on half a second past the last event
        st = status(rig)
    finally:
        assert rig.stop() == 0, rig.output()[-3000:]
        log = rig.output()
    bags = sorted(tmp_path.glob("*_rci_driver"))
    assert len(bags) == 1, bags
    cycles = bagread.loop_cycles(bags[0])
    ids = np.unique(cycles["message_id"])
    assert cycles["t"][0] < t_first and cycles["t"][-1] > t_last, log[-4000:]
    span = int(ids[-1] - ids[0] + 1)
    missing = span - len(ids)
    not_sent = st["faults"]["state"]["dropped"] + st["counters"]["states_paused"]
    gaps = [(int(a), int(b - a - 1)) for a, b in zip(ids[:-1], ids[1:]) if b - a > 1]
    assert missing <= not_sent, (missing, not_sent, gaps)  # the rest arrived, and all of it is here
    # the burst and the pause are real gaps, as long as the simulator says: nothing stands in
    # for what was not sent (the 0.4 s pause is 400 cycles, fewer when the host stalls the
    # simulator, which then skips cycles: 274 and 185 in two CI runs)
    assert st["faults"]["state"]["dropped"] >= 30 and st["counters"]["states_paused"] > 0, st
    assert missing == not_sent, (missing, not_sent, gaps)
    bit19 = cycles["errors"][:, 19]
    assert bit19.any() and not bit19[-100:].any()  # the fault, and the recovery after it
    after = cycles["t"] > t_last
    assert cycles["command_sent"][~after].sum() > 1000


@pytest.fixture
def small_disk(tmp_path):
    """A 1 MiB tmpfs: a disk that fills within a few seconds of recording (root only)."""
    import subprocess

    folder = tmp_path / "disk"
    folder.mkdir()
    out = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(folder)],
                         capture_output=True, text=True)
    if out.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {out.stderr.strip()}")
    yield folder
    subprocess.run(["umount", "-l", str(folder)], check=False)


def test_a_disk_that_fills_shows_in_diagnostics_while_control_goes_on(small_disk):
    from fault_support import wait_diagnostic

    rig = make_rig(recording=small_disk, params={"joint_states_rate": 1000.0,
                                                 "robot_state_rate": 1000.0})
    try:
        reset(rig)
        switch(rig, "test_sine")
        level, message, _ = wait_diagnostic(rig, "recording", lambda lv, *_: lv == 2,
                                            timeout=30.0)
        assert "writing the bag failed" in message and "No space left" in message, message
        before = status(rig)["counters"]["commands_executed"]
        wait_for(lambda s: s["counters"]["commands_executed"] > before + 500, rig,
                 what="the motion going on with the disk full")
        s = status(rig)
        assert s["moving"] and not s["errors"], s
        state = rig.controller_state.latest()
        assert state.name == "test_sine" and state.status == "running", state
    finally:
        rc = rig.stop()
    assert rc == 0, rig.output()[-3000:]
