"""The simulator's two stream channels: the RCI command connection (one client at a time, the
newest wins) and the JSON-lines control interface (any number of connections)."""

from __future__ import annotations

import json
import socket
import sys
from collections.abc import Callable

from rci_driver import protocol as wire
from rci_driver.sim.control import ControlHandler
from rci_driver.sim.requests import handle_request
from rci_driver.sim.robot import SimRobot
from rci_driver.sim.sockets import PollSet, accept, receive

_MAX_CONTROL_LINE = 1 << 20


class CommandChannel:
    """The RCI TCP port: frames in, one reply written whole per request."""

    def __init__(self, polls: PollSet, port: int, robot: SimRobot,
                 on_reboot: Callable[[], None]) -> None:
        self.polls = polls
        self.port = port
        self.robot = robot
        self.on_reboot = on_reboot
        self.requests: dict[str, int] = {}  # TCP requests served, by command name (for tests)
        self._listener: socket.socket | None = None
        self._conn: socket.socket | None = None
        self._reader: wire.FrameReader | None = None

    def listen(self) -> None:
        self._listener = self.polls.listen(self.port, 4, self._accept)

    def stop_listening(self) -> None:
        self.polls.close(self._listener)
        self._listener = None

    def close(self) -> None:
        self.drop()
        self.stop_listening()

    def _accept(self, events: int) -> None:
        conn = accept(self._listener)
        if conn is None:
            return
        if self._conn is not None:  # one client at a time: the newest wins
            self.drop()
        self._conn = conn
        self._reader = wire.FrameReader()
        self.robot.counters["tcp_connections"] += 1
        self.polls.register(conn, self._serve)

    def drop(self) -> bool:
        """Close the client's connection; whether there was one."""
        had = self._conn is not None
        self.polls.close(self._conn)
        self._conn = None
        self._reader = None
        return had

    def _serve(self, events: int) -> None:
        conn, robot = self._conn, self.robot
        data = receive(conn)
        if data is None:
            return
        if not data:
            try:
                self._reader.close()  # a frame cut off by the end of the stream is a rejection
            except wire.WireError as e:
                self._malformed(e)
            self.drop()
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
                self._malformed(e)
                return
            name = frame.command.name
            self.requests[name] = self.requests.get(name, 0) + 1
            reply = handle_request(robot, frame)
            try:
                sent = conn.send(reply)  # one write of exactly the reply size
            except OSError:
                sent = -1
            if sent != len(reply):
                print(f"rci_driver.sim: TCP reply to {frame.command.name} not sent whole; "
                      "dropping the connection", file=sys.stderr)
                self.drop()
                return
            if frame.command == wire.Command.REBOOT_ROBOT and reply[10] == 0:
                self.on_reboot()
                return
        if error is not None:
            self._malformed(error)

    def _malformed(self, e: Exception) -> None:
        self.robot.counters["malformed_tcp"] += 1
        print(f"rci_driver.sim: malformed TCP request, closing the connection: {e}",
              file=sys.stderr)
        self.drop()


class ControlChannel:
    """The control interface: one JSON request per line, one reply line each."""

    def __init__(self, polls: PollSet, port: int, handler: ControlHandler) -> None:
        self.polls = polls
        self.port = port
        self.handler = handler
        self._listener: socket.socket | None = None
        self._conns: dict[int, tuple[socket.socket, bytearray]] = {}

    def listen(self) -> None:
        self._listener = self.polls.listen(self.port, 8, self._accept)

    def close(self) -> None:
        for sock, _ in list(self._conns.values()):
            self.polls.close(sock)
        self._conns.clear()
        self.polls.close(self._listener)
        self._listener = None

    def _accept(self, events: int) -> None:
        conn = accept(self._listener)
        if conn is None:
            return
        fd = conn.fileno()
        self._conns[fd] = (conn, bytearray())
        self.polls.register(conn, lambda ev: self._serve(fd))

    def _serve(self, fd: int) -> None:
        conn, buf = self._conns[fd]
        data = receive(conn)
        if data is None:
            return
        if not data:
            self._close(fd)
            return
        buf += data
        while True:
            nl = buf.find(b"\n")
            if nl < 0:
                if len(buf) > _MAX_CONTROL_LINE:
                    self._close(fd)
                return
            line = bytes(buf[:nl])
            del buf[: nl + 1]
            if not line.strip():
                continue
            reply = self.handler.handle_line(line)
            out = (json.dumps(reply, separators=(",", ":")) + "\n").encode()
            try:
                conn.setblocking(True)
                conn.sendall(out)  # a test tool's reply; the loop may wait for it
                conn.setblocking(False)
            except OSError:
                self._close(fd)
                return

    def _close(self, fd: int) -> None:
        conn, _ = self._conns.pop(fd)
        self.polls.close(conn)
