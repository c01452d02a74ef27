"""The real-time loop in a process of its own, so that neither the GIL nor a ROS executor can
delay a cycle.

The child owns the UDP link. It publishes every state into a shared-memory snapshot (for topics)
and a ring (for the recorder), runs controllers on request, and reads setpoints from a shared
snapshot; a pipe carries the rare requests (run, switch, stop) and the events back (finished,
failed). The parent keeps TCP: it is the one that sends StartMove/StopMove.

A controller is named by a factory "module:Class" and built in the child as
`Class(spec, params, setpoint)` where `setpoint` is a SetpointReader.
"""

from __future__ import annotations

import dataclasses
import importlib
import multiprocessing as mp
import signal
import struct
import time
import traceback

import numpy as np

from rci_driver import protocol as wire
from rci_driver.client.link import UdpLink
from rci_driver.errors import ControlError, NotConnected
from rci_driver.realtime.loop import Controller, LoopConfig, MotionEnded, RealtimeLoop
from rci_driver.realtime.shm import Ring, Snapshot
from rci_driver.scheduling import gc_paused, make_realtime
from rci_driver.spec import load_spec

SETPOINT_WIDTH = 64

STATUS_DTYPE = np.dtype([
    ("state", wire.STATE_DTYPE),
    ("t_state", "<f8"),  # time.time() when the state arrived
    ("connected", "u1"),  # a state arrived within lost_timeout
    ("moving", "u1"),  # a controller is running
    ("controller", "S64"),
    ("fault", "S256"),  # the last controller fault or loop error, in words
    ("cycles", "<u8"),
    ("resends", "<u8"),
    ("controller_errors", "<u8"),
    ("late", "<u8"),
    ("refused", "<u8"),
    ("stale", "<u8"),  # duplicated or reordered states the loop did not answer
    ("skipped", "<u8"),  # queued states passed over for a newer one (the loop was behind)
    ("response", "<f8", (4,)),  # p50, p99, p99.9, max of the last window (s)
    ("udp_received", "<u8"),
    ("udp_rejected", "<u8"),
    ("udp_malformed", "<u8"),
    ("fifo", "u1"),
    ("priority", "<i4"),
])
SETPOINT_DTYPE = np.dtype([("values", "<f8", (SETPOINT_WIDTH,)), ("count", "<u4")])
LOG_DTYPE = np.dtype([
    ("t_recv", "<f8"),  # time.time() of the state
    ("response_ns", "<i8"),  # state received -> command sent; -1 when no command was sent
    ("state", wire.STATE_DTYPE),
    ("command", wire.COMMAND_DTYPE),
])
STATS_WINDOW = 1000  # cycles per published response-time window
# Byte offsets for the per-cycle publishing: memoryview copies, not numpy field assignments.
_LOG_HEAD = struct.Struct("<dq")  # t_recv, response_ns: the first fields of LOG_DTYPE
assert LOG_DTYPE.fields["response_ns"][1] == 8
_LOG_STATE, _LOG_CMD = LOG_DTYPE.fields["state"][1], LOG_DTYPE.fields["command"][1]
_ST_STATE = STATUS_DTYPE.fields["state"][1]
_ST_T = STATUS_DTYPE.fields["t_state"][1]
_ST_CONNECTED = STATUS_DTYPE.fields["connected"][1]
_F64 = struct.Struct("<d")


# The reply to a hand-over that arrived after the running controller ended (finished or
# failed) by itself: the parent starts the new controller instead.
JUST_ENDED = "no controller is running any more (it ended just before the hand-over)"

class SetpointReader:
    """A controller's view of the setpoint the node last wrote (no lock, no allocation)."""

    def __init__(self, snapshot: Snapshot | None) -> None:
        self._snap = snapshot
        self._rec = np.zeros((), SETPOINT_DTYPE)
        self._seen = -1
        self.values = np.zeros(0)

    def poll(self) -> bool:
        """True when a new setpoint arrived since the last poll (then `values` holds it)."""
        if self._snap is None or self._snap.seq == self._seen:
            return False
        self._seen = self._snap.read(self._rec)
        self.values = self._rec["values"][: int(self._rec["count"])].copy()
        return self._seen >= 0


def build_controller(factory: str, spec, params: dict, setpoint: SetpointReader) -> Controller:
    module, _, cls = factory.partition(":")
    obj = getattr(importlib.import_module(module), cls)
    return obj(spec, params, setpoint)


