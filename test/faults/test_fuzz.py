"""Bad bytes on the wire, both sides: the parsers fuzzed in-process and over real loopback sockets.

Every example is held to an oracle from the wire spec (fuzz_support), so a parser must reject
exactly what is invalid, count it, and pass valid bytes unchanged. Over sockets: the simulator
must keep streaming and answering, count each rejection and never run a mutated or spoofed
command; the client must drop and count spoofed and malformed states while a loop runs, without
the motion noticing, and send commands only to its controller. test_wire.py holds the round
trips and plain random bytes; a longer campaign is bench/fuzz.py.
"""

from __future__ import annotations

import random
import socket
import threading
import time

import numpy as np
import pytest
from fuzz_support import (
    KINDS,
    check_decode,
    check_stream,
    command_problem,
    exchange,
    frame_problem,
    mutate,
    sample_command,
    sample_reply,
    sample_request,
    sample_state,
    split_stream,
    state_problem,
)
from helpers import connect_robot, loopback_address, poll_until, sim_fixture
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from raw_server import RawServer
from sim_client import RawClient, realtime

from rci_driver import protocol as wire
from rci_driver.client.link import TcpLink, UdpLink
from rci_driver.controllers import run as control
from rci_driver.errors import CommandTimeout, ProtocolError
from rci_driver.realtime.loop import MotionFinished
from rci_driver.sim.options import SimOptions

C = wire.Command
ops = st.lists(st.tuples(st.sampled_from(KINDS), st.integers(0, 2047), st.integers(0, 255)),
               min_size=1, max_size=4)
rngs = st.randoms(use_true_random=False)
SOCKETS = settings(max_examples=40, deadline=None,
                   suppress_health_check=[HealthCheck.function_scoped_fixture,
                                          HealthCheck.too_slow])
# Requests a fuzzed TCP stream may carry whole: read-only ones (nothing on the robot changes).
HARMLESS = (C.GET_MOTOR_STATE, C.GET_SAFETY_STOP_STATE, C.GET_DI_STATE, C.LOAD_ROBOT_MODEL)


def other_loopback(*taken: str) -> str:
    a = loopback_address()
    while a in taken:
        a = loopback_address()
    return a


def udp_socket(address: str) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((address, 0))
    return s


# ---------------------------------------------------------------------------------------------
# In-process: mutated messages against the oracle


@pytest.mark.unit
@settings(max_examples=300, deadline=None)
@given(rng=rngs, mutations=ops)
def test_mutated_udp_packets_are_rejected_exactly_when_invalid(rng, mutations):
    for sample, decode, oracle in ((sample_state, wire.decode_state, state_problem),
                                   (sample_command, wire.decode_command, command_problem)):
        data = mutate(sample(rng), mutations)
        out = wire.new_state() if decode is wire.decode_state else wire.new_command()
        out.reshape(1).view(np.uint8)[:] = 0xAB
        before = out.tobytes()
        verdict = check_decode(decode, data, oracle(data))
        if verdict != "ok":
            with pytest.raises(wire.WireError):
                decode(data, out)
            assert out.tobytes() == before  # a rejected packet leaves the caller's record alone


@pytest.mark.unit
@settings(max_examples=300, deadline=None)
@given(rng=rngs, mutations=ops, reply=st.booleans())
def test_mutated_tcp_frames_are_rejected_exactly_when_invalid(rng, mutations, reply):
    data = sample_request(rng)
    if reply:
        frame = wire.decode_request(data)
        data = sample_reply(rng, frame.command, frame.command_id)
    data = mutate(data, mutations)
    decode = wire.decode_reply if reply else wire.decode_request
    check_decode(decode, data, frame_problem(data, reply))


@pytest.mark.unit
@settings(max_examples=200, deadline=None)
@given(rng=rngs, n=st.integers(0, 6), mutations=st.one_of(st.just([]), ops),
       chunk=st.integers(1, 400))
def test_frame_reader_splits_mutated_streams_like_the_spec(rng, n, mutations, chunk):
    """A stream of whole requests, perhaps mutated, fed in arbitrary pieces: the frames the
    reader returns are the ones the len fields delimit, and a bad len or a cut-off frame is an
    error (never a hang: every call returns)."""
    stream = mutate(b"".join(sample_request(rng) for _ in range(n)), mutations)
    check_stream(stream, chunk)


@pytest.mark.unit
@settings(max_examples=150, deadline=None)
@given(command=st.integers(-3, 30), command_id=st.one_of(st.integers(-2, 2**33), st.floats()),
       value=st.one_of(st.none(), st.text(max_size=3), st.floats(), st.integers(-300, 300),
                       st.lists(st.floats(), max_size=20)))
