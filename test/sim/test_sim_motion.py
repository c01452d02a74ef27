"""Motions on the simulated controller: following, which commands run, limits and their bits.

The test process answers states itself (sim_client.drive); trajectories are functions of
the state's message_id, so an answer that comes late does not change what is checked.
"""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest
from helpers import poll_until, sim_fixture
from sim_client import RawClient, drive, error_bits, realtime

from rci_driver import protocol as wire
from rci_driver.sim import SimProcess
from rci_driver.sim.robot import MISS_CAUSES

C = wire.Command
B = wire.ErrorBit


def joint1(q0, x: float) -> np.ndarray:
    return q0 + np.r_[x, np.zeros(len(q0) - 1)]


# The test process is not real-time: a generous loss threshold (bit 19 has its own tests)
# and start tolerance (a first answer that comes a few ms late starts a ramp a little in).
sim = sim_fixture(loss_threshold=500, extra_args=["--start-tolerance", "0.2"])



def start(client, ctrl: int, motion: int) -> np.ndarray:
    assert client.status(C.START_MOVE, controller_mode=ctrl, motion_mode=motion) == 0
    return client.wait_state(lambda s: s["robot_mode"] == wire.RobotMode.MOVE).copy()


def bits_after(states) -> list[int]:
    return error_bits(states[-1])


def status_once(sim, ready, what: str, timeout: float = 2.0) -> dict:
    """The simulator's status once ready(status) holds: as long as the simulator takes to count
    the datagrams sent, no longer; a time-out fails naming `what` and the last counters."""
    last: list[dict] = [{}]

    def check():
        last[0] = sim.control.status()
        return last[0] if ready(last[0]) else None

    return poll_until(check, timeout, what, detail=lambda: last[0].get("counters"))


def grew(before: dict, **by: int):
    """ready(status): each named counter has grown by at least the given amount since `before`."""
    return lambda st: all(st["counters"][k] - before[k] >= n for k, n in by.items())


def grew_together(before: dict, n: int, *keys: str):
    """ready(status): the named counters together have grown by at least n since `before` (each
    of n datagrams has ended up in one of them)."""
    return lambda st: sum(st["counters"][k] - before[k] for k in keys) >= n


ZERO = dict.fromkeys(("stale_at_start", "future_commands", "resends_executed", "superseded"), 0)



# -- following --------------------------------------------------------------------------------


def test_joint_position_is_followed_with_lag_then_converges(client, sim):
    s0 = start(client, 0, 1)
    q0 = client.q(s0)
    goal = q0.copy()
    goal[1] += 0.2
    T = 0.5

    def f(t):
        x = min(t / T, 1.0)
        return q0 + (goal - q0) * (1 - math.cos(math.pi * x)) / 2

    states = drive(client, "joint", f, 1100)
    assert not bits_after(states), wire.error_names(states[-1]["errors"])
    q = np.array([client.q(s) for s in states])
    q_c = np.array([client.packing.unpack(s["q_c"]) for s in states])
    mid = len(states) // 4
    assert 1e-5 < q_c[mid, 1] - q[mid, 1] < 0.02  # the measured joint lags the command
    assert np.abs(q[-1] - goal).max() < 1e-3
    assert np.abs(q_c[-1] - goal).max() < 1e-12
    st = sim.control.status()
    assert st["counters"]["commands_executed"] > len(states) // 2
    assert states[-1]["control_command_success_rate"] > 0.5
    assert client.status(C.STOP_MOVE) == 0
    held = client.q(client.wait_state(lambda s: s["robot_mode"] == wire.RobotMode.IDLE))
    time.sleep(0.2)  # the scenario: a while after StopMove, with no commands
    assert np.abs(client.q(client.fresh_state()) - held).max() < 1e-3  # holds after StopMove


def test_each_state_reports_the_kinematics_of_its_own_joints(client):
    """The measured pose and elbow angle are the model's of the state's q, the commanded pose
    and elbow angle those of its q_c, to the bit, in every state of a move: the simulator
    takes them from its physics' kinematics pass and recomputes the commanded ones only when
    q_c changes, and none may be a cycle old."""
    from rci_driver.kinematics import RobotModel
    from rci_driver.spec import load_spec

    model = RobotModel(load_spec("xMatePro7"))
    s0 = start(client, 0, 1)
    q0 = client.q(s0)
    step = np.array([0.1, -0.05, 0.08, 0.1, 0.05, -0.05, 0.1])
    states = drive(client, "joint",
                   lambda t: q0 + step * (1 - math.cos(min(t, 0.3) * math.pi / 0.3)) / 2, 400)
    assert not bits_after(states), wire.error_names(states[-1]["errors"])
    moved = 0
    for s in states:
        q, q_c = client.q(s), client.packing.unpack(s["q_c"])
        moved += not np.array_equal(q, q0)
        assert float(s["psi_m"]) == model.elbow_angle(q), int(s["message_id"])
        assert np.array_equal(s["toolTobase_pos_m"].reshape(4, 4), model.fk(q))
        assert float(s["psi_c"]) == model.elbow_angle(q_c)
        assert np.array_equal(s["toolTobase_pos_c"].reshape(4, 4), model.fk(q_c))
    assert moved > 300


