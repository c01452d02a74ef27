"""The simulated controller over real loopback sockets: stream, TCP commands, replies, settings.

The tables here restate the message sizes and a few state offsets of RCI independently of
rci_driver.protocol, and the bytes checked are the ones the simulator actually sent.
"""

from __future__ import annotations

import os
import select
import socket
import struct
import time

import numpy as np
import pytest
from helpers import poll_until, sim_fixture
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sim_client import RawClient

from rci_driver import protocol as wire

C = wire.Command
EYE = np.eye(4).ravel()

# the TCP messages: command id -> (request bytes, reply bytes), 10-byte header included
TCP_SIZES = {
    0: (12, 11), 1: (11, 11), 2: (10, 11), 3: (12, 11), 4: (10, 11), 5: (163, 11), 6: (122, 11),
    7: (66, 11), 8: (66, 11), 9: (58, 11), 10: (138, 11), 11: (114, 11), 12: (58, 11),
    13: (34, 11), 14: (18, 11), 15: (10, 11), 16: (10, 1291), 17: (139, 11), 18: (59, 11),
    19: (12, 11), 20: (11, 12), 21: (12, 11), 22: (10, 11), 23: (10, 11), 24: (10, 11),
}
# a few RobotState offsets, read with struct (not rci_driver.protocol)
STATE_SIZE = 1247
# one connection / socket serves all the examples of a fuzz test
FIXTURE_OK = [HealthCheck.function_scoped_fixture]


def _valid_fields(spec) -> dict:
    wide = np.zeros(7)
    def seven(values):
        w = wide.copy()
        w[spec.wire_slots] = values
        return w
    return {
        C.CONNECT: dict(udp_port=1337),
        C.SET_MOTOR_POWER: dict(power=1),
        C.GET_MOTOR_STATE: {},
        C.START_MOVE: dict(controller_mode=0, motion_mode=1),
        C.STOP_MOVE: {},
        C.SET_CARTESIAN_LIMIT: dict(size=[2.0, 2.0, 2.0], frame=EYE, activation=1),
        C.SET_JOINT_LIMIT: dict(upper=seven(spec.q_max - 0.1), lower=seven(spec.q_min + 0.1)),
        C.SET_COLLISION_BEHAVIOR: dict(thresholds=seven(spec.collision_max * 0.5)),
        C.SET_JOINT_IMPEDANCE: dict(stiffness=seven(spec.joint_impedance_max * 0.5)),
        C.SET_CARTESIAN_IMPEDANCE: dict(stiffness=[1000, 1000, 1000, 100, 100, 100]),
        C.SET_COOR: dict(tcp=EYE),
        C.SET_LOAD: dict(mass=1.0, center=[0, 0, 0.05], inertia=np.diag([1e-3] * 3).ravel()),
        C.SET_CART_IMP_DESIRED_TAU: dict(wrench=[0, 0, 5, 0, 0, 0]),
        C.SET_FILTERS: dict(joint_position=100.0, cartesian_position=100.0, torque=100.0),
        C.SET_TORQUE_FILTER_CUT_OFF_FREQUENCY: dict(frequency=50.0),
        C.AUTOMATIC_ERROR_RECOVERY: {},
        C.LOAD_ROBOT_MODEL: {},
        C.SET_FC_COOR: dict(frame=EYE, type=1),
        C.ENABLE_VIRTUAL_GUIDE: dict(enable=1, stiffness=np.zeros(6)),
        C.SET_DO: dict(signal=2, state=1),
        C.GET_DI_STATE: dict(signal=3),
        C.START_DRAG: dict(space=1, type=2),
        C.STOP_DRAG: {},
        C.GET_SAFETY_STOP_STATE: {},
        C.REBOOT_ROBOT: {},
    }


sim = sim_fixture()


@pytest.fixture
def client(sim):
    sim.control.reset(motors_on=True)
    c = RawClient(sim)
    yield c
    c.close()


def status(sim) -> dict:
    return sim.control.status()


def queued_bytes(sock: socket.socket) -> int:
    """How many bytes wait on `sock`, peeked (not consumed); 0 when nothing has arrived."""
    readable, _, _ = select.select([sock], [], [], 0)
    return len(sock.recv(4096, socket.MSG_PEEK)) if readable else 0


