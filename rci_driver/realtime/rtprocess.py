"""The real-time loop in a process of its own, so that neither the GIL nor a ROS executor can
delay a cycle.

The child owns the UDP link. It publishes every state into a shared-memory snapshot (for topics)
and a ring (for the recorder), runs controllers on request, and reads setpoints from a shared
snapshot; a pipe carries the rare requests (run, switch, stop) and the events back (finished,
failed), as the typed messages of realtime.messages. The parent keeps TCP: it is the one that
sends StartMove/StopMove.

A controller is named by a factory "module:Class" and built in the child as
`Class(spec, params, setpoint)` where `setpoint` is a SetpointReader.
"""

from __future__ import annotations

import dataclasses
import importlib
import multiprocessing as mp
import signal
import time
import traceback

import numpy as np

from rci_driver import protocol as wire
from rci_driver.client.link import UdpLink
from rci_driver.errors import ControlError, LinkGap, MotionEnded, NotConnected
from rci_driver.numeric import latency_percentiles
from rci_driver.realtime.hold import HeldAnswer
from rci_driver.realtime.idle_poll import IdlePoll
from rci_driver.realtime.loop import Controller, LoopConfig, RealtimeLoop
from rci_driver.realtime.messages import (
    Event,
    Failed,
    Finished,
    Quit,
    Ready,
    RefusalReason,
    Request,
    Run,
    SoftLimits,
    Stop,
    Switch,
    Switched,
    SwitchRefused,
)
from rci_driver.realtime.records import (
    F64,
    LOG_CMD_AT,
    LOG_DTYPE,
    LOG_HEAD,
    LOG_STATE_AT,
    SETPOINT_DTYPE,
    SETPOINT_WIDTH,
    STATS_WINDOW,
    STATUS_CONNECTED_AT,
    STATUS_DTYPE,
    STATUS_STATE_AT,
    STATUS_T_AT,
    SetpointReader,
)
from rci_driver.realtime.shm import Ring, Snapshot
from rci_driver.scheduling import gc_paused, make_realtime
from rci_driver.spec import load_spec

