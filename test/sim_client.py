"""A tiny raw RCI client for the simulator's tests: wire.py + plain sockets, nothing else.

Deliberately independent of rci_driver.client.link / robot (the real client), so the simulator is
tested against the wire format itself. No tests live here.
"""

from __future__ import annotations

import select
import socket
import time
from contextlib import contextmanager

import numpy as np

from rci_driver import protocol as wire
from rci_driver import scheduling as rt
from rci_driver.spec import load_spec


@contextmanager
def realtime(priority: int = 40):
    """Run the test's answering loop at SCHED_FIFO (below the simulator's 80) when allowed: a
    busy machine must not make the test client miss cycles. Everything here blocks on sockets
    with timeouts, so nothing can spin at that priority."""
    status = rt.make_realtime(priority)
    try:
        yield status
    finally:
        if status.fifo:
            rt.make_normal()


class RawClient:
    def __init__(self, sim, connect: bool = True) -> None:
        self.sim = sim
        self.spec = load_spec(sim.model)
        self.n = self.spec.n
        self.packing = wire.JointPacking(self.spec.wire_slots)
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.udp.bind((sim.client_address, sim.client_port))
        self.tcp: socket.socket | None = None
        self._cid = 0
        self.state = wire.new_state()
        self._buf = bytearray(4096)
        self.strays = 0  # datagrams from another address (recv_state)
        if connect:
            self.connect()

    # -- TCP -------------------------------------------------------------------------------------

    def connect(self) -> None:
        self.tcp = socket.create_connection((self.sim.address, self.sim.port), timeout=2.0)
        self.reader = wire.FrameReader()

    def send_raw(self, data: bytes) -> None:
        self.tcp.sendall(data)

    def read_frame(self, timeout: float = 2.0) -> bytes:
        """One whole reply frame, read by its len field (robust to split reads)."""
        deadline = time.monotonic() + timeout
        while True:
            self.tcp.settimeout(max(0.01, deadline - time.monotonic()))
            chunk = self.tcp.recv(4096)
            if not chunk:
                raise ConnectionError("simulator closed the TCP connection")
            frames = self.reader.feed(chunk)
            if frames:
                assert len(frames) == 1 and self.reader.pending == 0, "one request, one reply"
                return frames[0]

    def request_raw(self, cmd: wire.Command, **fields) -> bytes:
        self._cid += 1
        self.send_raw(wire.encode_request(cmd, self._cid, **fields))
        raw = self.read_frame()
        return raw

    def request(self, cmd: wire.Command, **fields) -> wire.Frame:
        raw = self.request_raw(cmd, **fields)
        frame = wire.decode_reply(raw)
        assert frame.command_id == self._cid and frame.command == cmd
        return frame

    def status(self, cmd: wire.Command, **fields) -> int:
        return self.request(cmd, **fields).fields["status"]

    # -- UDP -------------------------------------------------------------------------------------

    def recv_state(self, timeout: float = 1.0) -> np.ndarray:
        """The next state from this simulator. A datagram from another address is passed over
        and counted in `strays`, as the driver's own link does: on a loaded host a simulator of
        an earlier test may still be streaming to the port this client was given."""
        deadline = time.monotonic() + timeout
        expected = (self.sim.address, self.sim.port)
        while True:
            self.udp.settimeout(max(deadline - time.monotonic(), 1e-4))
            n, addr = self.udp.recvfrom_into(self._buf)
            if addr == expected:
                break
            self.strays += 1
            if time.monotonic() > deadline:
                raise TimeoutError(f"only strays ({self.strays}, the last from {addr}) in "
                                   f"{timeout} s")
        wire.decode_state(memoryview(self._buf)[:n], out=self.state)
        return self.state

    def flush(self) -> None:
        """Throw away queued states."""
        self.udp.setblocking(False)
        try:
            while True:
                self.udp.recv(4096)
        except BlockingIOError:
            pass
        finally:
            self.udp.setblocking(True)

    def fresh_state(self, timeout: float = 1.0) -> np.ndarray:
        self.flush()
        return self.recv_state(timeout)

    def wait_state(self, predicate, timeout: float = 2.0) -> np.ndarray:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            s = self.recv_state()
            if predicate(s):
                return s
        raise AssertionError("no state satisfied the condition in time")

    def q(self, s=None) -> np.ndarray:
        return self.packing.unpack((self.state if s is None else s)["q"]).copy()

    def send_command(self, cmd: np.ndarray) -> None:
        self.udp.sendto(wire.encode(cmd), (self.sim.address, self.sim.port))

    def joint_command(self, message_id: int, q) -> np.ndarray:
        c = wire.new_command()
        c["message_id"] = message_id
        self.packing.pack(c["q_c"], q)
        return c

    def run(self, make_command, cycles: int, timeout: float = 0.5) -> list[np.ndarray]:
        """Answer `cycles` fresh states: make_command(k, state) -> command record or None."""
        self.flush()
        states = []
        for k in range(cycles):
            s = self.recv_state(timeout)
            states.append(s.copy())
            cmd = make_command(k, s)
            if cmd is not None:
                self.send_command(cmd)
        return states

    def drain_pending(self) -> bool:
        r, _, _ = select.select([self.udp], [], [], 0)
        return bool(r)

    def close(self) -> None:
        self.udp.close()
        if self.tcp is not None:
            self.tcp.close()


def drive(client: RawClient, kind: str, f, cycles: int, stop_on_error: bool = True,
          timeout: float = 0.5) -> list[np.ndarray]:
    """Answer fresh states with a trajectory of time t = (message_id - first id) * 1 ms, so a
    late or lost answer does not distort it: kind 'joint' (f -> q), 'cartesian' (f -> 4x4 pose,
    or (pose, psi)), 'torque' (f -> tau). Returns the states seen (copies)."""
    client.flush()
    states: list[np.ndarray] = []
    id0 = None
    cmd = wire.new_command()
    pack = client.packing.pack
    for _ in range(cycles):
        s = client.recv_state(timeout)
        states.append(s.copy())
        if stop_on_error and s["errors"].any():
            break
        mid = int(s["message_id"])
        id0 = mid if id0 is None else id0
        t = (mid - id0) * 1e-3
        cmd[...] = 0
        cmd["message_id"] = mid
        if kind == "joint":
            pack(cmd["q_c"], f(t))
            cmd["toolTobase_pos_c"] = s["toolTobase_pos_m"]
        elif kind == "cartesian":
            out = f(t)
            pose, psi = out if isinstance(out, tuple) else (out, None)
            cmd["toolTobase_pos_c"] = np.asarray(pose, dtype=float).ravel()
            cmd["q_c"] = s["q"]
            if psi is not None:
                cmd["psi_valid"] = 1
                cmd["psi_c"] = psi
        elif kind == "torque":
            pack(cmd["tau_c"], f(t))
        else:
            raise ValueError(kind)
        client.send_command(cmd)
    return states


def error_bits(state: np.ndarray) -> list[int]:
    return [int(i) for i in np.flatnonzero(state["errors"])]
