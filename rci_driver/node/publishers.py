"""The publishing thread: reads every state the real-time process logged and publishes them at
the configured rates.

A plain thread, not executor callbacks (the cheapest way found to publish at 1 kHz from
Python). It wakes when the next due state is expected, at most every MIN_WAKE (2 ms: at 1 kHz
two states a wake-up; a wake-up itself costs more than a state) and at least every MAX_WAKE.
Each wake-up it drains the child's log ring: every state goes to the recorder, in
order; the topics get only the newest due states (at most KEEP_UP per topic per wake-up), and
the due states passed over are counted in `skipped` (diagnostics show it). So a publisher that
cannot keep up (a slow machine, rates too high) never builds a backlog: what it publishes is at
most one wake-up old. State topics are decimations of the 1 kHz stream: a topic at rate r is
published on every k-th state, k = round(1 / (r * cycle time)), counted by message_id (the cycle
time is the arm's, from its spec).
Stamps are the time the loop received the state (time.time() in the real-time process).
After publishing, every RECORD_EVERY, it has the recorder drain what it queued (Recorder.nudge)
until just before it wakes up again: the recorder's work, and the GIL it holds, then fall in
this thread's sleep.
Diagnostics, link statistics and controller state go out at diagnostics_rate from here too.
It runs at SCHED_FIFO `priority` (realtime.publisher_priority, below the loop's) when the OS
grants it: at normal priority a wake-up waited behind every busy process of the machine (the
hog, the subscribers), and the topics were late by as much. There it sleeps at least
FIFO_REST times as long as it worked, so that it never holds a core from the normal processes
for long, whatever the load (what it has no time for it skips, and counts).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from geometry_msgs.msg import PoseStamped, WrenchStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from rci_driver import protocol as wire
from rci_driver.node import convert
from rci_driver.node.cdr_writers import JointStateWriter, RobotStateWriter
from rci_driver.node.status import LinkMonitor, StatusReader
from rci_driver.scheduling import raise_thread
from rci_msgs.msg import LinkStatistics
from rci_msgs.msg import RobotState as RobotStateMsg

MONITOR_PERIOD = 0.2  # s between the link monitor's reads of the log ring
BATCH = 200  # states taken from the ring at once
KEEP_UP = 4  # due states published per topic and wake-up: the newest four (a wake-up every
# MIN_WAKE finds two at 1 kHz; more when it came late: a publisher that keeps up must not drop one
# on every timer jitter)
MIN_WAKE = 0.002  # s from one wake-up to the next at least: at 1 kHz the states of 2 ms go out
# together. A wake-up's first state costs this thread ~440 µs of CPU here, the second ~200 (cold
# caches after the sleep), and the node at 1 kHz needed a whole core waking for each state
MAX_WAKE = 0.01  # s: robot-mode changes, error onsets and the recorder wait at most this long
DUE_MARGIN = 0.0003  # s after the expected arrival of the next due state before waking for it
RECORD_EVERY = 0.01  # s: the recorder drains after a wake-up this often: ~0.5 ms of its work in
# this thread's sleep (after every wake-up, its fixed per-batch cost, ~0.1 ms of numpy in the
# loop records' encoding, came 500 times a second); after every wake-up while it is behind
NUDGE_MARGIN = 0.0002  # s before this thread wakes up that the recorder's drain stops
STALE_AFTER = 0.5  # s without a state before robot_state says connected: false
FIFO_REST = 0.5  # at SCHED_FIFO: the sleep after a wake-up's work, at least this times the work


class StatePublisher:
    def __init__(self, node, rtp, model: str, joint_names: list[str], frames: dict,
                 rates: dict[str, float], qos_latched, diagnostics_cb: Callable[[], None],
                 tcp_status: Callable[[], tuple[bool | None, int | None, bool]],
                 on_error_onset: Callable[[], None], create_publisher=None,
                 priority: int = 0) -> None:
        """`create_publisher(type, topic, qos)`: node.create_publisher unless given (the
        driver's SessionBag.publisher records what is published). `priority`: SCHED_FIFO of
        this thread (0: normal)."""
        self.node = node
        self.priority = priority
        self.fifo = False  # granted (the thread sets it)
        self.scheduling = "not started"  # what the OS gave this thread (diagnostics)
        self.rtp = rtp
        self.recorder = None  # recording.Recorder: gets every loop record this thread drains
        self.model = model
        self.frames = frames
        self.rates = rates  # shared dict, changed by parameter callbacks
        self.cycle = rtp.spec.cycle_time  # s between states
        self.reader = StatusReader(rtp)
        self.monitor = LinkMonitor(rtp.ring, late_s=self.cycle)
        self.diagnostics_cb = diagnostics_cb
        self.tcp_status = tcp_status
        self.on_error_onset = on_error_onset
        create = create_publisher or node.create_publisher
        self.pub = {
            "joint_states": create(JointState, "joint_states", 10),
            "robot_state": create(RobotStateMsg, "robot_state", 10),
            "wrench": create(WrenchStamped, "wrench", 10),
            "wrench_fc": create(WrenchStamped, "wrench_fc", 10),
            "tcp_pose": create(PoseStamped, "tcp_pose", 10),
            "robot_mode": create(String, "robot_mode", qos_latched),
            "link_statistics": create(LinkStatistics, "link_statistics", 10),
        }
        self._rs = RobotStateMsg()
        self._rs.header.frame_id = frames["base"]
        self._rs_filler = convert.RobotStateFiller(rtp.packing, model)
        # the same messages written straight into their bytes (the 1 kHz path; cdr_writers)
        self._js_bytes = JointStateWriter(rtp.packing, joint_names, frames["base"])
        self._rs_bytes = RobotStateWriter(rtp.packing, model, frames["base"])
        self._last_id = {k: -(10**9) for k in ("joint_states", "robot_state", "wrench", "tcp_pose")}
        self._robot_mode: int | None = None
        self._errors_seen = False
        self.published = dict.fromkeys(self._last_id, 0)
        self.skipped = dict.fromkeys(self._last_id, 0)  # due states not published (behind)
        self.drained = 0  # states read from the ring while publishing (what the two count over)
        # (state, stamp) with a joint_states message, at most tf_rate (TF), on the same grid
        self.on_joint_states = None
        self._last_tf_id = -(10**9)
        self._tail = 0  # the next ring record to read (start(), this thread, then close())
        self._newest: tuple[int, float] | None = None  # (message_id, t_recv) of the last read
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rci-publisher", daemon=True)

    def start(self) -> None:
        """The states the child received before (while the driver connected) go into the
        recording only: published now they would be stale."""
        head = self.rtp.ring.head
        if self.recorder is None:
            self._tail = head
        while self._tail < head:
            records, self._tail, lost = self.rtp.read_log(self._tail, min(BATCH, head - self._tail))
            self.recorder.write_loop_records(records, lost)
        self._thread.start()

    def close(self) -> None:
        """Stop publishing, then hand what is left in the ring to the recorder: after the
        real-time child has stopped (Driver.close), that is the end of the session."""
        self._stop.set()
        if self._thread.ident is not None:  # not started when the driver failed before start()
            self._thread.join(2.0)
        if self.recorder is not None and not self._thread.is_alive():
            while True:
                records, self._tail, lost = self.rtp.read_log(self._tail, BATCH)
                if not (len(records) or lost):
                    break
                self.recorder.write_loop_records(records, lost)

    # -- the loop ---------------------------------------------------------------------------------
    def _period(self, rate: float) -> int:
        """A publish rate as a whole number of cycles, at least one (a state is published once)."""
        return max(1, round(1.0 / (rate * self.cycle)))

    def _periods(self) -> dict[str, int]:
        r = self.rates
        out = {}
        for topic in ("joint_states", "robot_state", "wrench", "tcp_pose"):
            rate = r.get(topic + "_rate", 0.0)
            if rate > 0:
                out[topic] = self._period(rate)
        return out

    def _raise(self) -> None:
        if self.priority <= 0:
            self.scheduling = "normal"
            return
        problem = raise_thread(self.priority)
        self.fifo = not problem
        self.scheduling = f"SCHED_FIFO {self.priority}" if self.fifo else f"normal ({problem})"
        if problem:
            self.node.get_logger().warn(f"state publisher: normal scheduling; {problem}")

    def _run(self) -> None:
        self._raise()
        next_diag = time.monotonic()
        next_monitor = time.monotonic()
        next_stale = 0.0
        last_record = time.monotonic()
        next_nudge = 0.0
        last_state = None
        while not self._stop.is_set():
            now = time.monotonic()
            nudge = False
            if now >= next_monitor:
                next_monitor = now + MONITOR_PERIOD
                self.monitor.update()
            diag_rate = self.rates.get("diagnostics_rate", 0.0)
            if diag_rate > 0 and now >= next_diag:
                next_diag = now + 1.0 / diag_rate
                if not self._guard("diagnostics", self.diagnostics_cb):
                    return
            periods = self._periods()
            drained = self._drain(periods)
            if drained is not None:
                last_record = now
                due, last_state = drained
                for topics, rec, t_recv in due:
                    if not self._guard("publishing", self._publish, rec, t_recv, topics, True):
                        return
                if self.recorder is not None and (now >= next_nudge or self.recorder.behind):
                    next_nudge = now + RECORD_EVERY
                    nudge = True
            elif now - last_record > STALE_AFTER and now > next_stale:
                # No state: say so once a second on robot_state (its values are then stale, or
                # zero when the controller never answered).
                next_stale = now + 1.0
                if last_state is None:
                    last_state = wire.new_state()
                stamp = convert.stamp(time.time())
                if not self._guard("publishing", self._robot_state, last_state, stamp, False):
                    return
            wait = self._sleep_for(periods, now)
            wait = min(wait, max(0.0, next_diag - time.monotonic()) + 0.0001, MONITOR_PERIOD)
            if nudge:  # its writes now, in this thread's sleep, done before it ends
                self.recorder.nudge(time.monotonic() + wait - NUDGE_MARGIN)
            self._stop.wait(wait) if wait > 0.002 else time.sleep(wait)

    def _sleep_for(self, periods: dict[str, int], woke: float) -> float:
        """Until the next due state is expected (DUE_MARGIN after it), but MIN_WAKE after the
        wake-up at `woke` at least and MAX_WAKE at most: at 100 Hz a wake-up a state, at 1 kHz
        one every 2 ms."""
        worked = time.monotonic() - woke
        soonest = max(MIN_WAKE - worked, FIFO_REST * worked if self.fifo else 0.0, 0.0002)
        if not periods or self._newest is None:
            return max(soonest, MAX_WAKE)
        mid, t_recv = self._newest
        due = min(self._last_id[topic] + k for topic, k in periods.items())
        wait = t_recv + (due - mid) * self.cycle + DUE_MARGIN - time.time()
        return min(max(wait, soonest), MAX_WAKE)

    def _guard(self, what: str, fn, *args) -> bool:
        """Run fn; log what failed; False once the ROS context is gone (the thread ends)."""
        try:
            fn(*args)
        except Exception as e:  # noqa: BLE001 - keep publishing; at shutdown the context goes first
            if not self.node.context.ok():
                return False
            self.node.get_logger().error(f"{what}: {type(e).__name__}: {e}",
                                         throttle_duration_sec=10.0)
        return True

    def _drain(self, periods: dict[str, int]) -> tuple[list, object] | None:
        """Read every new record of the ring (all to the recorder); None if there was none.
        Returns ([(topics, state, t_recv)] to publish, oldest first, the newest state): per
        topic the newest KEEP_UP due states; the older due ones are counted as skipped. The
        latched robot mode and the error onset see every state."""
        keep: dict[int, tuple] = {}  # message_id -> (topics, chunk of states, index, t_recv)
        chosen = {topic: [] for topic in periods}  # message_ids, oldest first
        newest = None
        while True:
            records, self._tail, lost = self.rtp.read_log(self._tail, BATCH)
            if self.recorder is not None and (len(records) or lost):
                self.recorder.write_loop_records(records, lost)  # queued; never blocks
            if not len(records):
                break
            states = records["state"]
            self.drained += len(states)
            newest = states[-1]
            self._newest = (int(newest["message_id"]), float(records["t_recv"][-1]))
            self._modes_and_errors(states)
            mids = states["message_id"].tolist()
            for topic, k in periods.items():
                last, ids = self._last_id[topic], chosen[topic]
                for i, mid in enumerate(mids):
                    if mid - last < k and mid >= last:
                        continue
                    # Keep the k-grid when a state was lost (else every loss lowers the rate).
                    late = mid - last - k
                    last = mid - late if 0 < late < k else mid
                    ids.append(mid)
                    if mid not in keep:  # the chunk is a copy: a view of it stays valid
                        keep[mid] = ([], states, i, records["t_recv"])
                self._last_id[topic] = last
                if len(ids) > KEEP_UP:
                    self.skipped[topic] += len(ids) - KEEP_UP
                    del ids[:-KEEP_UP]
            if len(records) < BATCH:
                break
        if newest is None:
            return None
        for topic, ids in chosen.items():
            for mid in ids:
                keep[mid][0].append(topic)
        out = [(topics, chunk[i], float(t[i])) for topics, chunk, i, t in
               (keep[mid] for mid in sorted(keep)) if topics]
        return out, newest  # a view of the last chunk, a copy of its own (read_log)

    def _modes_and_errors(self, states) -> None:
        """The latched robot_mode on every change, and the error onset, over a batch. In plain
        Python and bytes for the usual batch of a state or two: a numpy call costs ~5 µs here."""
        for mode in states["robot_mode"].tolist():
            if mode != self._robot_mode:
                self._robot_mode = mode
                self.pub["robot_mode"].publish(String(data=wire.RobotMode(mode).name))
        errors = states["errors"]
        if self._errors_seen or errors.tobytes().strip(b"\0"):  # rare: per state
            for e in errors.any(axis=1).tolist():
                if e and not self._errors_seen:
                    self.on_error_onset()
                self._errors_seen = e

    def _publish(self, rec, t_recv: float, topics: list[str], connected: bool) -> None:
        """One state on the topics it is due on."""
        if not topics:
            return
        stamp = convert.stamp(t_recv)
        for topic in topics:
            getattr(self, "_" + topic)(rec, stamp, connected)
            self.published[topic] += 1

    def _joint_states(self, rec, stamp, connected) -> None:
        self.pub["joint_states"].publish(self._js_bytes.write(rec, stamp.sec, stamp.nanosec))
        if self.on_joint_states is None:
            return
        rate = self.rates.get("tf_rate", 0.0)
        mid = int(rec["message_id"])
        # like robot_state_publisher's publish_frequency: at most tf_rate, each with the
        # joint_states message of its state (same stamp)
        if rate > 0 and (mid - self._last_tf_id >= self._period(rate)
                         or mid < self._last_tf_id):
            self._last_tf_id = mid
            self.on_joint_states(wire.RobotState(rec, self.rtp.packing), stamp)

    def _robot_state(self, rec, stamp, connected) -> None:
        power, stop, tcp_up = self.tcp_status()  # connected: states arrive and TCP is up
        power, stop, connected = bool(power), int(stop or 0), connected and tcp_up
        data = self._rs_bytes.write(rec, stamp.sec, stamp.nanosec, power, stop, connected)
        if data is None:  # an error bit: its names change the layout, so the message path
            msg = self._rs  # reused: publish() serialises before it returns
            msg.header.stamp = stamp
            self._rs_filler.fill(msg, rec, power, stop, connected)
            data = msg
        self.pub["robot_state"].publish(data)

    def _wrench(self, rec, stamp, connected) -> None:
        for topic, field, frame in (("wrench", "tau_ext_in_base", self.frames["base"]),
                                    ("wrench_fc", "tau_ext_in_stiff", self.frames["fc"])):
            msg = WrenchStamped()
            msg.header.stamp = stamp
            msg.header.frame_id = frame
            convert.fill_wrench(msg, rec[field])
            self.pub[topic].publish(msg)

    def _tcp_pose(self, rec, stamp, connected) -> None:
        msg = PoseStamped()
        msg.header.stamp = stamp
        msg.header.frame_id = self.frames["base"]
        convert.fill_pose(msg.pose, rec["toolTobase_pos_m"])
        self.pub["tcp_pose"].publish(msg)