class _Child:
    """The child's main loop: idle reception, and controllers when asked."""

    def __init__(self, cfg: dict, names: dict, conn) -> None:
        self.cfg = cfg
        self.conn = conn
        self.spec = load_spec(cfg["model"])
        self.status = Snapshot(STATUS_DTYPE, names["status"])
        self.setpoint = Snapshot(SETPOINT_DTYPE, names["setpoint"])
        self.ring = Ring(LOG_DTYPE, cfg["log_capacity"], names["log"])
        self.udp = UdpLink(cfg["local_address"], cfg["local_port"], cfg["controller_address"],
                           cfg["controller_port"], source_port=cfg["source_port"])
        self.config: LoopConfig = cfg["loop_config"] or LoopConfig()
        self.loop: RealtimeLoop | None = None
        self._state = wire.new_state()
        self._t_state = 0.0
        self._window = 0
        self._quit = False
        self._views: dict[int, tuple[np.ndarray, memoryview]] = {}  # id(record) -> its bytes

    # -- publishing -----------------------------------------------------------------------
    def _bytes(self, rec: np.ndarray) -> memoryview:
        """The bytes of a record the loop reuses every cycle (made once per record)."""
        v = self._views.get(id(rec))
        if v is None or v[0] is not rec:
            v = self._views[id(rec)] = (rec, memoryview(rec.reshape(1).view(np.uint8)))
        return v[1]

    def _publish(self, state: np.ndarray, command: np.ndarray | None, response_ns: int) -> None:
        """Into the ring (the recorder and topics) and the status snapshot: byte copies."""
        now = time.time()
        self._t_state = now
        ring = self.ring
        raw, at = ring.raw, ring.slot_offset()
        s = self._bytes(state)
        _LOG_HEAD.pack_into(raw, at, now, response_ns)
        raw[at + _LOG_STATE : at + _LOG_STATE + wire.STATE_SIZE] = s
        if command is not None:
            raw[at + _LOG_CMD : at + _LOG_CMD + wire.COMMAND_SIZE] = self._bytes(command)
        ring.commit()
        st = self.status.raw
        self.status.begin()
        st[_ST_STATE : _ST_STATE + wire.STATE_SIZE] = s
        _F64.pack_into(st, _ST_T, now)
        st[_ST_CONNECTED] = 1
        self.status.end()

    def _publish_stats(self, force: bool = False) -> None:
        loop = self.loop
        st = self.status.writer_view()
        self.status.begin()
        u = self.udp
        st["udp_received"], st["udp_rejected"], st["udp_malformed"] = (
            u.received, u.rejected_sources, u.malformed)
        if loop is not None:
            s = loop.stats
            st["cycles"], st["resends"] = s.count, s.resends
            st["controller_errors"], st["late"], st["refused"] = (
                s.controller_errors, s.late, s.refused)
            st["stale"], st["skipped"] = s.stale, s.skipped
            n = min(s.count, STATS_WINDOW)
            if n:
                i = s.count % len(s.response_ns)
                idx = np.arange(i - n, i) % len(s.response_ns)
                r = s.response_ns[idx] * 1e-9
                st["response"] = (*np.percentile(r, [50, 99, 99.9]), r.max())
            if s.last_fault:
                st["fault"] = s.last_fault.encode()[:255]
        self.status.end()

    def _set(self, **fields) -> None:
        st = self.status.writer_view()
        self.status.begin()
        for k, v in fields.items():
            st[k] = v
        self.status.end()

    # -- requests from the parent ---------------------------------------------------------
    def _handle(self, request) -> None:
        kind = request[0]
        if kind == "quit":
            self._quit = True
            if self.loop is not None:
                self.loop.stop_requested = True
        elif kind == "stop":
            if self.loop is not None:
                self.loop.stop_requested = True
        elif kind == "switch" and not self._running:  # it ended just before: nothing to hand
            self.conn.send(("refused", f"{JUST_ENDED}: {request[1]}"))  # over to; start it
        elif kind == "switch" and self.loop is not None:
            try:
                new = build_controller(request[1], self.spec, request[2],
                                       SetpointReader(self.setpoint))
                self.loop.replace(new)
                self._set(controller=new.name.encode()[:63])
                self.conn.send(("switched", new.name))
            except Exception as e:  # noqa: BLE001 - reported to the parent, the loop goes on
                self.conn.send(("refused", f"{request[1]}: {type(e).__name__}: {e}"))
        elif kind == "run":
            self._pending = request
        elif kind == "soft_limits":
            self.config.shaping = dataclasses.replace(self.config.shaping, q_min=request[1],
                                                      q_max=request[2])

    def _on_unanswered(self, rec: np.ndarray) -> None:
        self._publish(rec, None, -1)

    def _on_cycle(self, sent: bool) -> None:
        loop = self.loop
        if sent:
            self._publish(loop._state, loop._cmd, int(loop.stats.response_ns[
                (loop.stats.count - 1) % len(loop.stats.response_ns)]))
        self._window += 1
        if self._window >= STATS_WINDOW:
            self._window = 0
            self._publish_stats()
        if self.conn.poll():
            self._handle(self.conn.recv())

    # -- main -----------------------------------------------------------------------------
    def _run_controller(self, factory: str, params: dict) -> None:
        try:
            controller = build_controller(factory, self.spec, params, SetpointReader(self.setpoint))
        except Exception as e:  # noqa: BLE001
            self.conn.send(("failed", factory, f"{type(e).__name__}: {e}", [], False))
            return
        self.loop = RealtimeLoop(self.udp, self.spec, self.config, on_cycle=self._on_cycle,
                                 on_unanswered=self._on_unanswered)
        self._views.clear()  # the last loop's records
        self._set(moving=1, controller=controller.name.encode()[:63], fault=b"")
        # ("failed", name, text, error bits, robot_side): robot_side when the robot (or the link
        # to it) ended the motion, not the controller: error_recovery may restart it.
        event = ("finished", controller.name, "", [], False)
        name = controller.name
        self._running = True
        try:
            self.loop.run(controller)
        except MotionEnded as e:
            event = ("failed", name, str(e), [], True)
        except ControlError as e:
            event = ("failed", name, str(e), e.error_bits, bool(e.error_bits))
        except NotConnected as e:
            event = ("failed", name, f"{name}: {e}", [], True)
        except Exception as e:  # noqa: BLE001 - the process must outlive any controller
            event = ("failed", name, f"{type(e).__name__}: {e}\n"
                     + traceback.format_exc(limit=3), [], False)
        self._running = False
        self._publish_stats()
        self._set(moving=0, fault=event[2].encode()[:255])
        self.conn.send(event)
        self._hold_until_stopped(self.loop)

    def _hold_until_stopped(self, loop: RealtimeLoop, limit: float = 2.0) -> None:
        """After a motion ended (at rest), answer each state with the last command until the
        state shows that StopMove arrived (robot_mode no longer MOVE), a new request comes, or
        `limit` s pass. The controller counts unanswered cycles of a motion as lost and raises
        bit 19 after about 20 (rci-wire.md section 7); the parent's StopMove goes through a
        pipe and TCP and can take longer than that on a busy machine."""
        state, cmd = loop._state, loop._cmd
        deadline = time.monotonic() + limit
        while time.monotonic() < deadline and not self._quit and self._pending is None:
            if self.conn.poll():
                self._handle(self.conn.recv())
                continue
            if not self.udp.recv_state(state, 0.01):
                continue
            t0 = time.perf_counter_ns()
            if state["robot_mode"] != wire.RobotMode.MOVE or state["errors"].any():
                self._publish(state, None, -1)
                return
            cmd["message_id"] = state["message_id"]
            self.udp.send_command(cmd)
            self._publish(state, cmd, time.perf_counter_ns() - t0)

    def main(self) -> None:
        # The first np.percentile call imports lazily (~15 ms): do it now, not inside a cycle;
        # likewise the controllers' modules (a hand-over builds its controller between cycles).
        np.percentile(np.zeros(8), [50.0, 99.0, 99.9])
        for factory in self.cfg.get("preload", ()):
            try:
                importlib.import_module(factory.partition(":")[0])
            except Exception:  # noqa: BLE001, S110 - reported when the controller is built
                pass
        rt = make_realtime(self.cfg["priority"], self.cfg["cpu"])
        self._set(fifo=int(rt.fifo), priority=rt.priority)
        self.conn.send(("ready", rt.as_dict()))
        self._pending = None
        self._running = False  # a loop.run() is in progress (a hand-over needs one)
        lost = self.config.lost_timeout
        with gc_paused():
            while not self._quit:
                if self._pending is not None:
                    request, self._pending = self._pending, None
                    self._run_controller(request[1], request[2])
                    continue
                if self.udp.recv_state(self._state, 0.05):
                    self._publish(self._state, None, -1)
                    self._window += 1
                    if self._window >= STATS_WINDOW:
                        self._window = 0
                        self._publish_stats()
                elif time.time() - self._t_state > lost:
                    self._set(connected=0)
                if self.conn.poll():
                    self._handle(self.conn.recv())
            # The end of the session: what is queued in the socket reached this PC, so it goes
            # into the ring too; then stop listening at once (before the collector runs again).
            while self.udp.recv_state(self._state, 0.0):
                self._publish(self._state, None, -1)
            self.udp.close()
        for block in (self.ring, self.status, self.setpoint):  # the parent owns and unlinks them
            block.close()