def test_encoding_bad_values_raises_wire_error_only(command, command_id, value):
    """The encoders refuse what the wire cannot carry (WireError), never crash with another
    exception (the client validates first; this is the last line)."""
    try:
        spec = wire.COMMANDS[wire.Command(command)]
    except ValueError:
        with pytest.raises(wire.WireError, match="unknown command id"):
            wire.encode_request(command, 1)
        return
    fields = {f.name: value for f in spec.request.fields}
    try:
        data = wire.encode_request(command, command_id, **fields)
    except wire.WireError:
        return
    assert wire.decode_request(data).command_id == command_id


# ---------------------------------------------------------------------------------------------
# The simulated controller over loopback


sim = sim_fixture(loss_threshold=1000)


def counters(sim) -> dict:
    return sim.control.status()["counters"]


def delta(after: dict, before: dict) -> dict:
    return {k: after[k] - before[k] for k in after if after[k] != before[k]}


@SOCKETS
@given(rng=rngs, datagrams=st.lists(st.tuples(st.booleans(), st.one_of(ops, st.none())),
                                    min_size=5, max_size=30))
def test_sim_counts_every_bad_datagram_and_keeps_streaming(sim, client, rng, datagrams):
    """Mutated commands (or random bytes) from the client's address or a spoofed one: each is
    counted in its class; none runs (the arm is idle, so a valid one is an idle command)."""
    spoof = udp_socket(other_loopback(sim.address, sim.client_address))
    try:
        expected = {"rejected_sources": 0, "malformed_udp": 0, "idle_commands": 0}
        before = counters(sim)
        for spoofed, mutations in datagrams:
            data = (rng.randbytes(rng.randrange(1500)) if mutations is None
                    else mutate(sample_command(rng), mutations))
            (spoof if spoofed else client.udp).sendto(data, (sim.address, sim.port))
            kind = ("rejected_sources" if spoofed else
                    "malformed_udp" if command_problem(data) else "idle_commands")
            expected[kind] += 1
        after = counters(sim)
        d = delta(after, before)
        for k, v in expected.items():
            assert d.get(k, 0) == v, (k, d)
        assert d.get("commands_received", 0) == len(datagrams) - expected["rejected_sources"]
        assert d.get("commands_executed", 0) == 0
        assert d.get("states_sent", 0) > 0  # still streaming
        assert client.status(C.GET_MOTOR_STATE) == 1  # still answering
    finally:
        spoof.close()


def test_sim_never_runs_spoofed_or_mutated_commands_during_motion(sim, client):
    """While a joint motion holds still, every cycle also brings a command that would move joint 1
    by 0.5 rad: spoofed (with the right id), malformed, or for a future state. None may run: the
    arm stays put, no error bit, and each is counted in its class."""
    rng = random.Random(7)
    spoof = udp_socket(other_loopback(sim.address, sim.client_address))
    assert client.status(C.START_MOVE, controller_mode=0, motion_mode=1) == 0
    try:
        q0 = client.q(client.fresh_state())
        hold, evil = wire.new_command(), wire.new_command()
        sent = {"rejected_sources": 0, "malformed_udp": 0, "future_commands": 0}
        before = counters(sim)
        cycles = 1200
        for k in range(cycles):
            s = client.recv_state(0.5)
            mid = int(s["message_id"])
            hold["message_id"] = evil["message_id"] = mid
            client.packing.pack(hold["q_c"], q0)
            client.packing.pack(evil["q_c"], q0 + np.r_[0.5, np.zeros(client.n - 1)])
            client.send_command(hold)
            kind = ("rejected_sources", "malformed_udp", "future_commands")[k % 3]
            if kind == "rejected_sources":
                spoof.sendto(wire.encode(evil), (sim.address, sim.port))
            elif kind == "malformed_udp":
                data = b""
                while not command_problem(data) or len(data) < 8:
                    data = mutate(wire.encode(evil), [(rng.choice(KINDS), rng.randrange(400),
                                                       rng.randrange(256))])
                    if len(data) == 290:
                        data = data[:192] + bytes([2 + rng.randrange(254)]) + data[193:]
                client.udp.sendto(data, (sim.address, sim.port))
            else:
                evil["message_id"] = mid + 1 + rng.randrange(10**6)
                client.udp.sendto(wire.encode(evil), (sim.address, sim.port))
            sent[kind] += 1
        # every datagram counted: a stalled simulator drains its socket up to a cycle's deadline
        # and may answer this status before the last few (a fresh-clone CI: 398 of 400)
        def counted():
            st = sim.control.status()
            d = delta(st["counters"], before)
            return st if all(d.get(k, 0) == v for k, v in sent.items()) else None

        st_ = poll_until(counted, 2.0, "the simulator counting every datagram sent",
                         detail=lambda: delta(sim.control.status()["counters"], before))
        d = delta(st_["counters"], before)
        assert st_["errors"] == [] and st_["moving"], st_["last_error"]
        np.testing.assert_allclose(st_["q"], q0, atol=1e-3)
        # and the holds ran (the run is not vacuous): most cycles, by a margin a stalled host
        # leaves (a CI run with heavy host steal ran 938 of 1200)
        assert d.get("commands_executed", 0) >= 0.5 * cycles, d
    finally:
        client.status(C.STOP_MOVE)
        spoof.close()