def test_cartesian_position_follows_the_pose(client):
    s0 = start(client, 1, 2)
    T0 = s0["toolTobase_pos_m"].reshape(4, 4).copy()

    def f(t):
        T = T0.copy()
        T[2, 3] += 0.05 * (1 - math.cos(math.pi * min(t / 0.5, 1.0))) / 2
        return T

    states = drive(client, "cartesian", f, 900)
    assert not bits_after(states), wire.error_names(states[-1]["errors"])
    T = states[-1]["toolTobase_pos_m"].reshape(4, 4)
    assert abs(T[2, 3] - (T0[2, 3] + 0.05)) < 1e-3
    np.testing.assert_allclose(T[:3, :3], T0[:3, :3], atol=1e-3)
    Tc = states[-1]["toolTobase_pos_c"].reshape(4, 4)
    np.testing.assert_allclose(Tc, f(1.0), atol=1e-12)


def test_torque_mode_zero_torque_floats_under_gravity_compensation(client):
    s0 = start(client, 4, 0)
    q0 = client.q(s0)
    states = drive(client, "torque", lambda t: np.zeros(7), 300)
    assert not bits_after(states)
    assert np.abs(client.q(states[-1]) - q0).max() < 1e-6


def test_joint_impedance_yields_to_a_push(client, sim):
    k = np.array([300.0] * 4 + [100.0] * 3)
    assert client.status(C.SET_JOINT_IMPEDANCE, stiffness=k) == 0
    s0 = start(client, 2, 1)
    q0 = client.q(s0)
    sim.control.set_external_force([0, 0, -10, 0, 0, 0])  # 10 N down at the TCP
    states = drive(client, "joint", lambda t: q0, 600)
    sim.control.clear_external_force()
    assert not bits_after(states), wire.error_names(states[-1]["errors"])
    dz = states[-1]["toolTobase_pos_m"][11] - s0["toolTobase_pos_m"][11]
    assert -0.2 < dz < -0.005  # soft: the TCP sinks
    ext = states[-1]["tau_ext_in_base"]
    np.testing.assert_allclose(ext, [0, 0, -10, 0, 0, 0], atol=0.2)


def test_cartesian_impedance_pushes_with_the_desired_wrench(client):
    assert client.status(C.SET_CARTESIAN_IMPEDANCE, stiffness=[500] * 3 + [50] * 3) == 0
    assert client.status(C.SET_CART_IMP_DESIRED_TAU, wrench=[0, 0, 10, 0, 0, 0]) == 0
    s0 = start(client, 3, 2)
    T0 = s0["toolTobase_pos_m"].reshape(4, 4).copy()
    states = drive(client, "cartesian", lambda t: T0, 800)
    assert not bits_after(states), wire.error_names(states[-1]["errors"])
    dz = states[-1]["toolTobase_pos_m"][11] - T0[2, 3]
    assert dz == pytest.approx(10 / 500, abs=4e-3)  # free space: F = K dz


# -- which commands run -------------------------------------------------------------------------


def test_first_per_id_stale_duplicate_and_future_ids_are_ignored():
    """The earlier rule (--command-policy first-per-id): only answers to the newest state or the
    one before it run, each id once."""
    with SimProcess("xMatePro7", loss_threshold=500, command_policy="first-per-id",
                    extra_args=["--start-tolerance", "0.2"]) as sim:
        sim.control.reset(motors_on=True)
        client = RawClient(sim)
        try:
            with realtime():
                _first_per_id_checks(client, sim)
        finally:
            client.close()


