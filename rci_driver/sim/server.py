"""The simulated controller's I/O and clock: one thread, one 1 kHz loop, non-blocking sockets.

Why one thread: the cycle is Python, and a second Python thread (TCP, control) would hold the GIL
for up to the 5 ms switch interval just when the cycle must wake. Polling every socket once per
cycle (one poll(0) system call) keeps the send instant free of contention, needs no locks, and
still answers a TCP request within a millisecond.

Each cycle, at an absolute deadline (monotonic start + k ms):
  1. send the state prepared last cycle (through the fault injector, if any fault is set);
  2. drain the UDP socket: each datagram is offered to the robot, which keeps the best command;
  3. serve TCP requests and control-interface lines;
  4. robot.tick(): run the command, limits, safety, physics; fill the next state.
"""

from __future__ import annotations

import ctypes
import gc
import json
import math
import os
import select
import signal
import socket
import struct
import sys
import time

import numpy as np

from rci_driver import protocol as wire
from rci_driver import scheduling as rt
from rci_driver.sim.control import ControlHandler
from rci_driver.sim.faults import Faults
from rci_driver.sim.options import SimOptions
from rci_driver.sim.robot import SimRobot

_HIST_US = 5000  # timing histograms: 1 us bins up to 5 ms (+ overflow bin)
_GC_EVERY = 1000  # cycles between young-generation collections (done only with slack left)
_GC_SLACK = 0.0004  # s of the cycle that must remain to collect
_MAX_CONTROL_LINE = 1 << 20
_PARENT_EVERY = 500  # cycles between checks that the parent (--parent-pid) still lives
_SO_TIMESTAMPNS = 35  # Linux; Python's socket module does not name it
_TIMESPEC = struct.Struct("qq")
_ANC_SIZE = socket.CMSG_SPACE(_TIMESPEC.size)
_POLL_IN = select.POLLIN | select.POLLPRI | select.POLLERR | select.POLLHUP



def _receive(conn: socket.socket) -> bytes | None:
    """What a non-blocking stream socket has: None if nothing yet, b"" once it closed or failed."""
    try:
        return conn.recv(65536)
    except BlockingIOError:
        return None
    except OSError:
        return b""

class Histogram:
    """Microsecond histogram with cheap percentiles (the cycle must not sort arrays)."""

    def __init__(self) -> None:
        self.bins = np.zeros(_HIST_US + 1, dtype=np.int64)
        self.max = 0.0
        self.count = 0

    def add(self, seconds: float) -> None:
        us = seconds * 1e6
        self.bins[min(max(int(us), 0), _HIST_US)] += 1
        self.count += 1
        if us > self.max:
            self.max = us

    def reset(self) -> None:
        self.bins[:] = 0
        self.max = 0.0
        self.count = 0

    def summary(self) -> dict:
        if not self.count:
            return {"count": 0}
        cum = np.cumsum(self.bins)
        out = {"count": int(self.count), "max": round(self.max, 1)}
        for name, p in (("p50", 0.5), ("p99", 0.99), ("p999", 0.999)):
            out[name] = int(np.searchsorted(cum, p * self.count))
        out["over_2ms"] = int(self.bins[2000:].sum())
        return out