__all__ = ["LOG_DTYPE", "SETPOINT_DTYPE", "SETPOINT_WIDTH", "STATUS_DTYPE", "RealtimeProcess",
           "SetpointReader", "build_controller"]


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
        self._pending: Run | None = None  # a run requested, started from the main loop
        self._running = False  # a loop.run() is in progress (a hand-over needs one)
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
        LOG_HEAD.pack_into(raw, at, now, response_ns)
        raw[at + LOG_STATE_AT : at + LOG_STATE_AT + wire.STATE_SIZE] = s
        if command is not None:
            raw[at + LOG_CMD_AT : at + LOG_CMD_AT + wire.COMMAND_SIZE] = self._bytes(command)
        ring.commit()
        st = self.status.raw
        self.status.begin()
        st[STATUS_STATE_AT : STATUS_STATE_AT + wire.STATE_SIZE] = s
        F64.pack_into(st, STATUS_T_AT, now)
        st[STATUS_CONNECTED_AT] = 1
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
                st["response"] = latency_percentiles(r)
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
    def _handle(self, request: Request) -> None:
        match request:
            case Quit():
                self._quit = True
                if self.loop is not None:
                    self.loop.stop_requested = True
            case Stop():
                if self.loop is not None:
                    self.loop.stop_requested = True
            case Switch():
                self._switch(request)
            case Run():
                self._pending = request
            case SoftLimits(lower=lower, upper=upper):
                self.config.shaping = dataclasses.replace(self.config.shaping, q_min=lower,
                                                          q_max=upper)

    def _switch(self, request: Switch) -> None:
        if not self._running or self.loop is None:  # it ended just before: nothing to hand
            self._send(SwitchRefused(  # over to (the parent starts the new one instead)
                request.factory, RefusalReason.ENDED, "no controller is running any more (it "
                f"ended just before the hand-over to {request.factory})"))
            return
        try:
            new = build_controller(request.factory, self.spec, request.params,
                                   SetpointReader(self.setpoint))
            self.loop.replace(new)
        except Exception as e:  # noqa: BLE001 - reported to the parent, the loop goes on
            self._send(SwitchRefused(request.factory, RefusalReason.INVALID,
                                     f"{request.factory}: {type(e).__name__}: {e}"))
            return
        self._set(controller=new.name.encode()[:63])
        self._send(Switched(new.name))

    def _send(self, event: Event) -> None:
        self.conn.send(event)

    def _on_unanswered(self, rec: np.ndarray) -> None:
        self._publish(rec, None, -1)

    def _on_cycle(self, sent: bool) -> None:
        loop = self.loop
        if sent:
            self._publish(loop.state_record, loop.command_record, loop.stats.last_ns())
        self._window += 1
        if self._window >= STATS_WINDOW:
            self._window = 0
            self._publish_stats()
        if self.conn.poll():
            self._handle(self.conn.recv())

    # -- main -----------------------------------------------------------------------------
    def _run_controller(self, request: Run) -> None:
        factory = request.factory
        try:
            controller = build_controller(factory, self.spec, request.params,
                                          SetpointReader(self.setpoint))
        except Exception as e:  # noqa: BLE001
            self._send(Failed(factory, f"{type(e).__name__}: {e}"))
            return
        self.loop = RealtimeLoop(self.udp, self.spec, self.config, on_cycle=self._on_cycle,
                                 on_unanswered=self._on_unanswered)
        self._views.clear()  # the last loop's records
        self._set(moving=1, controller=controller.name.encode()[:63], fault=b"")
        name = controller.name
        event: Finished | Failed = Finished(name)
        self._running = True
        hold = True
        try:
            self.loop.run(controller)
        except LinkGap as e:  # the robot's target has stopped: StopMove alone ends the motion
            event, hold = Failed(name, str(e), robot_side=True), False
        except MotionEnded as e:
            event = Failed(name, str(e), robot_side=True)
        except ControlError as e:
            event = Failed(name, str(e), list(e.error_bits), robot_side=bool(e.error_bits))
        except NotConnected as e:
            event = Failed(name, f"{name}: {e}", robot_side=True)
        except Exception as e:  # noqa: BLE001 - the process must outlive any controller
            event = Failed(name, f"{type(e).__name__}: {e}\n" + traceback.format_exc(limit=3))
        self._running = False
        self._publish_stats()
        self._set(moving=0, fault=event.text.encode()[:255])
        self._send(event)
        if hold:
            self._hold_until_stopped(self.loop)

    def _hold_until_stopped(self, loop: RealtimeLoop, limit: float = 2.0) -> None:
        """After a motion ended (at rest), answer each state with the last command until the
        state shows that StopMove arrived (robot_mode no longer MOVE), a new request comes, or
        `limit` s pass. The controller counts unanswered cycles of a motion as lost and raises
        bit 19 after about 20; the parent's StopMove goes through a pipe and TCP and can take
        longer than that on a busy machine."""
        state, cmd = self._state, loop.command_record.copy()
        answer = HeldAnswer(state, cmd)
        deadline = time.monotonic() + limit
        while time.monotonic() < deadline and not self._quit and self._pending is None:
            if self.conn.poll():
                self._handle(self.conn.recv())
                continue
            if not self.udp.recv_state(state, 0.01):
                continue
            t0 = time.perf_counter_ns()
            if not answer(self.udp):
                self._publish(state, None, -1)
                return
            self._publish(state, cmd, time.perf_counter_ns() - t0)

    def main(self) -> None:
        # The first percentile (np.percentile) imports lazily (~15 ms): now, not inside a cycle;
        # likewise the controllers' modules (a hand-over builds its controller between cycles).
        latency_percentiles(np.zeros(8))
        for factory in self.cfg.get("preload", ()):
            try:
                importlib.import_module(factory.partition(":")[0])
            except Exception:  # noqa: BLE001, S110 - reported when the controller is built
                pass
        lost, wait = self.config.lost_timeout, 0.05
        waits, lost_waits = 0, self.config.lost_waits(wait)  # as the loop judges it
        with gc_paused():  # its full pass at normal priority, before the raise
            rt = make_realtime(self.cfg["priority"], self.cfg["cpu"])
            self._set(fifo=int(rt.fifo), priority=rt.priority)
            self._send(Ready(rt.as_dict()))
            while not self._quit:
                if self._pending is not None:
                    request, self._pending = self._pending, None
                    self._run_controller(request)
                    continue
                if self.udp.recv_state(self._state, wait):
                    waits = 0
                    self._publish(self._state, None, -1)
                    self._window += 1
                    if self._window >= STATS_WINDOW:
                        self._window = 0
                        self._publish_stats()
                else:
                    waits += 1
                    if waits >= lost_waits and time.time() - self._t_state > lost:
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
                 source_port: int | None = None, idle_poll: bool = False) -> None:
        """`preload`: controller factories ("module:Class") whose modules the child imports at
        start, so that building one later (a run or a hand-over) does not import in a cycle.
        `source_port`: the UDP port states must come from (None: the controller's port, 0: any
        port of the controller's address). `idle_poll`: from start() to stop(), the CPUs'
        idle time spent polling (idle_poll.py), so that no wake-up waits for a halted CPU."""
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
        self.idle_poll = IdlePoll() if idle_poll else None
        self.realtime: dict = {}

    def start(self, timeout: float = 10.0) -> dict:
        if self.idle_poll is not None:
            self.idle_poll.start()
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
        ready = parent.recv()
        if not isinstance(ready, Ready):
            self.close()
            raise NotConnected(f"the real-time process did not start: it sent {ready!r}")
        self.realtime = ready.realtime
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
        self._conn.send(Run(factory, params or {}))

    def switch_controller(self, factory: str, params: dict | None = None) -> None:
        """Hand over to another controller of the same output kind without stopping (answered
        by a Switched or a SwitchRefused event)."""
        self._conn.send(Switch(factory, params or {}))

    def stop_controller(self) -> None:
        self._conn.send(Stop())

    def set_soft_limits(self, lower, upper) -> None:
        """Soft joint limits the shaper clamps to from the next motion on (SetJointLimit with
        auto_limit, as the vendor client does); None, None: the model's limits again."""
        lo = None if lower is None else np.asarray(lower, dtype=float)
        hi = None if upper is None else np.asarray(upper, dtype=float)
        self._conn.send(SoftLimits(lo, hi))

    def events(self, timeout: float = 0.0) -> list[Event]:
        """Events from the child since the last call: Finished, Failed, Switched,
        SwitchRefused."""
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
                self._conn.send(Quit())
            except (BrokenPipeError, OSError):
                pass
        if self._proc is not None:
            self._proc.join(3.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(1.0)
            self._proc = None
        if self.idle_poll is not None:
            self.idle_poll.stop()

    def close(self) -> None:
        self.stop()
        for block in (self.status_shm, self.setpoint_shm, self.ring):
            block.close()