def _first_per_id_checks(client, sim):
    client.wait_state(lambda s: s["message_id"] > 100)  # room for the old ids below
    s0 = start(client, 0, 1)
    q0 = client.q(s0)
    far = q0 + 0.3
    client.flush()
    s = client.recv_state()
    newest = int(s["message_id"])
    before = sim.control.status()["counters"]
    for mid in (newest - 50, newest - 5, newest - 3, newest + 100_000):
        client.send_command(client.joint_command(mid, far))  # would be a jump: must not run
    st = status_once(sim, grew(before, stale_commands=3, future_commands=1), "4 refused commands")
    c = st["counters"]
    assert c["stale_commands"] - before["stale_commands"] >= 3
    assert c["future_commands"] - before["future_commands"] == 1
    assert c["commands_executed"] == before["commands_executed"]
    assert not st["errors"]
    # a valid answer runs once; its copy is a duplicate; a copy 50 ms later is stale
    for _ in range(10):  # the test process may be too slow for the first try on a busy machine
        c = sim.control.status()["counters"]
        s = client.fresh_state()
        cmd = client.joint_command(int(s["message_id"]), q0)
        client.send_command(cmd)
        client.send_command(cmd)
        c2 = status_once(sim, grew_together(c, 2, "commands_executed", "duplicate_commands",
                                            "stale_commands"),
                         "both copies run, refused or stale")["counters"]
        if c2["commands_executed"] > c["commands_executed"]:
            break
    assert c2["commands_executed"] - c["commands_executed"] == 1
    assert c2["duplicate_commands"] - c["duplicate_commands"] == 1
    # a copy once two newer states went out (no longer the newest or the one before) is stale
    status_once(sim, lambda st: st["last_sent_id"] >= int(cmd["message_id"]) + 2,
                "two newer states")
    client.send_command(cmd)
    c3 = status_once(sim, grew(c2, stale_commands=1), "the late copy refused")["counters"]
    assert c3["stale_commands"] - c2["stale_commands"] == 1
    assert c3["commands_executed"] == c2["commands_executed"]


def test_arrival_newest_command_of_the_cycle_runs_whatever_its_id(client, sim):
    """A command's time is its arrival: at the start, answers to old states are skipped (stale
    at start) and future ids ignored; once running, a resend with the same id and the next
    sample runs (a resend executed), and of two commands in one cycle the newer runs
    (superseded)."""
    assert sim.control.status()["command_policy"] == "arrival"
    client.wait_state(lambda s: s["message_id"] > 100)  # room for the old ids below
    s0 = start(client, 0, 1)
    q0 = client.q(s0)
    client.flush()
    newest = int(client.recv_state()["message_id"])
    for mid in (newest - 50, newest - 5, newest - 3, newest + 100_000):
        client.send_command(client.joint_command(mid, q0 + 0.3))  # would be a jump: must not run
    st = status_once(sim, grew(ZERO, stale_at_start=3, future_commands=1), "4 refused commands")
    c = st["counters"]
    assert c["stale_at_start"] == 3 and c["future_commands"] == 1
    assert c["commands_executed"] == 0 and not st["errors"]
    # one fresh answer runs (the start), then a resend of its id carrying the next sample runs too
    step = 1e-5
    for _ in range(10):  # the test process may be too slow for the first try on a busy machine
        c = sim.control.status()["counters"]
        s = client.fresh_state()
        mid = int(s["message_id"])
        client.send_command(client.joint_command(mid, q0))
        st = status_once(sim, grew_together(c, 1, "commands_executed", "stale_at_start"),
                         "the first answer run or refused as stale")
        if st["counters"]["commands_executed"] == 1:
            break
    for k in range(1, 4):  # resends: same id, the next samples, about 1 ms apart
        client.send_command(client.joint_command(mid, joint1(q0, k * step)))
        time.sleep(0.001)  # the scenario: a client's pace, one sample a millisecond
    st = status_once(sim, grew_together(ZERO, 3, "resends_executed", "superseded"),
                     "the 3 resends run or superseded")
    c = st["counters"]
    assert not st["errors"], st["last_error"]
    assert c["resends_executed"] >= 1  # each cycle the newest arrival runs, whatever its id
    assert c["resends_executed"] + c["superseded"] == 3
    assert c["commands_executed"] == 1 + c["resends_executed"]
    assert st["command_timing"]["resends_executed"] == c["resends_executed"]
    # two answers in the same cycle: the newer runs, the older is superseded
    before = c
    s = client.fresh_state()
    mid = int(s["message_id"])
    client.send_command(client.joint_command(mid, joint1(q0, 4 * step)))
    client.send_command(client.joint_command(mid, joint1(q0, 5 * step)))
    st = status_once(sim, grew_together(before, 2, "commands_executed", "superseded"),
                     "both answers run or superseded")
    c = st["counters"]
    assert not st["errors"], st["last_error"]
    assert c["commands_executed"] - before["commands_executed"] >= 1
    assert c["superseded"] > before["superseded"] or (
        c["commands_executed"] - before["commands_executed"] == 2)
    ran = client.packing.unpack(client.fresh_state()["q_c"])  # what the controller last ran
    assert ran[0] == pytest.approx(q0[0] + 5 * step, abs=1e-9)
    # an answer older than one that ran is a reordered datagram: never run
    client.send_command(client.joint_command(mid - 2, q0 + 0.3))
    c2 = status_once(sim, grew(c, stale_commands=1), "the reordered answer refused")["counters"]
    assert c2["stale_commands"] == c["stale_commands"] + 1
    assert c2["commands_executed"] == c["commands_executed"]


