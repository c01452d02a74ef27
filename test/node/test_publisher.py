"""The node's state publisher never builds a backlog: when it falls behind the loop it publishes
the newest state, counts the due states it passed over, and still hands every state to the
recorder and sees every robot-mode change and error onset.

A real RealtimeProcess's shared memory (its child is not started: the test writes the log ring
as the child does) and a real rclpy node with the real publishers.
"""

from __future__ import annotations

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from rci_driver import protocol as wire  # noqa: E402
from rci_driver.node.publishers import KEEP_UP, StatePublisher  # noqa: E402
from rci_driver.realtime.rtprocess import RealtimeProcess  # noqa: E402

LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     reliability=ReliabilityPolicy.RELIABLE)


class Bag:
    """Collects what the publisher hands to the recorder."""

    def __init__(self) -> None:
        self.ids: list[int] = []
        self.lost = 0

    def write_loop_records(self, records, lost: int) -> None:
        self.ids += records["state"]["message_id"].tolist()
        self.lost += lost


@pytest.fixture
def rig():
    from rclpy.context import Context

    ctx = Context()  # its own: other modules keep the default context initialised
    rclpy.init(context=ctx)
    node = rclpy.create_node("publisher_under_test", context=ctx)
    rtp = RealtimeProcess("xMatePro7", "127.0.0.1", log_capacity=4096)
    onsets: list[int] = []
    rates = {"joint_states_rate": 1000.0, "robot_state_rate": 100.0, "wrench_rate": 0.0,
             "tcp_pose_rate": 0.0}
    frames = {"base": "base_link", "tcp": "tcp", "fc": "fc_frame"}
    pub = StatePublisher(node, rtp, "xMatePro7", [f"joint{i}" for i in range(1, 8)], frames,
                         rates, LATCHED, lambda: None, lambda: (True, 0, True),
                         lambda: onsets.append(1))
    pub.recorder = Bag()
    try:
        yield pub, rtp, onsets
    finally:
        rtp.close()
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def log_states(rtp, ids, mode=wire.RobotMode.IDLE, error_at=None) -> None:
    """Write states into the ring as the real-time child does."""
    for mid in ids:
        slot = rtp.ring.slot()
        slot["t_recv"] = 1000.0 + mid * 1e-3
        slot["response_ns"] = -1
        slot["state"]["message_id"] = mid
        slot["state"]["robot_mode"] = int(mode)
        slot["state"]["errors"] = 0
        if mid == error_at:
            slot["state"]["errors"][wire.ErrorBit.COLLISION] = 1
        rtp.ring.commit()


def test_behind_it_publishes_the_newest_state_and_counts_the_skipped(rig):
    pub, rtp, onsets = rig
    periods = pub._periods()
    assert periods == {"joint_states": 1, "robot_state": 10}
    log_states(rtp, range(1, 31))
    log_states(rtp, range(31, 301), wire.RobotMode.MOVE, error_at=150)  # 300 behind
    due, newest = pub._drain(periods)
    assert int(newest["message_id"]) == 300
    # per topic the newest KEEP_UP due states, oldest first (robot_state's grid: 1, 11, .., 291)
    k = KEEP_UP
    assert [(topics, int(rec["message_id"])) for topics, rec, _ in due] == sorted(
        [(["robot_state"], 291 - 10 * i) for i in range(k)]
        + [(["joint_states"], 300 - i) for i in range(k)], key=lambda x: x[1])
    assert pub.skipped == {"joint_states": 300 - k, "robot_state": 30 - k, "wrench": 0,
                           "tcp_pose": 0}
    for topics, rec, t in due:
        pub._publish(rec, t, topics, True)
    assert pub.published["joint_states"] == k and pub.published["robot_state"] == k
    assert pub.recorder.ids == list(range(1, 301)) and pub.recorder.lost == 0  # every state
    assert pub._robot_mode == wire.RobotMode.MOVE and onsets == [1]  # seen though not published
    # caught up: the next state is published, nothing more is skipped
    log_states(rtp, [301], wire.RobotMode.MOVE)
    due, _ = pub._drain(periods)
    assert [(t, int(rec["message_id"])) for t, rec, _ in due] == [
        (["joint_states", "robot_state"], 301)]  # on robot_state's grid too
    assert pub.skipped["joint_states"] == 300 - k
    assert pub._drain(periods) is None  # nothing new


