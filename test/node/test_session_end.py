"""The end of a session is in the bag: at SIGINT when idle and at SIGTERM during a motion, every
state the real-time child received is recorded, up to the moment it stopped listening.

How "the last state the simulator sent to the node" is found: the simulator streams at 1 kHz
whether anyone listens or not, so this test samples (time, message_id) from the simulator while
it watches the node's UDP socket (/proc/net/udp). Every state the simulator had sent by the last
moment the socket was seen open reached the node (a lower bound of what it received: this
process may see the closing late, never early). The bag's last /rci/loop cycle must be within
10 ms (10 states) of it, and the ids in between must be all there.
"""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import poll_until
from node_harness import start_rig, wait_future

rclpy = pytest.importorskip("rclpy")

from rci_msgs.action import MoveJoints  # noqa: E402
from rci_msgs.srv import SetMotorPower  # noqa: E402

PARAMS = {"realtime.priority": 70, "diagnostics_rate": 5.0}
END_SLACK = 10  # states (10 ms): the bound between the bag's end and the stream's


def udp_bound(address: str, port: int) -> bool:
    """Whether a UDP socket is bound to address:port on this machine (/proc/net/udp)."""
    a, b, c, d = (int(x) for x in address.split("."))
    local = f"{d:02X}{c:02X}{b:02X}{a:02X}:{port:04X}"
    with open("/proc/net/udp") as f:
        return any(line.split()[1] == local for line in f.readlines()[1:])


class StreamClock:
    """(monotonic time, message_id) samples of the simulator, taken in a thread, so that the id
    at any moment of the test can be read off (ids advance one per ms)."""

    def __init__(self, sim) -> None:
        self.sim = sim
        self.samples: list[tuple[float, float, int]] = []  # (t before, t after, id)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            t0 = time.monotonic()
            mid = int(self.sim.control.status()["message_id"])
            self.samples.append((t0, time.monotonic(), mid))
            self._stop.wait(0.002)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def id_before(self, t: float) -> int:
        """A lower bound of the id the simulator had sent by time t: the last sample that was
        complete by then."""
        before = [mid for _t0, t1, mid in self.samples if t1 <= t]
        assert before, "no sample of the simulator before the socket closed"
        return before[-1]


def end_of_session(tmp_path: Path, sig: int, moving: bool):
    rig = start_rig("xMatePro7", params=PARAMS, plugins=False, recording=tmp_path,
                    loss_threshold=200)
    clock = None
    t_open = 0.0
    try:
        local = ("127.0.0.1", rig.sim.client_port)  # where the node's real-time child listens
        assert udp_bound(*local)
        assert rig.call(SetMotorPower, "set_motor_power", on=True).success
        if moving:
            client = rig.action_client(MoveJoints, "move_joints")
            assert client.wait_for_server(10.0)
            q = np.array(rig.sim.control.status()["q"])
            goal = MoveJoints.Goal(positions=(q + 0.6).tolist(), speed_factor=0.2)
            assert wait_future(client.send_goal_async(goal), 10.0, "goal").accepted
            poll_until(lambda: rig.sim.control.status()["robot_mode"] == "MOVE", 10.0,
                       "the move to start")
            time.sleep(0.3)  # into the motion: the signal comes while it runs (not a wait)
        clock = StreamClock(rig.sim)
        rig.proc.send_signal(sig)

        def closed() -> bool:  # the child stops listening; the socket was still open at t_open
            nonlocal t_open
            t = time.monotonic()
            if not udp_bound(*local):
                return True
            t_open = t
            return False

        poll_until(closed, 20.0, "the node's UDP socket to close", interval=0.0005)
        assert rig.proc.wait(20) == 0, rig.output()
        t_exit = time.monotonic()
        poll_until(lambda: clock.samples[-1][0] > t_exit, 2.0, "a sample after the exit")
        clock.close()
        id_exit = clock.id_before(t_open)
    finally:
        if clock is not None:
            clock.close()
        rc = rig.stop()
    assert rc == 0, rig.output()
    return recorded_cycles(tmp_path), id_exit, rig.output()


def recorded_cycles(folder: Path) -> np.ndarray:
    from rosbags.highlevel import AnyReader

    bags = list(folder.iterdir())
    assert len(bags) == 1, bags
    with AnyReader([bags[0]]) as r:
        conns = [c for c in r.connections if c.topic == "/rci/loop"]
        return np.array([r.deserialize(raw, c.msgtype).message_id
                         for c, _t, raw in r.messages(connections=conns)], dtype=np.int64)


def check(ids: np.ndarray, id_exit: int, output: str) -> None:
    assert len(ids) > 200, (len(ids), output)
    gaps = np.diff(ids)
    assert np.all(gaps >= 1), "cycles out of order or twice"
    missing = int(np.sum(gaps - 1))
    assert missing == 0, f"{missing} states missing between {ids[0]} and {ids[-1]}"
    assert ids[-1] >= id_exit - END_SLACK, (
        f"the bag ends at state {ids[-1]}, the stream was at {id_exit} when the node's "
        f"real-time child stopped: {id_exit - ids[-1]} states (ms) missing at the end")


def test_sigint_when_idle_keeps_the_end_of_the_session(tmp_path):
    ids, id_exit, output = end_of_session(tmp_path, signal.SIGINT, moving=False)
    check(ids, id_exit, output)
    assert "Failed to publish log message" not in output, output
    assert "Traceback" not in output, output


def test_sigterm_during_a_motion_keeps_the_end_of_the_session(tmp_path):
    ids, id_exit, output = end_of_session(tmp_path, signal.SIGTERM, moving=True)
    check(ids, id_exit, output)
    assert "Failed to publish log message" not in output, output
    assert "Traceback" not in output, output


def test_the_bag_is_compressed_as_recording_compression_says(tmp_path):
    """lz4 (a quarter of zstd's CPU): every chunk of the bag is lz4, and an independent reader
    (rosbags) reads every cycle of the session from it."""
    from mcap.reader import make_reader

    rig = start_rig("xMatePro7", params={**PARAMS, "recording.compression": "lz4"},
                    plugins=False, recording=tmp_path)
    try:
        sent = rig.sim.control.status()["counters"]["states_sent"]  # the node is connected
        poll_until(lambda: rig.sim.control.status()["counters"]["states_sent"] > sent + 1500,
                   10.0, "1.5 s of states")
    finally:
        rc = rig.stop()
    assert rc == 0, rig.output()
    ids = recorded_cycles(tmp_path)
    assert len(ids) > 1000, len(ids)
    assert np.all(np.diff(ids) == 1), "cycles missing, out of order or twice"
    (mcap_file,) = next(tmp_path.iterdir()).glob("*.mcap")
    with open(mcap_file, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert chunks and {c.compression for c in chunks} == {"lz4"}, chunks