def test_commands_outside_a_motion_are_not_executed(client, sim):
    s = client.fresh_state()
    client.send_command(client.joint_command(int(s["message_id"]), client.q(s) + 0.1))
    c = status_once(sim, lambda st: st["counters"]["commands_received"] >= 1,
                    "the command counted")["counters"]
    assert c["idle_commands"] == 1 and c["commands_executed"] == 0


def test_malformed_datagrams_are_counted(client, sim):
    s = client.fresh_state()
    good = client.joint_command(int(s["message_id"]), client.q(s))
    raw = bytearray(wire.encode(good))
    raw[192] = 7  # psi_valid must be 0/1
    for data in (b"", b"x" * 10, bytes(raw), wire.encode(good) + b"\0", b"\0" * 1247):
        client.udp.sendto(data, (sim.address, sim.port))
    c = status_once(sim, lambda st: st["counters"]["malformed_udp"] >= 5,
                    "5 malformed datagrams counted")["counters"]
    assert c["malformed_udp"] == 5
    a = int(client.fresh_state()["message_id"])
    assert int(client.recv_state()["message_id"]) == a + 1


# -- limits: each violation sets its bit and stops the motion -----------------------------------


def _violation(client, sim, kind, f, bit, ctrl_motion, cycles=400):
    start(client, *ctrl_motion)
    states = drive(client, kind, f, cycles)
    bits = bits_after(states)
    assert bit in bits, (wire.ERROR_NAMES[bit], wire.error_names(states[-1]["errors"]),
                         sim.control.status()["last_error"])
    s = states[-1]
    assert s["robot_mode"] == wire.RobotMode.REFLEX
    assert (s["motion_generator_mode"], s["controller_mode"]) == (0, 5)
    st = sim.control.status()
    assert st["last_error"]["bit"] == bit and not st["moving"]
    # commands are ignored until AutomaticErrorRecovery
    assert client.status(C.START_MOVE, controller_mode=ctrl_motion[0],
                         motion_mode=ctrl_motion[1]) == 6
    assert client.status(C.AUTOMATIC_ERROR_RECOVERY) == 0
    s = client.wait_state(lambda s: not s["errors"].any())
    assert s["robot_mode"] == wire.RobotMode.IDLE
    return st


def _q0(client):
    return client.q(client.fresh_state())


def test_bit7_commanded_joint_position_beyond_soft_limit(client, sim):
    q0 = _q0(client)
    up = client.spec.q_max.copy()
    up[0] = q0[0] + 0.003
    assert client.status(C.SET_JOINT_LIMIT, upper=up, lower=client.spec.q_min) == 0
    _violation(client, sim, "joint", lambda t: joint1(q0, 0.3 * t),
               B.COMMAND_JOINT_POSITION, (0, 1))


def test_bit7_first_command_away_from_the_measured_position(client, sim):
    q0 = _q0(client)
    st = _violation(client, sim, "joint", lambda t: q0 + 0.3, B.COMMAND_JOINT_POSITION, (0, 1))
    assert "first command" in st["last_error"]["detail"]


def test_bit10_commanded_joint_velocity(client, sim):
    q0 = _q0(client)
    _violation(client, sim, "joint", lambda t: joint1(q0, 3.0 * t),
               B.COMMAND_JOINT_VELOCITY, (0, 1))


def test_bit12_commanded_joint_acceleration(client, sim):
    q0 = _q0(client)
    _violation(client, sim, "joint", lambda t: joint1(q0, 15.0 * t * t),
               B.COMMAND_JOINT_ACCELERATION, (0, 1))


def test_bit14_commanded_joint_jerk(client, sim):
    q0 = _q0(client)
    w = 600.0  # acceleration amplitude 12 < 15 rad/s^2, jerk amplitude 7200 > 5000 rad/s^3
    a = 12.0 / w**2
    _violation(client, sim, "joint",
               lambda t: joint1(q0, a * math.sin(w * t)),
               B.COMMAND_JOINT_JERK, (0, 1))


def test_joint_limits_also_hold_in_joint_impedance(client, sim):
    q0 = _q0(client)
    _violation(client, sim, "joint", lambda t: joint1(q0, 3.0 * t),
               B.COMMAND_JOINT_VELOCITY, (2, 1))