def _set_timer_slack(ns: int) -> None:
    """Normal-priority sleeps overshoot by the timer slack (50 us by default); ask for less."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(29, ns, 0, 0, 0)  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        pass


class SimServer:
    def __init__(self, options: SimOptions) -> None:
        self.options = options
        self.robot = SimRobot(options)
        self.faults = Faults(options.seed)
        self.control = ControlHandler(self)
        self.running = False
        self.reboot_until = 0.0
        self.realtime = "not started"
        self.timing = {"compute": Histogram(), "wake_latency": Histogram(),
                       "send_interval": Histogram()}
        self.gc_max_us = 0.0
        self.started = time.monotonic()
        self._udp: socket.socket | None = None
        self._listener: socket.socket | None = None
        self._conn: socket.socket | None = None
        self._reader: wire.FrameReader | None = None
        self._control_listener: socket.socket | None = None
        self._control_conns: dict[int, tuple[socket.socket, bytearray]] = {}
        self._poll = select.poll()
        self._handlers: dict[int, object] = {}
        self._rxbuf = bytearray(4096)
        self._rx = memoryview(self._rxbuf)
        self._state_bytes = self.robot.state.reshape(1).view(np.uint8)
        self._last_send = 0.0
        self._client = options.client
        self._stamped = options.command_policy == "arrival" and sys.platform == "linux"
        self.requests: dict[str, int] = {}  # TCP requests served, by command name (for tests)
        self.raw_sent = 0  # datagrams sent by send_raw()

    # -- sockets ---------------------------------------------------------------------------------

    def open(self) -> None:
        o = self.options
        try:
            self._udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._udp.bind((o.address, o.udp_port))
            self._udp.setblocking(False)
            if self._stamped:
                self._udp.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
            self._poll.register(self._udp.fileno(), _POLL_IN)  # polled, drained before TCP
            self._open_listener()
            self._control_listener = self._listen(o.control_port, 8, self._accept_control)
        except OSError as e:
            self.close()
            raise OSError(e.errno, f"cannot bind the simulator's sockets on {o.address} (TCP "
                                   f"{o.port}, UDP {o.udp_port}, control {o.control_port}): "
                                   f"{e.strerror}") from None

    def _listen(self, port: int, backlog: int, handler) -> socket.socket:
        """A non-blocking TCP listener on the simulator's address, polled with `handler`."""
        ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        ls.bind((self.options.address, port))
        ls.listen(backlog)
        ls.setblocking(False)
        self._register(ls, handler)
        return ls

    def _open_listener(self) -> None:
        self._listener = self._listen(self.options.port, 4, self._accept_tcp)

    def _register(self, sock: socket.socket, handler) -> None:
        self._handlers[sock.fileno()] = handler
        self._poll.register(sock.fileno(), _POLL_IN)

    def _unregister_close(self, sock: socket.socket | None) -> None:
        if sock is None:
            return
        fd = sock.fileno()
        if fd >= 0 and fd in self._handlers:
            del self._handlers[fd]
            self._poll.unregister(fd)
        sock.close()

    def close(self) -> None:
        self._unregister_close(self._conn)
        self._conn = None
        self._unregister_close(self._listener)
        self._listener = None
        for sock, _ in list(self._control_conns.values()):
            self._unregister_close(sock)
        self._control_conns.clear()
        self._unregister_close(self._control_listener)
        self._control_listener = None
        if self._udp is not None:
            try:
                self._poll.unregister(self._udp.fileno())
            except KeyError:  # open() failed before registering it
                pass
            self._udp.close()
            self._udp = None

    # -- TCP (the robot's command channel) ---------------------------------------------------

    def _accept_tcp(self, events: int) -> None:
        try:
            conn, _ = self._listener.accept()
        except (BlockingIOError, OSError):
            return
        if self._conn is not None:  # one client at a time: the newest wins
            self.drop_tcp()
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._conn = conn
        self._reader = wire.FrameReader()
        self.robot.counters["tcp_connections"] += 1
        self._register(conn, self._serve_tcp)

    def drop_tcp(self) -> bool:
        had = self._conn is not None
        self._unregister_close(self._conn)
        self._conn = None
        self._reader = None
        return had

    def _serve_tcp(self, events: int) -> None:
        conn, robot = self._conn, self.robot
        data = _receive(conn)
        if data is None:
            return
        if not data:
            try:
                self._reader.close()  # a frame cut off by the end of the stream is a rejection
            except wire.WireError as e:
                self._malformed_tcp(e)
            self.drop_tcp()
            return
        error = None
        try:
            frames = self._reader.feed(data)
        except wire.FrameError as e:  # serve the requests before the bad bytes, then close
            frames, error = e.frames, e
        for raw in frames:
            try:
                frame = wire.decode_request(raw)
            except wire.WireError as e:
                self._malformed_tcp(e)
                return
            name = frame.command.name
            self.requests[name] = self.requests.get(name, 0) + 1
            reply = robot.handle_request(frame)
            try:
                sent = conn.send(reply)  # one write of exactly the reply size
            except OSError:
                sent = -1
            if sent != len(reply):
                print(f"rci_driver.sim: TCP reply to {frame.command.name} not sent whole; "
                      "dropping the connection", file=sys.stderr)
                self.drop_tcp()
                return
            if frame.command == wire.Command.REBOOT_ROBOT and reply[10] == 0:
                self._reboot()
                return
        if error is not None:
            self._malformed_tcp(error)

    def _malformed_tcp(self, e: Exception) -> None:
        self.robot.counters["malformed_tcp"] += 1
        print(f"rci_driver.sim: malformed TCP request, closing the connection: {e}",
              file=sys.stderr)
        self.drop_tcp()

    def _reboot(self) -> None:
        """RebootRobot: drop TCP, refuse connections and pause the stream, then come back."""
        self.drop_tcp()
        self._unregister_close(self._listener)
        self._listener = None
        self.robot.reboot_begin()
        self.reboot_until = time.monotonic() + self.options.reboot_seconds

    def _finish_reboot(self) -> None:
        self.reboot_until = 0.0
        self.robot.reboot_end()
        try:
            self._open_listener()
        except OSError as e:
            print(f"rci_driver.sim: cannot listen again after the reboot: {e}", file=sys.stderr)

    # -- control interface -----------------------------------------------------------------------

    def _accept_control(self, events: int) -> None:
        try:
            conn, _ = self._control_listener.accept()
        except (BlockingIOError, OSError):
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        fd = conn.fileno()
        self._control_conns[fd] = (conn, bytearray())
        self._register(conn, lambda ev: self._serve_control(fd))

    def _serve_control(self, fd: int) -> None:
        conn, buf = self._control_conns[fd]
        data = _receive(conn)
        if data is None:
            return
        if not data:
            self._close_control(fd)
            return
        buf += data
        while True:
            nl = buf.find(b"\n")
            if nl < 0:
                if len(buf) > _MAX_CONTROL_LINE:
                    self._close_control(fd)
                return
            line = bytes(buf[:nl])
            del buf[: nl + 1]
            if not line.strip():
                continue
            reply = self.control.handle_line(line)
            out = (json.dumps(reply, separators=(",", ":")) + "\n").encode()
            try:
                conn.setblocking(True)
                conn.sendall(out)  # a test tool's reply; the loop may wait for it
                conn.setblocking(False)
            except OSError:
                self._close_control(fd)
                return

    def _close_control(self, fd: int) -> None:
        conn, _ = self._control_conns.pop(fd)
        self._unregister_close(conn)

    # -- UDP -------------------------------------------------------------------------------------

    def _send_state(self, now: float) -> bool:
        """Send this cycle's state; False when a hiccup of mode "delay" keeps it (and its id)
        back, so that no command may answer it yet."""
        robot = self.robot
        if self.reboot_until or now < self.faults.pause_until:
            robot.counters["states_paused"] += 1
            return True
        hic = self.faults.hiccups
        if hic.active or hic.held:
            if hic.active and hic.holding(now):
                hic.stats["states_held"] += 1
                if hic.mode == "delay":
                    return False
                hic.held.append(bytes(self._state_bytes))
                return True
            for d in hic.held:
                self._sendto(d)
            hic.held.clear()
        link = self.faults.state
        if link.active:
            for d in link.submit(self._state_bytes, now):
                self._sendto(d)
        else:
            self._sendto(self._state_bytes)
        if self._last_send:
            self.timing["send_interval"].add(now - self._last_send)
        self._last_send = now
        return True

    def send_raw(self, data: bytes) -> None:
        """Send `data` to the client from the RCI UDP socket, as if it were a state (tests of the
        client's parser: only this socket has the controller's address and port)."""
        try:
            self._udp.sendto(data, self._client)
            self.raw_sent += 1
        except OSError:
            self.robot.counters["send_errors"] += 1

    def _sendto(self, data) -> None:
        try:
            self._udp.sendto(data, self._client)
            self.robot.counters["states_sent"] += 1
        except OSError:
            self.robot.counters["send_errors"] += 1

    def _drain_udp(self, now: float, deadline: float) -> None:
        """Offer every queued command to the robot. With the kernel's arrival times (arrival
        policy), one that came after this cycle's deadline, while the loop woke late, is marked
        late: it belongs to the next cycle, as it would on a controller that is never late."""
        robot, udp, rx, buf = self.robot, self._udp, self._rx, self._rxbuf
        link = self.faults.command
        host = self._client[0]
        any_source = self.options.any_source
        stamped = self._stamped
        if stamped:
            bufs = [buf]
            # the deadline on the kernel's clock (CLOCK_REALTIME); a few us of error only
            cut_ns = int((deadline + time.time() - time.monotonic()) * 1e9)
        late = False
        while True:
            try:
                if stamped:
                    n, anc, _, addr = udp.recvmsg_into(bufs, _ANC_SIZE)
                    for level, kind, data in anc:
                        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
                            sec, nsec = _TIMESPEC.unpack_from(data)
                            late = sec * 1_000_000_000 + nsec > cut_ns
                else:
                    n, addr = udp.recvfrom_into(buf)
            except BlockingIOError:
                break
            except OSError:  # e.g. a queued ICMP error; never loop on it at real-time priority
                robot.counters["malformed_udp"] += 1
                break
            if not any_source and addr[0] != host:
                robot.counters["rejected_sources"] += 1
                continue
            if link.active:
                for d in link.submit(rx[:n], now):
                    robot.offer_command(d)
            else:
                robot.offer_command(rx[:n], late)
        if link.active:
            for d in link.due(now):
                robot.offer_command(d)

    # -- the loop --------------------------------------------------------------------------------

    def _wait_until(self, deadline: float) -> None:
        """Sleep to the absolute deadline; send delayed states that fall due on the way."""
        spin = self.options.spin_us * 1e-6
        link = self.faults.state
        while True:
            now = time.monotonic()
            target = min(deadline, link.next_due()) if link.active else deadline
            if target - now > spin:
                time.sleep(target - now - spin)
            while time.monotonic() < target:  # short spin only when spin_us > 0
                pass
            if link.active and link.next_due() <= time.monotonic():
                for d in link.due(time.monotonic()):
                    self._sendto(d)
            if time.monotonic() >= deadline:
                return

    def run(self) -> None:
        """The 1 kHz loop, until stop() or SIGTERM/SIGINT."""
        o = self.options
        self.running = True  # before the handlers: a signal from now on must end the loop
        signal.signal(signal.SIGTERM, lambda *_: self.stop())
        signal.signal(signal.SIGINT, lambda *_: self.stop())
        status = rt.make_realtime(o.rt_priority) if o.rt_priority > 0 else None
        if status is not None and status.fifo:
            self.realtime = f"SCHED_FIFO {status.priority}"
        else:
            _set_timer_slack(1)
            why = status.problem if status is not None else "--rt-priority 0"
            self.realtime = f"normal scheduling ({why})"
            if status is not None:
                print(f"rci_driver.sim: warning: no real-time priority: {why}", file=sys.stderr)
        print(f"rci_driver.sim: {o.model} on {o.address} (TCP {o.port}, UDP {o.udp_port}), "
              f"states to {o.client[0]}:{o.client[1]}, control on {o.address}:{o.control_port}, "
              f"{self.realtime}", flush=True)
        gc.collect()
        gc.freeze()
        gc.disable()
        period = o.cycle_time
        robot, timing = self.robot, self.timing
        compute, latency = timing["compute"], timing["wake_latency"]
        handlers, poll = self._handlers, self._poll
        udp_fd, command_faults = self._udp.fileno(), self.faults.command
        deadline = time.monotonic() + period
        try:
            while self.running:
                self._wait_until(deadline)
                wake = time.monotonic()
                # Commands first, then the new state: an answer to the state about to go out can
                # then never arrive within this cycle's drain and crowd out the answer to the
                # previous one (a fast client would otherwise miss every other cycle).
                events = poll.poll(0)
                if command_faults.active or any(fd == udp_fd for fd, _ in events):
                    self._drain_udp(wake, deadline)
                sent = self._send_state(wake)
                robot.hold_id = not sent
                if sent:
                    robot.mark_sent()
                for fd, ev in events:
                    h = handlers.get(fd)
                    if h is not None:
                        h(ev)
                if self.reboot_until and wake >= self.reboot_until:
                    self._finish_reboot()
                robot.tick()
                end = time.monotonic()
                compute.add(end - wake)
                latency.add(wake - deadline)
                deadline += period
                if end > deadline + period:  # more than a cycle behind: skip, don't burst
                    robot.counters["overruns"] += 1
                    deadline += math.ceil((end - deadline) / period) * period
                if robot.cycle % _PARENT_EVERY == 0 and o.parent_pid is not None:
                    if os.getppid() != o.parent_pid:
                        print("rci_driver.sim: parent process gone; exiting", file=sys.stderr)
                        break
                if robot.cycle % _GC_EVERY == 0 and deadline - end > _GC_SLACK:
                    t = time.monotonic()
                    gc.collect(1)
                    self.gc_max_us = max(self.gc_max_us, (time.monotonic() - t) * 1e6)
        finally:
            gc.enable()
            self.close()

    def stop(self) -> None:
        self.running = False

    def reset_timing(self) -> None:
        for h in self.timing.values():
            h.reset()
        self.gc_max_us = 0.0
        self._last_send = 0.0
