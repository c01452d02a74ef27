"""TcpLink and UdpLink against real loopback sockets.

The TCP peer here is a tiny raw server scripted per test (split, late, stale, wrong replies),
because the simulated controller always answers correctly; the Robot tests use the simulator.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
from helpers import loopback_address
from raw_server import RawServer

from rci_driver import protocol as wire
from rci_driver.client.link import TcpLink, UdpLink
from rci_driver.errors import CommandTimeout, NotConnected, ProtocolError

C = wire.Command


def loopback_pair() -> tuple[str, str]:
    """Two different random loopback addresses (parallel runs must not collide)."""
    a = loopback_address()
    b = a
    while b == a:
        b = loopback_address()
    return a, b


def reply(frame: wire.Frame, status: int = 0, cid: int | None = None, command=None) -> bytes:
    return wire.encode_reply(command or frame.command, frame.command_id if cid is None else cid,
                             status=status)


@pytest.fixture
def addr() -> str:
    return loopback_pair()[0]


def serve(addr, script):
    server = RawServer(addr, script)
    link = TcpLink(server.address, server.port, timeout=1.0)
    return server, link


def test_reply_split_into_single_bytes_is_reassembled(addr):
    def script(conn, f):
        model = wire.encode_reply(
            C.LOAD_ROBOT_MODEL, f.command_id, status=0, dh_param=np.arange(28.0),
            rob_dim=np.zeros(21), dynamic_with_friction=np.zeros(66),
            dynamic_without_friction=np.ones(45))
        for i in range(0, len(model), 97):  # many pieces, each its own segment
            conn.sendall(model[i : i + 97])
            time.sleep(0.001)  # the scenario: each piece leaves in a segment of its own

    server, link = serve(addr, script)
    try:
        frame = link.request(C.LOAD_ROBOT_MODEL)
        assert frame.command is C.LOAD_ROBOT_MODEL
        np.testing.assert_array_equal(frame.fields["dh_param"], np.arange(28.0))
        np.testing.assert_array_equal(frame.fields["dynamic_without_friction"], np.ones(45))
    finally:
        link.close()
        server.close()


def test_command_ids_increment_and_request_is_one_frame(addr):
    server, link = serve(addr, lambda conn, f: conn.sendall(reply(f)))
    try:
        link.request(C.SET_MOTOR_POWER, power=1)
        link.request(C.STOP_MOVE)
        link.request(C.START_MOVE, controller_mode=2, motion_mode=1)
        assert [r.command_id for r in server.requests] == [1, 2, 3]
        assert server.requests[0].fields == {"power": 1}
        assert server.requests[2].fields == {"controller_mode": 2, "motion_mode": 1}
    finally:
        link.close()
        server.close()


def test_stale_reply_before_the_right_one_is_skipped_and_counted(addr):
    def script(conn, f):
        # an answer to an older id, then (in the same segment) the right one
        conn.sendall(reply(f, status=1, cid=f.command_id - 1) + reply(f, status=0))

    server, link = serve(addr, script)
    try:
        link.request(C.STOP_MOVE)  # id 1: its stale partner has id 0
        frame = link.request(C.STOP_MOVE)
        assert frame.command_id == 2 and frame.fields["status"] == 0
        assert link.stale_replies == 2
    finally:
        link.close()
        server.close()


def test_late_reply_times_out_then_is_skipped_by_the_next_request(addr):
    def script(conn, f):
        if f.command_id == 1:
            time.sleep(0.5)  # longer than the link's timeout
        conn.sendall(reply(f, status=f.command_id))

    server = RawServer(addr, script)
    link = TcpLink(server.address, server.port, timeout=0.25)
    try:
        t0 = time.monotonic()
        with pytest.raises(CommandTimeout, match=r"SetMotorPower \(command_id 1\).*0.25 s"):
            link.request(C.SET_MOTOR_POWER, power=1)
        assert 0.2 < time.monotonic() - t0 < 0.5
        assert link.connected
        link.timeout = 1.0
        frame = link.request(C.GET_MOTOR_STATE)
        assert frame.command_id == 2 and frame.fields["status"] == 2
        assert link.stale_replies == 1
    finally:
        link.close()
        server.close()


def test_eof_raises_not_connected_and_closes(addr):
    server, link = serve(addr, lambda conn, f: "close")
    try:
        with pytest.raises(NotConnected, match="closed the TCP connection"):
            link.request(C.GET_MOTOR_STATE)
        assert not link.connected
        with pytest.raises(NotConnected, match="closed"):
            link.request(C.GET_MOTOR_STATE)
    finally:
        server.close()


def test_reply_for_another_command_is_a_protocol_error(addr):
    server, link = serve(addr, lambda conn, f: conn.sendall(reply(f, command=C.STOP_MOVE)))
    try:
        with pytest.raises(ProtocolError, match="is for StopMove, expected SetMotorPower"):
            link.request(C.SET_MOTOR_POWER, power=0)
        assert not link.connected
    finally:
        server.close()


def test_garbage_length_is_a_protocol_error(addr):
    server, link = serve(addr, lambda conn, f: conn.sendall(b"\xff\xff" + bytes(20)))
    try:
        with pytest.raises(ProtocolError, match="length 65535"):
            link.request(C.STOP_MOVE)
        assert not link.connected
    finally:
        server.close()


def test_concurrent_requests_each_get_their_own_reply(addr):
    # The reply's status echoes the id's parity, so a mix-up between threads would show.
    server, link = serve(addr, lambda conn, f: conn.sendall(reply(f, status=f.command_id % 2)))
    errors = []

    def worker():
        for _ in range(50):
            frame = link.request(C.GET_MOTOR_STATE)
            if frame.fields["status"] != frame.command_id % 2:
                errors.append(frame)

    threads = [threading.Thread(target=worker) for _ in range(4)]
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join(10)
        assert not errors
        assert sorted(r.command_id for r in server.requests) == list(range(1, 201))
        assert link.stale_replies == 0
    finally:
        link.close()
        server.close()


def test_connect_to_nothing_names_address_and_hmi(addr):
    s = socket.socket()
    s.bind((addr, 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    with pytest.raises(NotConnected) as e:
        TcpLink(addr, port, timeout=0.5)
    assert f"{addr}:{port}" in str(e.value)
    assert "HMI" in str(e.value)


# ---------------------------------------------------------------------------------------------
# UDP


@pytest.fixture
def udp():
    """(link, controller socket, spoofer socket) on three different loopback addresses."""
    ctrl_addr, client_addr = loopback_pair()
    ctrl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ctrl.bind((ctrl_addr, 0))
    link = UdpLink(client_addr, 0, ctrl_addr, ctrl.getsockname()[1])
    spoof_addr = ctrl_addr
    while spoof_addr in (ctrl_addr, client_addr):
        spoof_addr = loopback_pair()[0]
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoof.bind((spoof_addr, 0))
    yield link, ctrl, spoof
    link.close()
    ctrl.close()
    spoof.close()


def state_bytes(message_id: int, q0: float = 0.0) -> bytes:
    s = wire.new_state()
    s["message_id"] = message_id
    s["q"][0] = q0
    s["robot_mode"] = wire.RobotMode.IDLE
    return wire.encode(s)


def test_udp_accepts_the_controller_and_drops_others(udp):
    link, ctrl, spoof = udp
    out = wire.new_state()
    spoof.sendto(state_bytes(99, 9.9), link.local)
    ctrl.sendto(state_bytes(1, 0.5), link.local)
    assert link.recv_state(out, 1.0)
    assert out["message_id"] == 1 and out["q"][0] == 0.5
    assert link.rejected_sources == 1
    assert link.last_rejected_source == spoof.getsockname()
    assert link.received == 1


def test_udp_malformed_is_dropped_and_out_untouched(udp):
    link, ctrl, _ = udp
    out = wire.new_state()
    out["message_id"] = 7
    bad_mode = bytearray(state_bytes(2))
    bad_mode[-1] = 200  # robot_mode out of range
    for data in (b"short", state_bytes(3) + b"x", bytes(bad_mode)):
        ctrl.sendto(data, link.local)
    assert not link.recv_state(out, 0.2)
    assert out["message_id"] == 7
    assert link.malformed == 3
    assert "robot_mode" in link.last_malformed
    assert link.stats.malformed == 3 and link.stats.received == 0


def test_udp_required_source_port(udp):
    link, ctrl, _ = udp
    strict = UdpLink(loopback_pair()[0], 0, link.controller_ip, link.controller_port,
                     source_port=ctrl.getsockname()[1])
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind((link.controller_ip, 0))  # the controller's address, another port
    try:
        out = wire.new_state()
        other.sendto(state_bytes(1), strict.local)
        ctrl.sendto(state_bytes(2), strict.local)
        assert strict.recv_state(out, 1.0) and out["message_id"] == 2
        assert strict.rejected_sources == 1
    finally:
        other.close()
        strict.close()


def test_udp_timeout_latest_and_drain(udp):
    link, ctrl, _ = udp
    out = wire.new_state()
    t0 = time.monotonic()
    assert not link.recv_state(out, 0.05)
    assert time.monotonic() - t0 >= 0.045
    assert not link.recv_state(out, 0.0)
    for i in range(1, 6):
        ctrl.sendto(state_bytes(i), link.local)
    time.sleep(0.05)  # the kernel queues them (no signal says when; loopback takes microseconds)
    assert link.recv_latest(out, 0.1) and out["message_id"] == 5
    for i in range(6, 9):
        ctrl.sendto(state_bytes(i), link.local)
    time.sleep(0.05)  # as above: all three queued before the drain
    assert link.drain() == 3
    assert not link.recv_state(out, 0.0)


def test_udp_busy_polls_only_inside_its_spin_window(udp):
    """spin_after / spin_until: asleep before the window and after it (the CPU the receive
    takes is the window's, not the timeout's), and a state inside it is received."""
    link, ctrl, _ = udp
    out = wire.new_state()
    wall, cpu = time.monotonic(), time.thread_time()
    assert not link.recv_state(out, 0.2, spin_after=0.05, spin_until=0.07)
    wall, cpu = time.monotonic() - wall, time.thread_time() - cpu
    assert wall >= 0.195
    assert cpu < 0.06, f"{cpu * 1e3:.1f} ms of CPU for a 20 ms spin window in a 200 ms wait"
    wall, cpu = time.monotonic(), time.thread_time()
    assert not link.recv_state(out, 0.06, spin_after=0.0)  # no spin_until: spins to the timeout
    assert time.thread_time() - cpu > 0.3 * (time.monotonic() - wall)
    threading.Timer(0.03, ctrl.sendto, (state_bytes(4), link.local)).start()
    assert link.recv_state(out, 0.2, spin_after=0.0, spin_until=0.01)  # woken, asleep
    assert out["message_id"] == 4


def test_udp_send_command_sends_the_record_bytes(udp):
    link, ctrl, _ = udp
    cmd = wire.new_command()
    cmd["message_id"] = 123456789
    cmd["q_c"][:] = np.linspace(-1, 1, 7)
    assert link.send_command(cmd)
    ctrl.settimeout(1.0)
    data, src = ctrl.recvfrom(2048)
    assert data == wire.encode(cmd) and len(data) == wire.COMMAND_SIZE
    assert src == link.local
    assert wire.decode_command(data)["message_id"] == 123456789


def test_udp_bind_conflict_is_not_connected(udp):
    link, _, _ = udp
    host, port = link.local
    with pytest.raises(NotConnected, match=f"{host}:{port}"):
        UdpLink(host, port, "127.0.0.1", 1337)


def test_udp_closed_link_raises():
    link = UdpLink(loopback_pair()[0], 0, "127.0.0.1", 1337)
    link.close()
    with pytest.raises(NotConnected):
        link.recv_state(wire.new_state(), 0.0)
