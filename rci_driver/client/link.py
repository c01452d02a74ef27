"""The client's sockets (the only client module that touches them): TCP commands, UDP states.

TcpLink: request/reply over TCP, matched by command_id, read by `len` (split reads are fine),
with a timeout. It takes a lock: commands come from several threads but are never on the 1 kHz
path.

UdpLink: RobotState in, RobotCommand out, at 1 kHz. No locks and no buffer allocation per cycle:
states are received into a preallocated buffer and decoded into the caller's record; commands
are sent straight from the caller's record. Datagrams from anyone but the controller are dropped
and counted (the vendor client accepts any source; a stray sender could move the arm's model of
itself). Meant to be used by one thread at a time (the real-time loop, or Robot before it runs).
"""

from __future__ import annotations

import collections
import os
import select
import socket
import threading
import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from rci_driver import protocol as wire
from rci_driver.errors import CommandTimeout, NotConnected, ProtocolError

HMI_HINT = ("check that RCI is enabled on the robot's HMI, that the PC address and RCI port "
            "entered there match this client's, and that the cable and addresses let the robot "
            "reach this PC")


LOOPBACK_ONLY_ENV = "RCI_DRIVER_LOOPBACK_ONLY"
WARM_EVERY = 100e-6  # s between two warm-ups (recv_state's on_spin) while spinning


def check_destination(address: str) -> str:
    """Resolve `address`; refuse anything outside 127.0.0.0/8 when RCI_DRIVER_LOOPBACK_ONLY=1.

    The tests, benchmarks and `make` targets set it, so a default left at the vendor's
    192.168.0.160 can never send a packet off this machine.
    """
    ip = _resolve_ipv4(address)
    if os.environ.get(LOOPBACK_ONLY_ENV, "") not in ("", "0") and not ip.startswith("127."):
        raise NotConnected(f"refusing to contact {address} ({ip}): {LOOPBACK_ONLY_ENV} is set, "
                           "only 127.0.0.0/8 is allowed")
    return ip