@SOCKETS
@given(rng=rngs, n=st.integers(0, 3), mutations=ops, chunk=st.integers(1, 200))
def test_sim_tcp_stream_fuzz(sim, rng, n, mutations, chunk):
    """Harmless requests, then one mutated frame, in arbitrary pieces, on a fresh connection:
    the valid ones are answered, the bad one is counted once and the connection closed; nothing
    else runs; the stream goes on and a new connection is served."""
    prefix = b"".join(sample_request(rng, HARMLESS) for _ in range(n))
    bad = mutate(sample_request(rng), mutations)
    frames, problem = split_stream(prefix + bad)
    valid = []
    for f in frames:
        if frame_problem(f) is not None:
            problem = problem or "frame"
            break
        valid.append(wire.decode_request(f))
    assume(all(f.command in HARMLESS for f in valid) and len(valid) >= n)
    before = sim.control.status()
    stream = prefix + bad
    # a clean or cut-off end: end the stream, so the sim sees the cut-off frame now
    replies, closed = exchange((sim.address, sim.port), stream, chunk, len(valid),
                               end_stream=problem in (None, "truncated"))
    assert [wire.decode_reply(r).command_id for r in replies] == [f.command_id for f in valid]
    assert closed  # after the error, or at our end of the stream
    after = sim.control.status()
    d = delta(after["counters"], before["counters"])
    assert d.get("malformed_tcp", 0) == (0 if problem is None else 1), (problem, d)
    assert d.get("tcp_requests", 0) == len(valid)
    assert set(after["requests"]) <= {c.name for c in HARMLESS} | set(before["requests"])
    changed = {k for k, v in after["settings"].items() if v != before["settings"][k]}
    assert not changed and after["motor_on"] == before["motor_on"], changed
    assert d.get("states_sent", 0) > 0
    probe = RawClient(sim)
    try:
        assert probe.status(C.GET_SAFETY_STOP_STATE) == 0
        probe.recv_state()
    finally:
        probe.close()


# ---------------------------------------------------------------------------------------------
# The client over loopback


def expected_link_outcome(data: bytes, command: wire.Command, command_id: int) -> set[str]:
    """What TcpLink.request must do with these reply bytes: return the "frame", raise a
    "protocol" error, or time out ("timeout": only stale ids or a cut-off frame)."""
    frames, problem = split_stream(data)
    outcome = "protocol" if problem == "frame_length" else "timeout"
    for f in frames:
        if frame_problem(f, reply=True) is not None:
            outcome = "protocol"
            break
        reply = wire.decode_reply(f)
        if reply.command_id == command_id:
            outcome = "frame" if reply.command is command else "protocol"
            break
    # bad bytes behind a good reply may arrive in the same read and fail it first
    return {outcome, "protocol"} if problem == "frame_length" else {outcome}


@SOCKETS
@given(rng=rngs, mutations=ops)
def test_tcp_link_never_returns_a_mutated_reply(rng, mutations):
    """The controller answers with a mutated reply: the link returns it only when it is a valid
    reply to this request; a bad one is a ProtocolError, a stale id or a short read a timeout."""
    cmd = rng.choice(HARMLESS)
    data = mutate(sample_reply(rng, cmd, 1), mutations)
    server = RawServer(other_loopback(), lambda conn, frame: conn.sendall(data))
    link = TcpLink(server.address, server.port, timeout=0.15)
    try:
        try:
            frame = link.request(cmd, **{f.name: 1 for f in wire.COMMANDS[cmd].request.fields})
            outcome = "frame"
            assert frame.command is cmd and frame.command_id == 1
        except ProtocolError:
            outcome = "protocol"
            assert not link.connected
        except CommandTimeout:
            outcome = "timeout"
        assert outcome in expected_link_outcome(data, cmd, 1), data.hex()
    finally:
        link.close()
        server.close()