def _pose0(client):
    return client.fresh_state()["toolTobase_pos_m"].reshape(4, 4).copy()


def _moved(T0, dx):
    T = T0.copy()
    T[0, 3] += dx
    return T


def test_bit11_commanded_cartesian_velocity(client, sim):
    T0 = _pose0(client)
    _violation(client, sim, "cartesian", lambda t: _moved(T0, 1.5 * t),
               B.COMMAND_CARTESIAN_VELOCITY, (1, 2))


def test_bit13_commanded_cartesian_acceleration(client, sim):
    T0 = _pose0(client)
    _violation(client, sim, "cartesian", lambda t: _moved(T0, 10.0 * t * t),
               B.COMMAND_CARTESIAN_ACCELERATION, (3, 2))


def test_bit13_commanded_cartesian_jerk(client, sim):
    T0 = _pose0(client)
    w = 1000.0  # acceleration amplitude 8 < 10 m/s^2, jerk amplitude 8000 > 5000 m/s^3
    _violation(client, sim, "cartesian",
               lambda t: _moved(T0, 8.0 / w**2 * math.sin(w * t)),
               B.COMMAND_CARTESIAN_ACCELERATION, (1, 2))
    assert "jerk" in sim.control.status()["last_error"]["detail"]


def test_bit16_invalid_commanded_frame(client, sim):
    T0 = _pose0(client)

    def f(t):
        T = T0.copy()
        if t > 0.01:
            T[:3, :3] *= 1.01  # no longer a rotation
        return T

    _violation(client, sim, "cartesian", f, B.INVALID_FRAME, (1, 2))


def test_bit8_commanded_tcp_leaves_the_cartesian_box(client, sim):
    T0 = _pose0(client)
    assert client.status(C.SET_CARTESIAN_LIMIT, size=[0.02, 1, 1], frame=T0.ravel(),
                         activation=1) == 0
    _violation(client, sim, "cartesian", lambda t: _moved(T0, 0.3 * t),
               B.COMMAND_CARTESIAN_POSITION, (1, 2))


def test_bit9_commanded_elbow_angle(client, sim):
    T0 = _pose0(client)
    _violation(client, sim, "cartesian", lambda t: (T0, 4.0), B.COMMAND_ELBOW, (1, 2))


def test_elbow_angle_is_honoured(client):
    s0 = start(client, 1, 2)
    T0 = s0["toolTobase_pos_m"].reshape(4, 4).copy()
    psi0 = float(s0["psi_m"])
    states = drive(client, "cartesian",
                   lambda t: (T0, psi0 + 0.2 * (1 - math.cos(math.pi * min(t / 0.5, 1))) / 2), 800)
    assert not bits_after(states), wire.error_names(states[-1]["errors"])
    assert float(states[-1]["psi_m"]) == pytest.approx(psi0 + 0.2, abs=2e-3)
    np.testing.assert_allclose(states[-1]["toolTobase_pos_m"].reshape(4, 4), T0, atol=1e-3)


def test_bit18_commanded_torque_range(client, sim):
    _violation(client, sim, "torque", lambda t: np.r_[0.0, 0, 0, 0, 0, 0, 40.0 if t > 0 else 0],
               B.COMMAND_TORQUE_RANGE, (4, 0))


def test_bit17_commanded_torque_rate(client, sim):
    _violation(client, sim, "torque", lambda t: np.r_[2000.0 * t, np.zeros(6)],
               B.COMMAND_TORQUE_RATE, (4, 0))


def test_bit0_and_bit3_measured_position_and_velocity(client, sim):
    q0 = _q0(client)
    up = client.spec.q_max.copy()
    up[6] = q0[6] + 0.05
    assert client.status(C.SET_JOINT_LIMIT, upper=up, lower=client.spec.q_min) == 0
    def ramp(top):  # the torque rate stays within the wrist's 1000 Nm/s
        return lambda t: np.r_[np.zeros(6), min(400.0 * t, top)]

    # 0.1 Nm against 0.3 Nm s/rad of friction: at most 0.33 rad/s, so the position limit first
    _violation(client, sim, "torque", ramp(0.1), B.ACTUAL_JOINT_POSITION, (4, 0), cycles=1500)
    assert client.status(C.SET_JOINT_LIMIT, upper=client.spec.q_max,
                         lower=client.spec.q_min) == 0
    _violation(client, sim, "torque", ramp(2.0), B.ACTUAL_JOINT_VELOCITY, (4, 0), cycles=3000)


