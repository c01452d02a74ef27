"""The simulator's UDP port: the state out once per cycle (through the fault injector), the
commands in (each offered to the robot, which keeps the one to run)."""

from __future__ import annotations

import socket
import struct
import sys
import time

import numpy as np

from rci_driver.sim.faults import Faults
from rci_driver.sim.histogram import Histogram
from rci_driver.sim.options import SimOptions
from rci_driver.sim.robot import SimRobot
from rci_driver.sim.sockets import POLL_IN, PollSet

_SO_TIMESTAMPNS = 35  # Linux; Python's socket module does not name it
_TIMESPEC = struct.Struct("qq")
_ANC_SIZE = socket.CMSG_SPACE(_TIMESPEC.size)


class UdpPort:
    def __init__(self, options: SimOptions, robot: SimRobot, faults: Faults) -> None:
        self.options = options
        self.robot = robot
        self.faults = faults
        self.sock: socket.socket | None = None
        self.send_interval = Histogram()
        self.raw_sent = 0  # datagrams sent by send_raw()
        self.rebooting = False  # no state goes out
        self._rxbuf = bytearray(4096)
        self._rx = memoryview(self._rxbuf)
        self._state_bytes = robot.state.reshape(1).view(np.uint8)
        self._last_send = 0.0
        self._client = options.client
        # with the kernel's arrival times a command that came after the deadline is told apart
        self._stamped = options.command_policy == "arrival" and sys.platform == "linux"

    def open(self, polls: PollSet) -> None:
        """Bind the command port; polled, and drained before any TCP request is served."""
        o = self.options
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((o.address, o.udp_port))
        self.sock.setblocking(False)
        if self._stamped:
            self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        polls.poll.register(self.sock.fileno(), POLL_IN)

    def close(self, polls: PollSet) -> None:
        if self.sock is not None:
            try:
                polls.poll.unregister(self.sock.fileno())
            except KeyError:  # open() failed before registering it
                pass
            self.sock.close()
            self.sock = None

    def reset_timing(self) -> None:
        self.send_interval.reset()
        self._last_send = 0.0

    # -- out -------------------------------------------------------------------------------------

    def send_state(self, now: float) -> bool:
        """Send this cycle's state; False when a hiccup of mode "delay" keeps it (and its id)
        back, so that no command may answer it yet."""
        robot = self.robot
        if self.rebooting or now < self.faults.pause_until:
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
                self.sendto(d)
            hic.held.clear()
        link = self.faults.state
        if link.active:
            for d in link.submit(self._state_bytes, now):
                self.sendto(d)
        else:
            self.sendto(self._state_bytes)
        if self._last_send:
            self.send_interval.add(now - self._last_send)
        self._last_send = now
        return True

    def send_raw(self, data: bytes) -> None:
        """Send `data` to the client from the RCI UDP socket, as if it were a state (tests of the
        client's parser: only this socket has the controller's address and port)."""
        try:
            self.sock.sendto(data, self._client)
            self.raw_sent += 1
        except OSError:
            self.robot.counters["send_errors"] += 1

    def sendto(self, data) -> None:
        try:
            self.sock.sendto(data, self._client)
            self.robot.counters["states_sent"] += 1
        except OSError:
            self.robot.counters["send_errors"] += 1

    # -- in --------------------------------------------------------------------------------------

    def drain(self, now: float, deadline: float) -> None:
        """Offer every queued command to the robot. With the kernel's arrival times (arrival
        policy), one that came after this cycle's deadline, while the loop woke late, is marked
        late: it belongs to the next cycle, as it would on a controller that is never late."""
        robot, udp, rx, buf = self.robot, self.sock, self._rx, self._rxbuf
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