def test_client_loop_drops_spoofed_and_malformed_states(sim):
    """A Robot holds still in a 1 kHz loop while its UDP port gets spoofed states (another
    127.x address, or the controller's address from another port) and malformed ones from the
    controller itself: all are dropped and counted, the callback never sees one, the motion is
    unaffected, and no command goes anywhere but to the controller."""
    rng = random.Random(3)
    sim.control.reset(motors_on=True)
    robot = connect_robot(sim)
    spoofers = [udp_socket(other_loopback(sim.address, sim.client_address)),
                udp_socket(sim.address)]
    for s in spoofers:
        s.setblocking(False)
    fake = wire.new_state()
    fake["message_id"] = 2**62
    fake["q"][:] = 1.0
    fake["errors"][3] = 1
    fake["robot_mode"] = wire.RobotMode.REFLEX
    sent = {"spoofed": 0, "malformed": 0}
    done = threading.Event()

    def fuzz():
        for k in range(300):
            if k % 2:
                spoofers[k % 4 // 2].sendto(wire.encode(fake), robot.udp.local)
                sent["spoofed"] += 1
            else:
                data = mutate(sample_state(rng), [(rng.choice(KINDS), rng.randrange(1300),
                                                   rng.randrange(256))])
                if state_problem(data):
                    sim.control.send_raw(data)
                    sent["malformed"] += 1
            time.sleep(0.002)  # the scenario: the bad datagrams come paced, among the states
        done.set()

    seen = []
    try:
        q0 = robot.read_state().q.copy()
        robot.start_move(wire.ControllerMode.JOINT_POSITION, wire.StartMotionMode.JOINT_POSITION)
        worker = threading.Thread(target=fuzz)

        def hold(state, dt):
            if not seen:
                worker.start()
            seen.append((int(state.message_id), state.q.copy(), state.errors.any()))
            return MotionFinished(q0) if done.is_set() else q0

        with realtime():
            control.control(robot, hold, priority=40)
        worker.join(5)
        robot.read_state()  # drain what is still queued
        stats = robot.udp_stats
        assert sent["spoofed"] == 150 and sent["malformed"] > 50
        assert stats.rejected_sources == sent["spoofed"]
        assert stats.malformed == sent["malformed"]
        ids = np.array([m for m, _, _ in seen])
        # the controller saw each state once, in stream order (ids strictly increasing: none
        # repeated, none reordered) and never the spoofed one (its id 2**62 would stand out)
        assert ids.max() < 2**61 and np.all(np.diff(ids) > 0), ids
        assert not any(e for _, _, e in seen)
        assert max(float(np.max(np.abs(q - q0))) for _, q, _ in seen) < 1e-3
        assert sim.control.status()["errors"] == []
        for s in spoofers:  # commands went to the controller only
            with pytest.raises(BlockingIOError):
                s.recv(4096)
    finally:
        for s in spoofers:
            s.close()
        robot.close()


def test_udp_link_sends_only_to_its_controller_and_requires_its_port():
    ctrl_ip, client_ip = other_loopback(), other_loopback()
    ctrl = udp_socket(ctrl_ip)
    same_ip = udp_socket(ctrl_ip)  # the controller's address, another port
    link = UdpLink(client_ip, 0, ctrl_ip, ctrl.getsockname()[1])
    try:
        assert link.source_port == ctrl.getsockname()[1]  # the default: the controller's port
        out = wire.new_state()
        same_ip.sendto(wire.encode(wire.new_state()), link.local)
        assert not link.recv_state(out, 0.1)
        assert link.rejected_sources == 1 and link.last_rejected_source == same_ip.getsockname()
        link.send_command(wire.new_command())
        ctrl.settimeout(1.0)
        assert len(ctrl.recvfrom(1024)[0]) == wire.COMMAND_SIZE
        same_ip.setblocking(False)
        with pytest.raises(BlockingIOError):
            same_ip.recv(1024)
    finally:
        link.close()
        ctrl.close()
        same_ip.close()


def test_simulator_binds_loopback_only_by_default():
    o = SimOptions()
    assert o.address.startswith("127.") and o.client[0].startswith("127.")
    for kw in ({"address": "0.0.0.0"}, {"address": "192.168.0.160"},
               {"client": ("192.168.0.22", 1337)}):
        with pytest.raises(ValueError, match="not a loopback address"):
            SimOptions(**kw)