@pytest.mark.parametrize("tf_rate, every", [(100.0, 10), (1000.0, 1), (2000.0, 1), (0.0, None)])
def test_tf_goes_with_joint_states_at_most_at_tf_rate(rig, tf_rate, every):
    """joint_states at 1 kHz: /tf with every `every`-th of them (the same state and stamp),
    never more often than joint_states; tf_rate 0: no /tf."""
    pub, rtp, _ = rig
    pub.rates["tf_rate"] = tf_rate
    tf: list[tuple[int, object]] = []
    pub.on_joint_states = lambda state, stamp: tf.append((int(state.message_id), stamp))
    for mid in range(1, 101):  # one state per wake-up, as when the publisher keeps up
        log_states(rtp, [mid])
        due, _ = pub._drain(pub._periods())
        for topics, rec, t in due:
            pub._publish(rec, t, topics, True)
    assert pub.published["joint_states"] == 100
    if every is None:
        assert tf == []
        return
    assert [mid for mid, _ in tf] == list(range(1, 101, every))
    from rci_driver.node import convert

    for mid, stamp in tf:  # the joint_states message's stamp (log_states: t_recv)
        assert stamp == convert.stamp(1000.0 + mid * 1e-3)


def test_it_sleeps_until_the_next_due_state_at_most_every_two_ms(rig):
    """joint_states at 1 kHz: a wake-up every MIN_WAKE (2 ms, two states), not every state;
    robot_state alone at 100 Hz: until the next due state is expected (10 ms after the last
    one published, DUE_MARGIN after it), at most MAX_WAKE; no state yet: MAX_WAKE."""
    import time

    from rci_driver.node.publishers import DUE_MARGIN, MAX_WAKE, MIN_WAKE

    pub, rtp, _ = rig
    assert pub._sleep_for(pub._periods(), time.monotonic()) == MAX_WAKE  # nothing read yet
    woke = time.monotonic()
    now = time.time()
    slot = rtp.ring.slot()
    slot["t_recv"], slot["response_ns"], slot["state"]["message_id"] = now, -1, 1
    rtp.ring.commit()
    due, _ = pub._drain(pub._periods())
    for topics, rec, t in due:
        pub._publish(rec, t, topics, True)
    assert MIN_WAKE - 0.001 < pub._sleep_for(pub._periods(), woke) <= MIN_WAKE
    pub.rates["joint_states_rate"] = 0.0  # robot_state at 100 Hz only: next due is id 11
    wait = pub._sleep_for(pub._periods(), woke)
    assert abs(wait - (now + 0.010 + DUE_MARGIN - time.time())) < 0.001, wait
    pub.rates["robot_state_rate"] = 1.0  # the next due state a second away
    assert pub._sleep_for(pub._periods(), woke) == MAX_WAKE


def test_at_sched_fifo_it_sleeps_at_least_half_as_long_as_it_worked(rig):
    """A wake-up that worked 4 ms, the next due state already there: at normal priority the
    publisher sleeps the least it does (0.2 ms), at SCHED_FIFO half of the 4 ms (FIFO_REST), so
    that under any load it leaves a core's normal processes a third of it."""
    import time

    from rci_driver.node.publishers import FIFO_REST, MAX_WAKE

    pub, rtp, _ = rig
    slot = rtp.ring.slot()
    slot["t_recv"], slot["response_ns"], slot["state"]["message_id"] = time.time() - 0.005, -1, 1
    rtp.ring.commit()
    pub._drain(pub._periods())  # the next due state (id 2) was expected 4 ms ago
    woke = time.monotonic() - 0.004
    assert pub._sleep_for(pub._periods(), woke) < 0.0005
    pub.fifo = True
    wait = pub._sleep_for(pub._periods(), woke)
    assert FIFO_REST * 0.004 <= wait < min(FIFO_REST * 0.005, MAX_WAKE), wait


def test_the_skipped_count_reaches_the_diagnostics(rig):
    from rci_driver.node import diagnostics
    from rci_driver.realtime.records import STATUS_DTYPE

    pub, rtp, _ = rig
    log_states(rtp, range(1, KEEP_UP + 5))  # 4 more than the publisher takes at once
    pub._drain(pub._periods())
    status = np.zeros((), STATUS_DTYPE)
    status["connected"] = 1
    rtp.status_shm.write(status)
    inp = diagnostics.Inputs(status=pub.reader.read(), monitor=pub.monitor, realtime={},
                             motor_power=True, safety_stop=0, controller="",
                             controller_status="", controller_message="", dropped_commands=0,
                             dropped_since_last=0, last_drop="", tcp_connected=True,
                             tcp_requests=0, published=dict(pub.published),
                             skipped=dict(pub.skipped))
    link = next(s for s in diagnostics.diagnostics(inp) if s.name == "rci_driver: link")
    values = {kv.key: kv.value for kv in link.values}
    assert values["skipped joint_states"] == "4" and values["skipped robot_state"] == "0"
