"""The simulator's robot-side faults (e-stop, collision, reboot), hand guiding, the four models,
the network faults of the control interface, and its command line."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import poll_until, sim_fixture
from sim_client import RawClient, drive, error_bits, realtime

from rci_driver import protocol as wire
from rci_driver.sim import SimControlError, SimProcess
from rci_driver.spec import MODELS, load_spec

C = wire.Command
B = wire.ErrorBit


sim = sim_fixture(loss_threshold=500)



def start(client, ctrl=0, motion=1):
    assert client.status(C.START_MOVE, controller_mode=ctrl, motion_mode=motion) == 0
    return client.wait_state(lambda s: s["robot_mode"] == wire.RobotMode.MOVE).copy()


def sensed(sim, wrench, atol: float = 1e-3) -> None:
    """Wait until the simulator's external wrench estimate (its lagged torque sensor, which the
    collision check and hand guiding act on) has reached `wrench`."""
    poll_until(lambda: np.allclose(sim.control.status()["external_wrench_estimate"], wrench,
                                   atol=atol), 2.0, f"the wrench estimate to reach {wrench}",
               detail=lambda: sim.control.status()["external_wrench_estimate"])


# -- e-stop, collision ------------------------------------------------------------------------


def test_estop_when_idle(client, sim):
    sim.control.estop("GSTOP")
    assert client.status(C.GET_SAFETY_STOP_STATE) == 2
    assert client.status(C.GET_MOTOR_STATE) == 0
    s = client.wait_state(lambda s: s["robot_mode"] == wire.RobotMode.USER_STOPPED)
    assert not s["errors"].any()  # no motion was running: no error bit
    assert client.status(C.SET_MOTOR_POWER, power=1) == 1
    assert client.status(C.START_MOVE, controller_mode=0, motion_mode=1) == 7
    assert client.status(C.AUTOMATIC_ERROR_RECOVERY) == 4
    with pytest.raises(SimControlError):
        sim.control.set_motor_power(True)
    sim.control.release_estop()
    assert client.status(C.GET_SAFETY_STOP_STATE) == 0
    assert client.status(C.SET_MOTOR_POWER, power=1) == 0


def test_estop_during_a_motion_stops_it_with_bit15(client, sim):
    q0 = client.q(start(client))
    sim.control.estop("ESTOP")
    states = drive(client, "joint", lambda t: q0, 100)
    assert B.COLLISION in error_bits(states[-1])
    assert states[-1]["robot_mode"] == wire.RobotMode.USER_STOPPED
    assert client.status(C.GET_SAFETY_STOP_STATE) == 1
    sim.control.release_estop()
    s = client.wait_state(lambda s: s["robot_mode"] == wire.RobotMode.REFLEX)
    assert client.status(C.GET_MOTOR_STATE) == 0
    assert client.status(C.AUTOMATIC_ERROR_RECOVERY) == 0
    s = client.wait_state(lambda s: s["robot_mode"] == wire.RobotMode.IDLE)
    assert not s["errors"].any()


def test_collision_by_external_force(client, sim):
    th = client.spec.collision_max * 0.5
    w = np.zeros(7)
    w[client.spec.wire_slots] = th
    assert client.status(C.SET_COLLISION_BEHAVIOR, thresholds=w) == 0
    sim.control.set_external_force([0, 0, -10, 0, 0, 0])  # below the thresholds
    sensed(sim, [0, 0, -10, 0, 0, 0])  # the collision check has seen the whole push
    assert not sim.control.status()["errors"]
    sim.control.set_external_force([0, 0, -150, 0, 0, 0])  # a hard knock
    s = client.wait_state(lambda s: s["errors"].any())
    assert error_bits(s) == [B.COLLISION]
    st = sim.control.status()
    assert not st["motor_on"] and st["robot_mode"] == "REFLEX"
    assert "collision threshold" in st["last_error"]["detail"]
    sim.control.clear_external_force()


def test_external_wrench_estimate_in_base_and_force_frame(client, sim):
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # force frame: base turned 90 deg about z
    frame = np.eye(4)
    frame[:3, :3] = R
    assert client.status(C.SET_FC_COOR, frame=frame.ravel(), type=0) == 0
    sim.control.set_external_force([5, 0, 0, 0, 0, 0.5])
    in_base, in_stiff = [5, 0, 0, 0, 0, 0.5], [0, -5, 0, 0, 0, 0.5]
    seen = []

    def settled():  # the lagged sensor and the torque filter have caught up with the push
        s = client.fresh_state().copy()
        seen[:] = [s]
        tau_m, tau_f = (client.packing.unpack(s[k]) for k in ("tau_m", "tau_m_filtered"))
        return (np.allclose(s["tau_ext_in_base"], in_base, atol=1e-3)
                and np.allclose(s["tau_ext_in_stiff"], in_stiff, atol=1e-3)
                and np.abs(tau_m - tau_f).max() < 0.1)

    poll_until(settled, 2.0, "the estimate of the push in the state",
               detail=lambda: (seen[0]["tau_ext_in_base"], seen[0]["tau_ext_in_stiff"]))
    s = seen[0]
    np.testing.assert_allclose(s["tau_ext_in_base"], in_base, atol=1e-3)
    np.testing.assert_allclose(s["tau_ext_in_stiff"], in_stiff, atol=1e-3)
    tau_m = client.packing.unpack(s["tau_m"])
    assert np.abs(tau_m - client.packing.unpack(s["tau_m_filtered"])).max() < 0.1
    sim.control.clear_external_force()


# -- hand guiding -----------------------------------------------------------------------------


@pytest.mark.parametrize("space,kind", [(1, 2), (1, 0), (1, 1), (0, 2)])
def test_hand_guiding_follows_the_push(client, sim, space, kind):
    s0 = client.fresh_state().copy()
    assert client.status(C.START_DRAG, space=space, type=kind) == 0
    s = client.wait_state(lambda s: s["robot_mode"] == wire.RobotMode.GUIDING)
    assert client.status(C.START_MOVE, controller_mode=0, motion_mode=1) == 3
    assert client.status(C.START_DRAG, space=space, type=kind) == 1
    # The push lasts 300 cycles of the simulator and the state is read 100 cycles after the
    # release (guiding pulls the locked directions back meanwhile): cycles, not wall time, so a
    # host that stalls the simulator shortens neither.
    start = sim.control.status()["cycle"]
    sim.control.set_external_force([0, 8, 0, 0, 0, 0.4])  # push along +y, twist about z
    poll_until(lambda: sim.control.status()["cycle"] >= start + 300, 5.0, "300 cycles of push")
    sim.control.clear_external_force()
    released = sim.control.status()["cycle"]
    poll_until(lambda: sim.control.status()["cycle"] >= released + 100, 5.0,
               "100 cycles after the release")
    s = client.fresh_state()
    assert client.status(C.STOP_DRAG) == 0
    T0, T1 = s0["toolTobase_pos_m"].reshape(4, 4), s["toolTobase_pos_m"].reshape(4, 4)
    dy = T1[1, 3] - T0[1, 3]
    turn = np.arccos(np.clip((np.trace(T0[:3, :3].T @ T1[:3, :3]) - 1) / 2, -1, 1))
    if kind in (0, 2):
        assert dy > 0.01  # it moved with the push
    else:
        assert abs(dy) < 2e-3  # rotation only: the TCP stays
    if space == 1 and kind == 0:
        assert turn < 2e-3  # translation only: the orientation stays
    elif space == 1:
        assert turn > 0.02
    assert not s["errors"].any()
    client.wait_state(lambda s: s["robot_mode"] == wire.RobotMode.IDLE)


# -- network faults ----------------------------------------------------------------------------


def _over_span(client, span: int) -> list[int]:
    """The ids received while the stream covers `span` cycles: counted by id, not by wall
    time, so a host that stalls the simulator changes nothing."""
    client.flush()
    ids: list[int] = []
    while not ids or max(ids) - min(ids) < span:
        try:
            ids.append(int(client.recv_state(0.2)["message_id"]))
        except TimeoutError:
            pass
    return ids


def test_state_packet_loss(client, sim):
    sim.control.set_packet_loss(0.3, seed=1, direction="state")
    ids = _over_span(client, 500)
    assert 0.5 < len(ids) / (max(ids) - min(ids) + 1) < 0.9  # 30 % of the states lost
    assert np.all(np.diff(ids) >= 1) and (np.diff(ids) > 1).any()
    sim.control.clear_faults()
    assert sim.control.status()["faults"]["state"]["dropped"] > 100


def test_loss_burst_and_pause(client, sim):
    before = int(client.fresh_state()["message_id"])
    sim.control.loss_burst(50)
    poll_until(lambda: sim.control.status()["faults"]["state"]["burst_remaining"] == 0, 2.0,
               "the 50 lost states to have gone by")
    client.udp.settimeout(0.5)
    first_after = int(client.recv_state()["message_id"])  # queued since `before`
    ids = [first_after] + [int(client.recv_state()["message_id"]) for _ in range(100)]
    gaps = np.diff([before] + ids)
    assert gaps.max() >= 51 and np.sum(gaps > 1) == 1
    sim.control.pause_stream(0.3)
    t0 = time.monotonic()
    client.flush()
    with pytest.raises(TimeoutError):
        client.recv_state(0.15)
    s = client.recv_state(1.0)
    assert time.monotonic() - t0 > 0.25
    assert client.status(C.GET_MOTOR_STATE) == 1  # TCP stayed up
    assert int(s["message_id"]) > 0


def test_delay_duplicate_reorder(client, sim):
    sim.control.set_delay(20, direction="state")
    late = []

    def delayed():  # what arrives now was sent ~20 ms ago
        client.flush()
        s = client.recv_state()
        late[:] = [sim.control.status()["message_id"] - int(s["message_id"])]
        return late[0] > 15

    poll_until(delayed, 2.0, "states arriving 20 ms late", detail=lambda: f"{late} ms late")
    assert late[0] > 15
    sim.control.clear_faults()
    sim.control.set_duplicate_rate(1.0, direction="state")
    ids = _over_span(client, 100)
    assert len(ids) > 150 and len(set(ids)) < len(ids)  # every state twice
    sim.control.clear_faults()
    sim.control.set_reorder_rate(0.5, direction="state")
    ids = _over_span(client, 200)
    assert (np.diff(ids) < 0).any()
    sim.control.clear_faults()


def test_command_loss_lowers_the_success_rate(client, sim):
    q0 = client.q(start(client))
    sim.control.set_packet_loss(0.5, seed=3, direction="command")
    states = drive(client, "joint", lambda t: q0, 1200)
    sim.control.clear_faults()
    assert not states[-1]["errors"].any()
    assert 0.3 < states[-1]["control_command_success_rate"] < 0.7
    assert sim.control.status()["counters"]["missed_cycles"] > 300


def test_control_interface_errors(sim):
    for op, args in (("no_such_op", {}), ("set_packet_loss", {"rate": 2}),
                     ("estop", {"kind": "NONE"}), ("set_di", {"signal": "DI9", "level": 1}),
                     ("set_external_force", {"wrench": [1, 2]}), ("status", {"bogus": 1})):
        with pytest.raises(SimControlError):
            sim.control.request(op, **args)
    with socket.create_connection((sim.address, sim.control_port), timeout=2) as s:
        s.sendall(b"not json\n")
        assert b'"ok":false' in s.recv(1000)
    assert sim.control.ping() == sim.pid


# -- reboot ------------------------------------------------------------------------------------


def test_reboot_drops_tcp_pauses_the_stream_and_comes_back_unpowered():
    with SimProcess("xMate7", extra_args=["--reboot-seconds", "1.0", "--motors-on"]) as sim:
        client = RawClient(sim)
        with realtime():
            try:
                assert client.status(C.GET_MOTOR_STATE) == 1
                assert client.status(C.SET_COLLISION_BEHAVIOR,
                                     thresholds=[10, 10, 10, 10, 10, 10, 0]) == 0
                assert client.status(C.REBOOT_ROBOT) == 0
                client.tcp.settimeout(2)
                assert client.tcp.recv(100) == b""  # dropped after the reply
                with pytest.raises(ConnectionRefusedError):
                    socket.create_connection((sim.address, sim.port), timeout=1).close()
                client.flush()
                with pytest.raises(TimeoutError):
                    client.recv_state(0.5)
                t0 = time.monotonic()
                s = client.recv_state(2.0)  # the stream resumes
                assert time.monotonic() - t0 < 1.0
                assert s["robot_mode"] == wire.RobotMode.IDLE and not s["errors"].any()
                client.connect()
                assert client.status(C.GET_MOTOR_STATE) == 0
                st = sim.control.status()
                assert st["settings"]["collision_thresholds"] == [75, 75, 45, 30, 30, 20]
            finally:
                client.close()


# -- the four models ---------------------------------------------------------------------------


@pytest.mark.host_timing  # its drive: a raw client in time (a stall, a step: a reflex)
@pytest.mark.parametrize("model", MODELS)
def test_each_model(model):
    spec = load_spec(model)
    with SimProcess(model, loss_threshold=500) as sim:
        sim.control.set_motor_power(True)
        client = RawClient(sim)
        with realtime():
            try:
                s = client.fresh_state()
                for name in wire.JOINT_FIELDS:
                    if spec.n == 6:
                        assert s[name][6] == 0.0, name  # the unused slot stays zero
                q = client.q(s)
                assert np.all(q > spec.q_min) and np.all(q < spec.q_max)
                dh = client.request(C.LOAD_ROBOT_MODEL).fields["dh_param"]
                np.testing.assert_array_equal(dh[7 + spec.wire_slots], spec.dh_d)
                if spec.n == 6:
                    assert s["psi_m"] == 0.0 and s["psi_c"] == 0.0  # no elbow angle
                q0 = q.copy()
                start(client)
                goal = q0 + 0.05
                states = drive(client, "joint",
                               lambda t: q0 + (goal - q0) * min(t / 0.3, 1.0) ** 2 * (3 - 2 * min(
                                   t / 0.3, 1.0)), 500)
                assert not states[-1]["errors"].any(), wire.error_names(states[-1]["errors"])
                assert np.abs(client.q(states[-1]) - goal).max() < 2e-3
                if spec.n == 6:
                    assert all(st[name][6] == 0.0 for st in states for name in wire.JOINT_FIELDS)
            finally:
                client.close()


# -- command line ------------------------------------------------------------------------------


def _run_cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rci_driver.sim", *args], capture_output=True,
                          text=True, timeout=30)


def test_cli_refuses_non_loopback_addresses():
    r = _run_cli("--address", "0.0.0.0")
    assert r.returncode == 2 and "not a loopback address" in r.stderr
    r = _run_cli("--address", "127.0.0.3", "--client", "10.1.2.3:1337")
    assert r.returncode == 2 and "client 10.1.2.3" in r.stderr


def test_cli_bad_initial_q():
    r = _run_cli("--model", "xMate3", "--initial-q", "0,0,0,0,0,9")
    assert r.returncode == 2 and "initial_q[5]" in r.stderr


def test_sim_process_reports_a_failed_start():
    with SimProcess() as first:
        clash = SimProcess(address=first.address, port=first.port, startup_timeout=5)
        with pytest.raises(RuntimeError, match="cannot bind"):
            clash.start()
        clash.stop()