def _unplanned_misses(sim, planned: range, near: range) -> list[int]:
    """The simulator's missed cycles near the planned gap (`near`, as message_ids) that are not
    the gap itself: the host stalled the client or the simulator there. Its miss log counts
    cycles, a few past the ids they missed: the planned gap is the run of misses that overlaps
    its ids, shifted by that offset."""
    st = sim.control.status()
    misses = [m + st["message_id"] - st["cycle"] for m in st["recent_misses"]]
    if st["counters"]["missed_cycles"] > len(misses) and misses[0] > near.start:
        return [near.start]  # the log no longer reaches back to the window: not clean
    runs: list[list[int]] = []
    for m in misses:
        if runs and m == runs[-1][-1] + 1:
            runs[-1].append(m)
        else:
            runs.append([m])
    gap = next((r for r in runs if r[0] <= planned.stop + 3 and r[-1] >= planned.start), [])
    found = len(gap) == len(planned)  # else the gap ran longer: its misses count as unplanned
    shift = gap[0] - planned.start if found else 0
    return [m - shift for m in misses if m - shift in near and not (found and m in gap)]


def _ramp_with_a_gap(sim, gap: int) -> tuple[float, float, list[str], list[int]]:
    """Joint 1 at a steady 1.8 rad/s (limit 2.175), smooth in and out; `gap` states in the
    middle go unanswered, and the next answer is the trajectory's sample for its id (a client
    that was late answers where its trajectory is by then). Returns (steady measured velocity,
    largest measured velocity from shortly before the gap to well after it, the error bits the
    run ended with, the ids missed near the gap beside it)."""
    v, ramp, run = 1.8, 0.3, 0.5  # rad/s, s to reach v (a = 9.4 of 15 rad/s^2), s at v

    def x(t):  # position of a cosine-accelerated ramp to v, then v, then the mirror back to 0
        if t < ramp:
            return v * (t - ramp / math.pi * math.sin(math.pi * t / ramp)) / 2
        x1 = v * ramp / 2
        if t < ramp + run:
            return x1 + v * (t - ramp)
        u = min(t - ramp - run, ramp)
        return x1 + v * run + v * (u + ramp / math.pi * math.sin(math.pi * u / ramp)) / 2

    client = RawClient(sim)
    try:
        with realtime():
            q0 = client.q(start(client, 0, 1))
            cmd, states, id0 = wire.new_command(), [], None
            skip_from = None
            while True:
                s = client.recv_state(0.5)
                states.append(s.copy())
                if s["errors"].any():
                    break
                mid = int(s["message_id"])
                id0 = mid if id0 is None else id0
                t = (mid - id0) * 1e-3
                if t > 2 * ramp + run + 0.05:
                    break
                if skip_from is None and t >= ramp + run / 2:
                    skip_from = mid
                if skip_from is not None and skip_from <= mid < skip_from + gap:
                    continue  # late: these states get no answer
                cmd["message_id"] = mid
                client.packing.pack(cmd["q_c"], joint1(q0, x(t)))
                client.send_command(cmd)
            assert client.status(C.STOP_MOVE) == 0
    finally:
        client.close()
    # the premise, near the gap: every state answered in its own cycle but the gap's. A miss
    # elsewhere is a second, unplanned gap (a late answer's catch-up in a ramp is a step of its
    # own), no test of the planned one, so the peak is taken near the gap; a miss near it
    # would lengthen or repeat it (the caller's premise)
    assert skip_from is not None, wire.error_names(states[-1]["errors"])  # stopped before
    planned, near = range(skip_from, skip_from + gap), range(skip_from - 20, skip_from + gap + 60)
    unplanned = _unplanned_misses(sim, planned, near)
    ids = np.array([int(st["message_id"]) for st in states])
    dq = np.array([client.packing.unpack(st["dq_m"])[0] for st in states])
    window = (ids >= near.start) & (ids < near.stop)
    return (float(np.median(dq[np.abs(dq) > 0.9 * v])), float(np.abs(dq[window]).max()),
            wire.error_names(states[-1]["errors"]), unplanned)