def _child_main(cfg: dict, names: dict, conn) -> None:
    # The parent ends the child (a "quit" on the pipe, after it has read the last cycles out of
    # the ring): a Ctrl-C or SIGTERM sent to the whole process group must not end it first, or
    # the end of the session would be missing from the recording. If the parent dies, the pipe
    # reaches EOF and the child ends on its next poll.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _Child(cfg, names, conn).main()


class RealtimeProcess:
    """Parent side: start the child, read its snapshots, ask it to run controllers."""

    def __init__(self, model: str, controller_address: str, controller_port: int = 1337,
                 local_address: str = "0.0.0.0", local_port: int = 1337, priority: int = 80,
                 cpu: int | None = None, log_capacity: int = 8192,
                 loop_config: LoopConfig | None = None, preload: tuple[str, ...] = (),
                 source_port: int | None = None) -> None:
        """`preload`: controller factories ("module:Class") whose modules the child imports at
        start, so that building one later (a run or a hand-over) does not import in a cycle.
        `source_port`: the UDP port states must come from (None: the controller's port, 0: any
        port of the controller's address)."""
        self.spec = load_spec(model)
        self.packing = wire.JointPacking(self.spec.wire_slots)
        self.status_shm = Snapshot(STATUS_DTYPE)
        self.setpoint_shm = Snapshot(SETPOINT_DTYPE)
        self.ring = Ring(LOG_DTYPE, log_capacity)
        self._cfg = dict(model=model, controller_address=controller_address,
                         controller_port=controller_port, local_address=local_address,
                         local_port=local_port, source_port=source_port, priority=priority,
                         cpu=cpu,
                         log_capacity=log_capacity, loop_config=loop_config,
                         preload=tuple(preload))
        self._setpoint = np.zeros((), SETPOINT_DTYPE)
        self._conn = None
        self._proc = None
        self.realtime: dict = {}
        self._events: list = []

    def start(self, timeout: float = 10.0) -> dict:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        names = {"status": self.status_shm.name, "setpoint": self.setpoint_shm.name,
                 "log": self.ring.name}
        self._proc = ctx.Process(target=_child_main, args=(self._cfg, names, child),
                                 name="rci-realtime", daemon=True)
        self._proc.start()
        self._conn = parent
        if not parent.poll(timeout):
            self.close()
            raise NotConnected("the real-time process did not start")
        msg = parent.recv()
        self.realtime = msg[1]
        return self.realtime

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    def status(self) -> np.ndarray:
        """A copy of the child's status record (state, link statistics, controller)."""
        out = np.zeros((), STATUS_DTYPE)  # per call: callers may be on several threads
        self.status_shm.read(out)
        return out

    def state(self) -> wire.RobotState | None:
        """The newest RobotState, or None before the first one."""
        status = np.zeros((), STATUS_DTYPE)
        if self.status_shm.read(status) < 0 or not status["t_state"]:
            return None
        return wire.RobotState(status["state"].copy(), self.packing)

    def run_controller(self, factory: str, params: dict | None = None) -> None:
        self._conn.send(("run", factory, params or {}))

    def switch_controller(self, factory: str, params: dict | None = None) -> None:
        """Hand over to another controller of the same output kind without stopping."""
        self._conn.send(("switch", factory, params or {}))

    def stop_controller(self) -> None:
        self._conn.send(("stop",))

    def set_soft_limits(self, lower, upper) -> None:
        """Soft joint limits the shaper clamps to from the next motion on (SetJointLimit with
        auto_limit, as the vendor client does); None, None: the model's limits again."""
        lo = None if lower is None else np.asarray(lower, dtype=float)
        hi = None if upper is None else np.asarray(upper, dtype=float)
        self._conn.send(("soft_limits", lo, hi))

    def events(self, timeout: float = 0.0) -> list:
        """Messages from the child since the last call: ('finished'|'failed', name, text, bits,
        robot_side), ('switched', name), ('refused', text)."""
        out = []
        if self._conn is None:
            return out
        while self._conn.poll(timeout):
            out.append(self._conn.recv())
            timeout = 0.0
        return out

    def set_setpoint(self, values) -> None:
        v = np.asarray(values, dtype=float).ravel()
        if v.size > SETPOINT_WIDTH:
            raise ValueError(f"a setpoint holds at most {SETPOINT_WIDTH} values, got {v.size}")
        self._setpoint["values"][: v.size] = v
        self._setpoint["count"] = v.size
        self.setpoint_shm.write(self._setpoint)

    def read_log(self, tail: int, max_records: int | None = None):
        """(records, new tail, lost) of LOG_DTYPE since `tail` (start at 0)."""
        return self.ring.read_since(tail, max_records)

    def stop(self) -> None:
        """End the child; the ring and snapshots stay readable (the last cycles can still be
        read out for the recording) until close()."""
        if self._conn is not None:
            try:
                self._conn.send(("quit",))
            except (BrokenPipeError, OSError):
                pass
        if self._proc is not None:
            self._proc.join(3.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(1.0)
            self._proc = None

    def close(self) -> None:
        self.stop()
        for block in (self.status_shm, self.setpoint_shm, self.ring):
            block.close()
