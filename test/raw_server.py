"""A tiny raw TCP peer scripted per test (split, late, stale, wrong replies), shared by the link
and fuzz tests.
"""

from __future__ import annotations

import socket
import threading

from rci_driver import protocol as wire


class RawServer:
    """One-connection TCP server; `script(conn, frames)` answers each request as the test likes."""

    def __init__(self, address: str, script) -> None:
        self.sock = socket.socket()
        self.sock.bind((address, 0))
        self.sock.listen(1)
        self.address, self.port = self.sock.getsockname()
        self.requests: list[wire.Frame] = []
        self.error: BaseException | None = None
        self._script = script
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            conn, _ = self.sock.accept()
            with conn:
                reader = wire.FrameReader()
                while True:
                    data = conn.recv(4096)
                    if not data:
                        return
                    for raw in reader.feed(data):
                        frame = wire.decode_request(raw)
                        self.requests.append(frame)
                        if self._script(conn, frame) == "close":
                            return
        except BaseException as e:  # noqa: BLE001 - reported by the test
            self.error = e

    def close(self) -> None:
        """Close the listener; raise what the test's script raised. An OSError is the
        connection's (the client closed or reset it, or the listener closed under accept) and
        part of the scenarios; anything else is a broken script, which must fail the test."""
        self.sock.close()
        self._thread.join(2)
        if self.error is not None and not isinstance(self.error, OSError):
            raise AssertionError(f"the raw server's script raised {self.error!r}") from self.error