@pytest.mark.host_timing
def test_a_late_client_catching_up_does_not_overshoot():
    """Cycles without a command: the joint target coasts on with the last command's velocity,
    so the answer after an 8-cycle gap, 9 samples on, is no step for the servo. Negative
    control: a simulator that holds the target at once (--coast-cycles 0) sees the same gap as
    a step: the arm overshoots to the velocity limit (bit 3 here)."""
    results = {}
    for coast in (20, 0):
        with SimProcess(loss_threshold=500, extra_args=["--motors-on", "--coast-cycles",
                                                        str(coast)]) as sim:
            results[coast] = _ramp_with_a_gap(sim, gap=8)
    steady, top, bits, unplanned = results[20]
    if unplanned:  # the coasting target is judged only when it is the planned gap's alone
        pytest.skip(f"not judged: the host stalled the client or the simulator near the test's "
                    f"gap, ids {unplanned} missed beside it: {results}")
    assert not bits, results
    assert top < steady * 1.01, results  # through the gap at the commanded velocity
    steady0, top0, bits0, _ = results[0]  # more misses would only add to its step
    assert bits0 or top0 > steady0 * 1.05, results  # holding instead: a step, an overshoot


# -- loss --------------------------------------------------------------------------------------


@pytest.mark.host_timing  # its clean drive of 100 cycles must not miss 20 of them itself
def test_bit19_after_too_many_missed_cycles():
    with SimProcess("xMate3", loss_threshold=20, extra_args=["--arm-timeout", "0.5"]) as sim:
        sim.control.set_motor_power(True)
        client = RawClient(sim)
        with realtime():
            try:
                q0 = client.q(start(client, 0, 1))
                t0 = time.monotonic()
                time.sleep(0.3)  # silence after StartMove is tolerated (not armed yet)
                st = sim.control.status()
                waited = time.monotonic() - t0
                assert st["moving"] and not st["errors"]
                # armed only once the 0.5 s arm timeout has passed (a stalled host can make it)
                assert not st["armed"] or waited >= 0.5, waited
                drive(client, "joint", lambda t: q0, 100)
                st = sim.control.status()
                assert st["armed"] and st["moving"]
                s = client.wait_state(lambda s: s["errors"].any(), timeout=2)  # now stop answering
                assert error_bits(s) == [B.INSTABILITY]
                assert time.monotonic() - t0 < 2.0
                st = sim.control.status()
                assert st["counters"]["longest_miss_run"] == 21
                assert not st["moving"] and st["robot_mode"] == "REFLEX"
                assert s["control_command_success_rate"] < 1.0
                c = st["counters"]  # the 21: nothing arrived (unless the simulator woke late)
                assert c["missed_silent"] + c["missed_while_late"] >= 21, c
                assert c["missed_cycles"] == sum(c[k] for k in MISS_CAUSES), c
            finally:
                client.close()


def test_missed_cycles_whose_commands_could_not_run_are_told_from_silent_ones():
    """A client that answers each state with the id of one 5 states before (a stale answer,
    too late to run): every cycle gets a datagram and misses; bit 19 after the threshold, and
    the misses are counted as unusable, not silent."""
    with SimProcess("xMate3", loss_threshold=20, extra_args=["--arm-timeout", "0.5"]) as sim:
        sim.control.set_motor_power(True)
        client = RawClient(sim)
        with realtime():
            try:
                q0 = client.q(start(client, 0, 1))
                drive(client, "joint", lambda t: q0, 50)
                cmd = wire.new_command()
                client.packing.pack(cmd["q_c"], q0)
                t0 = time.monotonic()
                for _ in range(200):
                    s = client.recv_state(0.5)
                    if s["errors"].any():
                        break
                    cmd["message_id"] = int(s["message_id"]) - 5
                    client.send_command(cmd)
                t1 = time.monotonic()
                assert error_bits(s) == [B.INSTABILITY]
                c = status_once(sim, lambda st: not st["moving"], "the reflex")["counters"]
                assert c["missed_unusable"] + c["missed_while_late"] >= 21, c
                assert c["stale_commands"] >= 21, c
                assert c["missed_cycles"] == sum(c[k] for k in MISS_CAUSES), c
                # and when: one entry per missed cycle, on this machine's monotonic clock, each
                # a cycle's wake-up (1 ms apart; a late one's followers sooner) within the stale
                # answers
                misses = sim.control.misses()
                assert len(misses) == c["missed_cycles"], (misses, c)
                times = [t for t, _ in misses]
                assert t0 < times[0] and times[-1] < t1, (t0, times, t1)
                assert all(a < b < a + 0.1 for a, b in zip(times, times[1:])), times
                assert {cause for _, cause in misses} <= {"missed_unusable", "missed_while_late"}
                assert sum(cause == "missed_unusable" for _, cause in misses) \
                    == c["missed_unusable"], (misses, c)
                sim.control.reset_counters()
                assert sim.control.misses() == []
            finally:
                client.close()