# -- the stream ------------------------------------------------------------------------------------


def test_stream_rate_and_ids(client):
    """One state per cycle, ids one apart, and never faster than 1 kHz. (How close to 1 kHz it
    keeps on a loaded host is bench_sim's to measure: a stalled host slows the stream.)"""
    client.flush()
    t0 = time.monotonic()
    ids = [int(client.recv_state()["message_id"]) for _ in range(1000)]
    elapsed = time.monotonic() - t0
    assert np.all(np.diff(ids) == 1), "message_id must increase by one per cycle"
    assert 0.95 <= elapsed < 10.0, elapsed


def test_the_cycles_work_after_the_send_runs_below_the_client_loops_priority(sim):
    """At SCHED_FIFO 80 the simulator drains and sends; its requests and physics (0.2-0.5 ms a
    cycle) run at 79, so that a client loop at 80 (the default) woken on its core preempts them
    instead of waiting. Seen from outside: the simulator's real-time priority, sampled from
    /proc while it runs pinned to one core and the sampler to another, takes both values."""
    realtime = status(sim)["realtime"]
    if not realtime.startswith("SCHED_FIFO"):
        pytest.skip(f"the simulator has no real-time priority here: {realtime}")
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        pytest.skip("one core: a sampler cannot run beside the simulator")
    assert realtime == "SCHED_FIFO 80, physics at 79"
    sim_cores = os.sched_getaffinity(sim.pid)
    mine = os.sched_getaffinity(0)
    seen: set[int] = set()
    try:
        os.sched_setaffinity(sim.pid, {cores[0]})
        os.sched_setaffinity(0, {cores[1]})
        stop = time.monotonic() + 5.0
        while seen != {79, 80} and time.monotonic() < stop:
            with open(f"/proc/{sim.pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            seen.add(int(fields[37]))  # field 40 of proc(5): rt_priority
    finally:
        os.sched_setaffinity(0, mine)
        os.sched_setaffinity(sim.pid, sim_cores)
    assert seen == {79, 80}


def test_state_bytes_at_the_spec_offsets(client, sim):
    client.udp.settimeout(1.0)
    data, addr = client.udp.recvfrom(4096)
    assert len(data) == STATE_SIZE
    assert addr == (sim.address, sim.port)
    mid = struct.unpack_from(">Q", data, 0)[0]
    q = struct.unpack_from("<7d", data, 8)
    pose = struct.unpack_from("<16d", data, 288)
    errors = data[1216:1236]
    rate = struct.unpack_from("<d", data, 1236)[0]
    mg, cm, rm = data[1244], data[1245], data[1246]
    st_ = status(sim)
    assert 0 < st_["message_id"] - mid < 1000
    np.testing.assert_allclose(q, st_["q"], atol=1e-9)  # idle: the arm holds still
    np.testing.assert_allclose(pose, st_["tcp_pose"], atol=1e-9)
    assert pose[12:] == (0.0, 0.0, 0.0, 1.0)
    assert set(errors) == {0} and rate == 1.0
    assert (mg, cm, rm) == (0, 5, 1)  # idle, "other" controller, robot idle


def test_states_come_from_the_controller_address_only(client, sim):
    for _ in range(5):
        client.recv_state()  # asserts the source address inside


# -- every TCP command: reply size, echo, status --------------------------------------------------


@pytest.mark.parametrize("command", [c for c in C if c != C.REBOOT_ROBOT], ids=lambda c: c.name)
def test_every_command_replies_exactly(client, sim, command):
    fields = _valid_fields(client.spec)[command]
    req = wire.encode_request(command, 4242, **fields)
    assert len(req) == TCP_SIZES[command][0]
    client.tcp.sendall(req)
    size = TCP_SIZES[command][1]
    poll_until(lambda: queued_bytes(client.tcp) >= size, 2.0, f"the {size}-byte reply",
               detail=lambda: f"{queued_bytes(client.tcp)} bytes queued")
    reply = client.tcp.recv(4096)  # one write of exactly the reply size, nothing more
    assert len(reply) == TCP_SIZES[command][1]
    length, cid, cmd = struct.unpack_from(">HII", reply)
    assert (length, cid, cmd) == (TCP_SIZES[command][1], 4242, int(command))
    expected = {C.GET_MOTOR_STATE: 1, C.GET_SAFETY_STOP_STATE: 0}.get(command, 0)
    assert reply[10] == expected, wire.status_text(command, reply[10])


def test_replies_split_requests_and_back_to_back(client):
    # a request split over two writes, and two requests in one write
    a = wire.encode_request(C.GET_MOTOR_STATE, 7)
    client.tcp.sendall(a[:3])
    time.sleep(0.005)  # the scenario: the rest of the request comes in a later TCP segment
    client.tcp.sendall(a[3:] + wire.encode_request(C.GET_SAFETY_STOP_STATE, 8))
    got = b""
    deadline = time.monotonic() + 2
    while len(got) < 22 and time.monotonic() < deadline:
        got += client.tcp.recv(100)
    frames = wire.FrameReader().feed(got)
    assert [wire.decode_reply(f).command_id for f in frames] == [7, 8]


def test_load_robot_model_gives_the_d_values(client):
    f = client.request(C.LOAD_ROBOT_MODEL).fields
    assert f["status"] == 0
    dh = f["dh_param"]
    np.testing.assert_array_equal(dh[7:14], client.spec.dh_d)
    assert not dh[:7].any() and not dh[14:].any()
    assert not f["rob_dim"].any() and not f["dynamic_with_friction"].any()


def test_motor_power(client, sim):
    assert client.status(C.SET_MOTOR_POWER, power=0) == 0
    assert client.status(C.GET_MOTOR_STATE) == 0
    assert not status(sim)["motor_on"]
    assert client.status(C.START_MOVE, controller_mode=0, motion_mode=1) == 3
    assert client.status(C.START_DRAG, space=1, type=2) == 1
    assert client.status(C.SET_MOTOR_POWER, power=2) == 2
    assert client.status(C.SET_MOTOR_POWER, power=1) == 0
    assert client.status(C.GET_MOTOR_STATE) == 1


MODES = [((0, 1), (1, 0)), ((1, 2), (3, 1)), ((2, 1), (1, 2)), ((3, 2), (3, 3)), ((4, 0), (0, 4))]


@pytest.mark.parametrize("start,shown", MODES, ids=lambda m: str(m))
def test_start_move_modes_show_in_the_state(client, start, shown):
    assert client.status(C.START_MOVE, controller_mode=start[0], motion_mode=start[1]) == 0
    s = client.wait_state(lambda s: s["robot_mode"] == wire.RobotMode.MOVE)
    assert (s["motion_generator_mode"], s["controller_mode"]) == shown
    assert client.status(C.START_MOVE, controller_mode=start[0], motion_mode=start[1]) == 3
    assert client.status(C.SET_COOR, tcp=EYE) == 1  # not during a motion
    assert client.status(C.SET_COLLISION_BEHAVIOR,
                         thresholds=np.r_[client.spec.collision_max]) == 0  # allowed
    assert client.status(C.STOP_MOVE) == 0
    s = client.wait_state(lambda s: s["robot_mode"] == wire.RobotMode.IDLE)
    assert (s["motion_generator_mode"], s["controller_mode"]) == (0, 5)
    assert client.status(C.STOP_MOVE) == 0  # idempotent


@pytest.mark.parametrize("ctrl,motion", [(5, 0), (0, 2), (1, 1), (4, 1), (2, 0), (9, 1), (0, 7)])
def test_start_move_invalid_combination(client, ctrl, motion):
    assert client.status(C.START_MOVE, controller_mode=ctrl, motion_mode=motion) == 5


# -- setters: validation and effect ---------------------------------------------------------------


def _seven(spec, values) -> np.ndarray:
    w = np.zeros(7)
    w[spec.wire_slots] = values
    return w


def test_setters_take_effect(client, sim):
    spec = client.spec
    thr = spec.collision_max * 0.5
    assert client.status(C.SET_COLLISION_BEHAVIOR, thresholds=_seven(spec, thr)) == 0
    k = spec.joint_impedance_max * 0.25
    assert client.status(C.SET_JOINT_IMPEDANCE, stiffness=_seven(spec, k)) == 0
    kx = [500, 600, 700, 50, 60, 70]
    assert client.status(C.SET_CARTESIAN_IMPEDANCE, stiffness=kx) == 0
    w = [1, 2, 3, 0.1, 0.2, 0.3]
    assert client.status(C.SET_CART_IMP_DESIRED_TAU, wrench=w) == 0
    assert client.status(C.SET_FILTERS, joint_position=10, cartesian_position=20,
                         torque=30) == 0
    assert client.status(C.SET_TORQUE_FILTER_CUT_OFF_FREQUENCY, frequency=40) == 0
    up, lo = spec.q_max - 0.2, spec.q_min + 0.3
    assert client.status(C.SET_JOINT_LIMIT, upper=_seven(spec, up), lower=_seven(spec, lo)) == 0
    frame = np.eye(4)
    frame[:3, 3] = [0.5, 0.0, 0.5]
    assert client.status(C.SET_CARTESIAN_LIMIT, size=[1, 2, 3], frame=frame.ravel(),
                         activation=1) == 0
    assert client.status(C.SET_FC_COOR, frame=EYE, type=1) == 0
    assert client.status(C.ENABLE_VIRTUAL_GUIDE, enable=1, stiffness=np.zeros(6)) == 0
    got = status(sim)["settings"]
    np.testing.assert_allclose(got["collision_thresholds"], thr)
    np.testing.assert_allclose(got["joint_impedance"], k)
    np.testing.assert_allclose(got["cartesian_impedance"], kx)
    np.testing.assert_allclose(got["desired_wrench"], w)
    assert got["filters_hz"] == {"joint_position": 10.0, "cartesian_position": 20.0,
                                 "torque": 30.0, "torque_sensor": 40.0}
    np.testing.assert_allclose(got["joint_limits"]["upper"], up)
    np.testing.assert_allclose(got["joint_limits"]["lower"], lo)
    assert got["cartesian_limit"]["active"]
    np.testing.assert_allclose(got["cartesian_limit"]["size"], [1, 2, 3])
    np.testing.assert_allclose(got["cartesian_limit"]["center"], [0.5, 0, 0.5])
    assert got["fc_type"] == "TOOL" and got["virtual_guide"]


def test_set_coor_moves_the_measured_tcp(client):
    before = client.fresh_state()["toolTobase_pos_m"].reshape(4, 4).copy()
    tcp = np.eye(4)
    tcp[2, 3] = 0.1
    assert client.status(C.SET_COOR, tcp=tcp.ravel()) == 0
    after = client.fresh_state()["toolTobase_pos_m"].reshape(4, 4)
    np.testing.assert_allclose(after, before @ tcp, atol=1e-9)


def test_set_load_raises_the_measured_gravity_torque(client):
    before = client.packing.unpack(client.fresh_state()["tau_m"]).copy()
    assert client.status(C.SET_LOAD, mass=3.0, center=[0, 0, 0.05],
                         inertia=np.diag([1e-3] * 3).ravel()) == 0

    seen = []

    def loaded():  # 3 kg on a ~0.9 m lever: J2 carries more
        seen[:] = [client.packing.unpack(client.fresh_state()["tau_m"]).copy()]
        return abs(seen[0][1]) > abs(before[1]) + 3.0

    poll_until(loaded, 2.0, "J2's measured torque to carry the load",
               detail=lambda: f"J2 {seen[0][1]:.3f} Nm, {before[1]:.3f} Nm before")
    assert abs(seen[0][1]) > abs(before[1]) + 3.0


def test_di_and_do(client, sim):
    sim.control.set_di("DI0_3", 1)
    assert client.request(C.GET_DI_STATE, signal=3).fields == {"status": 0, "level": 1}
    assert client.request(C.GET_DI_STATE, signal=2).fields == {"status": 0, "level": 0}
    assert client.request(C.GET_DI_STATE, signal=6).fields["status"] == 1
    assert client.status(C.SET_DO, signal=4, state=1) == 0
    assert sim.control.get_do() == {"DO0_0": 0, "DO0_1": 0, "DO0_2": 0, "DO0_3": 0,
                                    "DO1_0": 1, "DO1_1": 0}


NAN = float("nan")


def _invalid(spec):
    s7 = lambda v: _seven(spec, v)  # noqa: E731
    bad_rot = np.eye(4)
    bad_rot[0, 0] = 1.1
    bad_bottom = np.eye(4)
    bad_bottom[3, 0] = 0.5
    return [
        (C.SET_CARTESIAN_LIMIT, dict(size=[-1, 1, 1], frame=EYE, activation=1), 2),
        (C.SET_CARTESIAN_LIMIT, dict(size=[1, 1, 1], frame=bad_rot.ravel(), activation=1), 2),
        (C.SET_CARTESIAN_LIMIT, dict(size=[1, 1, 1], frame=EYE, activation=2), 2),
        (C.SET_JOINT_LIMIT, dict(upper=s7(spec.q_max + 0.1), lower=s7(spec.q_min)), 2),
        (C.SET_JOINT_LIMIT, dict(upper=s7(np.zeros(spec.n)), lower=s7(np.zeros(spec.n))), 2),
        (C.SET_COLLISION_BEHAVIOR, dict(thresholds=s7(spec.collision_max + 1)), 2),
        (C.SET_COLLISION_BEHAVIOR, dict(thresholds=s7(-np.ones(spec.n))), 2),
        (C.SET_JOINT_IMPEDANCE, dict(stiffness=s7(spec.joint_impedance_max * 1.01)), 2),
        (C.SET_CARTESIAN_IMPEDANCE, dict(stiffness=[3001, 0, 0, 0, 0, 0]), 2),
        (C.SET_CARTESIAN_IMPEDANCE, dict(stiffness=[NAN, 0, 0, 0, 0, 0]), 2),
        (C.SET_COOR, dict(tcp=bad_bottom.ravel()), 2),
        (C.SET_LOAD, dict(mass=spec.payload_max + 0.5, center=[0, 0, 0], inertia=np.zeros(9)), 2),
        (C.SET_LOAD, dict(mass=1, center=[0, 0, 0], inertia=[1, 0.5, 0, 0, 1, 0, 0, 0, 1]), 2),
        (C.SET_CART_IMP_DESIRED_TAU, dict(wrench=[61, 0, 0, 0, 0, 0]), 2),
        (C.SET_CART_IMP_DESIRED_TAU, dict(wrench=[0, 0, 0, 0, 0, -30.5]), 2),
        (C.SET_FILTERS, dict(joint_position=1001, cartesian_position=10, torque=10), 2),
        (C.SET_FILTERS, dict(joint_position=10, cartesian_position=-1, torque=10), 2),
        (C.SET_TORQUE_FILTER_CUT_OFF_FREQUENCY, dict(frequency=float("inf")), 2),
        (C.SET_FC_COOR, dict(frame=EYE, type=3), 2),
        (C.SET_DO, dict(signal=6, state=1), 2),
        (C.SET_DO, dict(signal=0, state=2), 2),
        (C.START_DRAG, dict(space=2, type=2), 2),
        (C.START_DRAG, dict(space=0, type=0), 2),  # joint-space guiding is free only
        (C.ENABLE_VIRTUAL_GUIDE, dict(enable=3, stiffness=np.zeros(6)), 1),
    ]


def test_invalid_arguments_are_refused_and_change_nothing(client, sim):
    before = status(sim)["settings"]
    for command, fields, expected in _invalid(client.spec):
        got = client.status(command, **fields)
        assert got == expected, (command.name, fields, got)
        assert status(sim)["last_rejection"]["command"] == command.name
    assert status(sim)["settings"] == before


# -- TCP robustness -------------------------------------------------------------------------------


def test_unknown_command_closes_that_connection_only(client, sim):
    before = status(sim)["counters"]["malformed_tcp"]
    client.tcp.sendall(struct.pack(">HII", 10, 1, 99))
    client.tcp.settimeout(2)
    assert client.tcp.recv(100) == b""  # closed
    client.connect()
    assert client.status(C.GET_MOTOR_STATE) == 1
    assert status(sim)["counters"]["malformed_tcp"] == before + 1
    for bad in (struct.pack(">HII", 5, 1, 2), struct.pack(">HII", 11, 1, 2) + b"\0"):
        client.tcp.sendall(bad)  # len too short / wrong for the command
        assert client.tcp.recv(100) == b""
        client.connect()
    assert status(sim)["counters"]["malformed_tcp"] == before + 3
    assert client.status(C.GET_MOTOR_STATE) == 1


def test_a_new_connection_replaces_the_old(client, sim):
    other = socket.create_connection((sim.address, sim.port), timeout=2)
    try:
        other.sendall(wire.encode_request(C.GET_MOTOR_STATE, 1))
        assert len(other.recv(100)) == 11
        client.tcp.settimeout(2)
        assert client.tcp.recv(100) == b""  # the first client was dropped
    finally:
        other.close()


def test_drop_tcp_keeps_the_stream(client, sim):
    assert sim.control.drop_tcp() is True
    client.tcp.settimeout(2)
    assert client.tcp.recv(100) == b""
    a = int(client.fresh_state()["message_id"])
    b = int(client.recv_state()["message_id"])
    assert b == a + 1


def test_state_datagrams_decode_and_reencode_identically(client):
    for _ in range(20):
        client.udp.settimeout(1.0)
        data = client.udp.recv(4096)
        assert wire.encode(wire.decode_state(data)) == data


@settings(max_examples=200, deadline=None, suppress_health_check=FIXTURE_OK)
@given(payload=st.one_of(st.binary(min_size=290, max_size=290), st.binary(max_size=600)))
def test_fuzzed_datagrams_never_disturb_the_stream(client, sim, payload):
    client.udp.sendto(payload, (sim.address, sim.port))
    client.recv_state(0.5)  # still streaming


def test_after_fuzzing_datagrams_the_stream_runs(client, sim):
    for payload in (b"", b"\xff" * 290, b"\0" * 289):
        client.udp.sendto(payload, (sim.address, sim.port))
    c = {}

    def counted():  # each of the 3 datagrams is either malformed or a command while idle
        c.update(status(sim)["counters"])
        return c["malformed_udp"] + c["idle_commands"] >= 3

    poll_until(counted, 2.0, "the 3 datagrams to be counted", detail=lambda: c)
    assert c["malformed_udp"] + c["idle_commands"] == c["commands_received"] == 3
    a = int(client.fresh_state()["message_id"])
    assert int(client.recv_state()["message_id"]) == a + 1


_SETTER_STATUS = {0, 1, 2}
_ALLOWED = {c: _SETTER_STATUS for c in C}
_ALLOWED.update({C.GET_MOTOR_STATE: {0, 1}, C.START_MOVE: set(range(10)), C.CONNECT: {0, 1},
                 C.STOP_MOVE: set(range(5)), C.AUTOMATIC_ERROR_RECOVERY: set(range(6)),
                 C.ENABLE_VIRTUAL_GUIDE: {0, 1}, C.GET_SAFETY_STOP_STATE: {0, 1, 2},
                 C.LOAD_ROBOT_MODEL: {0, 1}, C.GET_DI_STATE: {0, 1}})
_FUZZED = [c for c in C if c != C.REBOOT_ROBOT]
anything = st.floats(allow_nan=True, allow_infinity=True, width=64)


@st.composite
def requests(draw):
    command = draw(st.sampled_from(_FUZZED))
    fields = {}
    for f in wire.COMMANDS[command].request.fields:
        if f.code == "d":
            vals = draw(st.lists(st.one_of(anything, st.floats(-10, 10)), min_size=f.count,
                                 max_size=f.count))
            fields[f.name] = vals[0] if f.count == 1 else vals
        else:
            top = 65535 if f.code == "H" else 255
            fields[f.name] = draw(st.one_of(st.integers(0, 3), st.integers(0, top)))
    return command, fields


@settings(max_examples=150, deadline=None, suppress_health_check=FIXTURE_OK)
@given(req=requests(), cid=st.integers(0, 2**32 - 1))
def test_fuzzed_requests_always_get_their_exact_reply(client, req, cid):
    command, fields = req
    client.tcp.sendall(wire.encode_request(command, cid, **fields))
    raw = client.read_frame()
    assert len(raw) == TCP_SIZES[command][1]
    frame = wire.decode_reply(raw)
    assert (frame.command_id, frame.command) == (cid, command)
    assert frame.fields["status"] in _ALLOWED[command]