class TcpLink:
    """One TCP connection to the controller's RCI port; `request()` sends a command and returns
    its reply frame. Thread-safe."""

    def __init__(self, address: str, port: int, timeout: float = 2.0,
                 connect: bool = True) -> None:
        """`connect=False`: start closed (requests answer NotConnected until `connect()`), for
        an owner that retries while the controller is not there yet."""
        self.address = address
        self.port = int(port)
        self.timeout = float(timeout)
        self.stale_replies = 0  # replies to earlier (timed-out) requests, skipped
        self._lock = threading.Lock()
        self._reader = wire.FrameReader()
        self._backlog: collections.deque[bytes] = collections.deque()
        self._command_id = 0
        self._sock: socket.socket | None = None
        check_destination(address)
        if connect:
            self.connect()

    def connect(self) -> None:
        """Open the connection (a no-op when open); raises NotConnected saying what to check."""
        if self._sock is not None:
            return
        sock = self._open()  # outside the lock: a request meanwhile fails fast, not late
        with self._lock:
            if self._sock is not None:
                sock.close()
                return
            self._reader = wire.FrameReader()
            self._backlog.clear()
            self._sock = sock

    def _open(self) -> socket.socket:
        try:
            sock = socket.create_connection((self.address, self.port), timeout=self.timeout)
        except OSError as e:
            reason = "timed out" if isinstance(e, TimeoutError) else (e.strerror or str(e))
            raise NotConnected(
                f"cannot connect to the RCI controller at {self.where} over TCP ({reason}); "
                + HMI_HINT
            ) from None
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return sock

    @property
    def where(self) -> str:
        return f"{self.address}:{self.port}"

    @property
    def connected(self) -> bool:
        return self._sock is not None

    @property
    def last_command_id(self) -> int:
        """The command_id of the last request sent (0 before the first; wraps at 2**32)."""
        return self._command_id

    def request(self, command: wire.Command, **fields) -> wire.Frame:
        """Send one command and wait for the reply with its command_id.

        Raises CommandTimeout (the link stays open; a late reply is skipped later), NotConnected
        (connection lost; the link is closed), ProtocolError (bad bytes; the link is closed).
        """
        command = wire.Command(command)
        with self._lock:
            sock = self._sock
            if sock is None:
                raise NotConnected(f"not connected to the controller at {self.where} "
                                   "(the TCP link is closed)")
            self._command_id = (self._command_id + 1) & 0xFFFFFFFF
            cid = self._command_id
            data = wire.encode_request(command, cid, **fields)
            name = wire.command_title(command)
            deadline = time.monotonic() + self.timeout
            try:
                sock.settimeout(self.timeout)
                sock.sendall(data)
            except TimeoutError:
                self._close_locked()
                raise NotConnected(f"not connected: sending {name} to {self.where} timed out; "
                                   "connection closed") from None
            except OSError as e:
                self._close_locked()
                raise NotConnected(f"not connected: sending {name} to {self.where} failed ({e}); "
                                   "connection closed") from None
            while True:
                while self._backlog:
                    frame = self._match(self._backlog.popleft(), command, cid)
                    if frame is not None:
                        return frame
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise CommandTimeout(f"{name} (command_id {cid}): no reply from {self.where} "
                                         f"within {self.timeout:g} s")
                try:
                    sock.settimeout(remaining)
                    chunk = sock.recv(4096)
                except TimeoutError:
                    continue  # the deadline check above raises
                except OSError as e:
                    self._close_locked()
                    raise NotConnected(f"not connected: the TCP connection to {self.where} was "
                                       f"lost while waiting for {name} ({e})") from None
                if not chunk:
                    self._close_locked()
                    raise NotConnected(f"not connected: the controller at {self.where} closed "
                                       f"the TCP connection while {name} waited for its reply")
                try:
                    self._backlog.extend(self._reader.feed(chunk))
                except wire.WireError as e:
                    self._close_locked()
                    raise ProtocolError(f"invalid TCP data from {self.where}: {e}; "
                                        "connection closed") from None

    def _match(self, raw: bytes, command: wire.Command, cid: int) -> wire.Frame | None:
        try:
            frame = wire.decode_reply(raw)
        except wire.WireError as e:
            self._close_locked()
            raise ProtocolError(f"invalid reply from {self.where}: {e}; "
                                "connection closed") from None
        if frame.command_id != cid:
            self.stale_replies += 1
            return None
        if frame.command != command:
            self._close_locked()
            raise ProtocolError(f"reply with command_id {cid} from {self.where} is for "
                                f"{wire.command_title(frame.command)}, expected "
                                f"{wire.command_title(command)}; connection closed")
        return frame

    def _close_locked(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            sock.close()

    def close(self) -> None:
        """Close the connection (also wakes a request waiting in another thread)."""
        self._close_locked()


RECV_BUFFER = 1 << 21  # bytes asked for the state socket's receive buffer (UdpLink)


class UdpStats(NamedTuple):
    received: int  # valid RobotStates from the controller
    rejected_sources: int  # datagrams from any other address (or port, if required), dropped
    malformed: int  # datagrams from the controller that are not a valid RobotState, dropped
    last_rejected_source: tuple | None
    last_malformed: str | None  # why the last malformed datagram was dropped
    send_dropped: int  # commands the kernel refused to queue


def _resolve_ipv4(address: str) -> str:
    try:
        return socket.gethostbyname(address)
    except OSError as e:
        raise NotConnected(f"cannot resolve the controller address {address!r}: {e}") from None


class UdpLink:
    """The 1 kHz channel: RobotState from the controller, RobotCommand to it.

    Only datagrams from the controller's IP and source port are accepted: `source_port` None
    means the controller's UDP port (it sends from its bound port, normally 1337), 0 any port.
    """

    def __init__(self, local_address: str = "0.0.0.0", local_port: int = 1337,
                 controller_address: str = "192.168.0.160", controller_port: int = 1337,
                 source_port: int | None = None) -> None:
        self.controller_ip = check_destination(controller_address)
        self.controller_port = int(controller_port)
        self.source_port = self.controller_port if source_port is None else (source_port or None)
        self._dest = (self.controller_ip, self.controller_port)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # Room for about a second of states (a datagram costs ~2.3 kB of buffer): a process
        # stalled for longer than the default ~90 ms would lose states the recording must keep
        # (the loop answers only the newest and records the others). Capped by net.core.rmem_max.
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER)
        try:
            sock.bind((local_address, int(local_port)))
        except OSError as e:
            sock.close()
            raise NotConnected(f"cannot bind the RCI UDP socket to {local_address}:{local_port} "
                               f"({e.strerror or e}); another RCI client may be using it") from None
        sock.setblocking(False)
        self._sock = sock
        self._fileno = sock.fileno()
        self._poll = select.poll()
        self._poll.register(sock, select.POLLIN)
        self._readable = (sock,)
        # One byte more than a state: a longer datagram fills it and is seen as malformed.
        self._buf = np.zeros(wire.STATE_SIZE + 1, dtype=np.uint8)
        self._state_bytes = memoryview(self._buf)[: wire.STATE_SIZE]
        self._discard = wire.new_state()
        self.received = 0
        self.rejected_sources = 0
        self.malformed = 0
        self.send_dropped = 0
        self.last_rejected_source: tuple | None = None
        self.last_malformed: str | None = None

    @property
    def local(self) -> tuple[str, int]:
        """The bound (address, port)."""
        return self._sock.getsockname()

    @property
    def stats(self) -> UdpStats:
        return UdpStats(self.received, self.rejected_sources, self.malformed,
                        self.last_rejected_source, self.last_malformed, self.send_dropped)

    def recv_state(self, out: np.ndarray, timeout: float, spin_after: float | None = None,
                   on_spin: Callable[[], None] | None = None, polite: bool = False,
                   spin_until: float | None = None) -> bool:
        """Receive the next valid RobotState from the controller into `out` (a wire.new_state()
        record); False if none arrived within `timeout` s (0: only what is already queued).
        Foreign and malformed datagrams are counted and skipped; `out` changes only on True.

        spin_after: sleep only this long (s), then busy-poll until the timeout. A virtual CPU
        that halts while waiting can take milliseconds to be woken by the datagram; spinning
        through the short window where the next state is due keeps it awake. `on_spin` runs
        when the spinning starts and every WARM_EVERY s of it (the loop warms its working set
        there: the spin itself would push it out of the caches); `polite`: yield
        the CPU on every poll of the spin (at real-time priority, so that another task of the
        same priority, e.g. a simulator on this core, runs at once instead of after the spin);
        `spin_until` (s from now): the busy-poll ends there and the rest of the wait is asleep
        (None: it goes on to the timeout)."""
        sock = self._sock
        if sock is None:
            raise NotConnected("the UDP link is closed")
        deadline = spin_from = spin_end = -1.0
        while True:
            try:
                n, src = sock.recvfrom_into(self._buf)
            except BlockingIOError:
                now = time.monotonic()
                if deadline < 0:
                    if timeout <= 0:
                        return False
                    deadline = now + timeout
                    spin_from = next_warm = deadline if spin_after is None else now + spin_after
                    spin_end = deadline if spin_until is None else now + spin_until
                elif now >= deadline:
                    return False
                if now < spin_from or now >= spin_end:  # sleep (woken by a datagram) until
                    # the spinning starts, or after it; select, not poll: poll's timeout is whole
                    # milliseconds, rounded up, so a sub-millisecond sleep before a spin would
                    # outlast the state it waits for
                    wake = spin_from if now < spin_from else deadline
                    select.select(self._readable, (), (), max(min(wake, deadline) - now, 0.0))
                elif on_spin is not None and now >= next_warm:
                    on_spin()
                    next_warm = time.monotonic() + WARM_EVERY
                elif polite:
                    os.sched_yield()
                continue
            except ConnectionRefusedError:
                continue  # an ICMP error for an earlier command; nothing to receive
            except OSError as e:
                if self._sock is None:
                    raise NotConnected("the UDP link is closed") from None
                raise NotConnected(f"UDP receive failed: {e}") from None
            if src[0] != self.controller_ip or (
                self.source_port is not None and src[1] != self.source_port
            ):
                self.rejected_sources += 1
                self.last_rejected_source = src
            elif n != wire.STATE_SIZE:
                self.malformed += 1
                more = "more than " if n > wire.STATE_SIZE else ""
                self.last_malformed = (f"{more}{min(n, wire.STATE_SIZE)} bytes, "
                                       f"expected {wire.STATE_SIZE}")
            else:
                try:
                    wire.decode_state(self._state_bytes, out)
                except wire.WireError as e:
                    self.malformed += 1
                    self.last_malformed = str(e)
                else:
                    self.received += 1
                    return True
            # A dropped datagram: go on, but not past the deadline (a flood must not stall us).
            if timeout <= 0:
                continue
            now = time.monotonic()
            if deadline < 0:  # as on the first empty receive above
                deadline = now + timeout
                spin_from = next_warm = deadline if spin_after is None else now + spin_after
                spin_end = deadline if spin_until is None else now + spin_until
            elif now >= deadline:
                return False

    def recv_latest(self, out: np.ndarray, timeout: float) -> bool:
        """The newest state: everything queued is read (the last valid one lands in `out`); if
        nothing was queued, wait up to `timeout` s for the next one."""
        got = False
        while self.recv_state(out, 0.0):
            got = True
        return got or self.recv_state(out, timeout)

    def drain(self) -> int:
        """Discard every queued state (so control starts on a fresh one); returns how many."""
        n = 0
        while self.recv_state(self._discard, 0.0):
            n += 1
        return n

    def send_command(self, rec) -> bool:
        """Send a RobotCommand record (wire.new_command(), or a memoryview of its bytes: the
        loop's, which skips numpy's buffer export) to the controller, from its memory.
        False if the kernel's send queue was full (counted in send_dropped)."""
        try:
            self._sock.sendto(rec, self._dest)
            return True
        except BlockingIOError:
            self.send_dropped += 1
            return False
        except OSError as e:
            raise NotConnected(f"sending a RobotCommand to {self._dest[0]}:{self._dest[1]} "
                               f"failed: {e}") from None

    def close(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            try:
                self._poll.unregister(self._fileno)
            except (KeyError, ValueError):
                pass
            sock.close()