def test_a_cycle_the_simulators_own_late_state_cut_short_is_not_the_clients_miss():
    """The controller simulated is never late: each state leaves its answer a period. The
    simulator's loop stopped 1.2 ms at a wake-up (control `stall`, as a vCPU freeze at its tick
    stops it): that state went out after the next cycle's deadline, and 30 ms more at the next
    wake-up: the client's answer to it came (after that deadline) before the next drain. That
    cycle is excused (`excused_late_states`): not missed, not logged. A client that sends
    nothing, the same stalls: every armed cycle missed, none excused (a lost command or a dead
    client is no less a miss for a late simulator)."""
    with SimProcess("xMate3", loss_threshold=100_000, extra_args=["--arm-timeout", "0.5"]) as sim:
        sim.control.set_motor_power(True)
        client = RawClient(sim)
        with realtime():
            try:
                q0 = client.q(start(client, 0, 1))
                drive(client, "joint", lambda t: q0, 50)
                before = sim.control.status()["counters"]
                assert sim.control.stall([1.2, 30.0]) == pytest.approx([1.2, 30.0])
                drive(client, "joint", lambda t: q0, 100)  # answering each state at once
                answered = sim.control.status()["counters"]
                time.sleep(0.05)  # from here on, silent
                silent0 = sim.control.status()
                sim.control.stall([1.2, 30.0])
                time.sleep(0.1)
                silent1 = sim.control.status()
            finally:
                client.close()
    assert answered["excused_late_states"] - before["excused_late_states"] >= 1, answered
    b, a = silent0["counters"], silent1["counters"]
    assert a["excused_late_states"] == b["excused_late_states"], a
    assert a["missed_cycles"] - b["missed_cycles"] == silent1["cycle"] - silent0["cycle"]
    assert silent1["moving"] and not silent1["errors"], silent1["errors"]
    assert a["missed_cycles"] == sum(a[k] for k in MISS_CAUSES), a


def test_silence_after_start_move_until_the_arm_timeout():
    with SimProcess("xMatePro3", loss_threshold=20, extra_args=["--arm-timeout", "1.2"]) as sim:
        sim.control.set_motor_power(True)
        client = RawClient(sim)
        with realtime():
            try:
                start(client, 0, 1)
                time.sleep(1.0)  # the vendor client sleeps 1 s after StartMove
                assert not sim.control.status()["errors"]
                s = client.wait_state(lambda s: s["errors"].any(), timeout=2)
                assert error_bits(s) == [B.INSTABILITY]
            finally:
                client.close()


# -- the vendor client's start (StartMove's 1 s sleep, then a burst of answers to old states) --


def _vendor_s_curve(q0, t):
    """The acceleration phase of the vendor's joint S-curve example (speed 0.4: dq_max 0.4,
    t1 = 0.6 s); valid for t <= t1."""
    dq_max, t1 = 0.4, 0.6
    assert t <= t1
    d = dq_max * (t1 - 0.5 * t) * t**3 / t1**3
    return q0 + np.r_[d, d, -d, d, d, d, d]


def test_vendor_start_burst_of_queued_answers_is_ignored_then_the_motion_runs(client, sim):
    """StartMove, one second of silence while states queue in the client's socket, then the
    client answers the queued states in a burst (old ids) with its trajectory clock advancing 1 ms
    per answer, then fresh states: the burst is stale, the motion starts where the clock is."""
    client.udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 106496)  # the default 208 KiB
    assert client.status(C.START_MOVE, controller_mode=0, motion_mode=1) == 0
    time.sleep(1.0)  # the scenario: the vendor client sleeps 1 s after StartMove
    q0 = None
    cmd = wire.new_command()
    n_answers = 0
    for _ in range(550):
        s = client.recv_state(0.5)
        if q0 is None:
            q0 = client.q(s)
        n_answers += 1
        cmd["message_id"] = s["message_id"]
        client.packing.pack(cmd["q_c"], _vendor_s_curve(q0, n_answers * 1e-3))
        client.send_command(cmd)
    st = sim.control.status()
    assert not st["errors"], st["last_error"]
    assert st["moving"] and st["counters"]["stale_at_start"] > 50
    assert st["counters"]["commands_executed"] > 250
    assert np.abs(np.array(st["q"]) - q0).max() > 0.01  # it moved


def test_strict_start_refuses_a_start_with_velocity():
    with SimProcess("xMatePro7", loss_threshold=500, extra_args=["--strict-start"]) as sim:
        sim.control.set_motor_power(True)
        client = RawClient(sim)
        with realtime():
            try:
                q0 = client.q(start(client, 0, 1))
                states = drive(client, "joint", lambda t: joint1(q0, 0.05 * (t + 0.001)), 100)
                assert error_bits(states[-1]) == [B.COMMAND_JOINT_ACCELERATION]
            finally:
                client.close()
