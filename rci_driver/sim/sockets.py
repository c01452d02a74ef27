"""The simulator's sockets, all non-blocking in one poll set: which handler serves which socket.

One poll(0) system call per cycle sees every socket; a socket's handler runs with its events.
"""

from __future__ import annotations

import select
import socket
from collections.abc import Callable

POLL_IN = select.POLLIN | select.POLLPRI | select.POLLERR | select.POLLHUP

Handler = Callable[[int], None]


def receive(conn: socket.socket) -> bytes | None:
    """What a non-blocking stream socket has: None if nothing yet, b"" once it closed or failed."""
    try:
        return conn.recv(65536)
    except BlockingIOError:
        return None
    except OSError:
        return b""


class PollSet:
    def __init__(self, address: str) -> None:
        self.address = address
        self.poll = select.poll()
        self.handlers: dict[int, Handler] = {}

    def listen(self, port: int, backlog: int, handler: Handler) -> socket.socket:
        """A non-blocking TCP listener on the simulator's address, polled with `handler`."""
        ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        ls.bind((self.address, port))
        ls.listen(backlog)
        ls.setblocking(False)
        self.register(ls, handler)
        return ls

    def register(self, sock: socket.socket, handler: Handler) -> None:
        self.handlers[sock.fileno()] = handler
        self.poll.register(sock.fileno(), POLL_IN)

    def close(self, sock: socket.socket | None) -> None:
        """Stop polling `sock` and close it (None: nothing to do)."""
        if sock is None:
            return
        fd = sock.fileno()
        if fd >= 0 and fd in self.handlers:
            del self.handlers[fd]
            self.poll.unregister(fd)
        sock.close()


def accept(listener: socket.socket) -> socket.socket | None:
    """A new connection, non-blocking and without Nagle's delay; None if there was none."""
    try:
        conn, _ = listener.accept()
    except (BlockingIOError, OSError):
        return None
    conn.setblocking(False)
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return conn
