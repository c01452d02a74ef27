"""The vendor's kind of client and example trajectories against the simulated controller
(issue 11): with the state stream stalling 2-8 ms every few hundred ms, the client re-sends
(same id, next sample) and the controller, timing commands by arrival, runs
every motion to the end. Under the earlier first-per-id rule the same run trips a reflex.

Durations are shortened from the vendor's examples (2 s per motion instead of 10-20 s; the joint
impedance cosine is one period of 2 s instead of 20 s, the hand guiding 1.5 s instead of 5 s):
each still runs through several stalls and resends, which is what is tested.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from helpers import sim_fixture
from sim_client import realtime
from vendor_client import FINISHED, VendorClient, VendorError

from rci_driver import protocol as wire
from rci_driver.kinematics import RobotModel
from rci_driver.sim import SimProcess
from rci_driver.sim.robot import MISS_CAUSES
from rci_driver.spec import load_spec

C = wire.Command
T = 2.0  # s per motion
SEVEN = ("xMatePro3", "xMatePro7")
SIX = ("xMate3", "xMate7")
HICCUPS = dict(every_ms=300, min_ms=2, max_ms=8)
TIMEOUT_MARGIN = 0.0005  # s, vendor_client.VendorClient: the simulator's wake jitter
COUNTERS = ("stale_at_start", "resends_executed", "superseded", "missed")


def start_pose(n: int) -> np.ndarray:
    """The vendor examples' start pose (joint 5 at 0: a wrist singularity on 6-joint arms)."""
    q = [0.0, math.pi / 6, 0.0, math.pi / 3, 0.0, math.pi / 2, 0.0]
    return np.array(q[:n])


def cos_profile(t: float, period: float = T) -> float:
    """0 -> 1 -> 0 over one period, at rest at both ends."""
    return 0.5 * (1.0 - math.cos(2.0 * math.pi * min(t, period) / period))


def half_cos(t: float) -> float:
    """0 -> 1 over T, at rest at both ends."""
    return 0.5 * (1.0 - math.cos(math.pi * min(t, T) / T))


def clock(step):
    """A vendor-style callback: time advances 1 ms per call; FINISHED after T."""
    t = [0.0]
    first: list = []

    def cb(state):
        t[0] += 0.001
        if t[0] > T + 0.05:
            return FINISHED
        if not first:
            first.append(state.copy())
        return step(t[0], first[0], state)
    return cb


def rotation_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


# -- the trajectories: (StartMove modes, callback factory(model) ) --------------------------------

def joint_s_curve(spec):
    goal = np.array([0.3, -0.2, 0.25, -0.3, 0.3, -0.3, 0.3][:spec.n])

    def step(t, s0, s):
        q0 = wire.JointPacking(spec.wire_slots).unpack(s0["q"])
        x = min(t / T, 1.0)
        return q0 + goal * (10 * x**3 - 15 * x**4 + 6 * x**5)  # minimum jerk to the goal
    return (0, 1), step


def joint_impedance_cosine(spec):
    signs = np.array([(-1) ** i for i in range(spec.n)], dtype=float)

    def step(t, s0, s):
        q0 = wire.JointPacking(spec.wire_slots).unpack(s0["q"])
        return q0 + signs * math.pi / 20 * 2.0 * cos_profile(t)
    return (2, 1), step


def cartesian_line_down(spec):
    def step(t, s0, s):
        pose = s0["toolTobase_pos_m"].reshape(4, 4).copy()
        pose[2, 3] -= 0.2 * half_cos(t)
        return pose
    return (1, 2), step


def cartesian_rotation(spec):
    def step(t, s0, s):
        pose = s0["toolTobase_pos_m"].reshape(4, 4).copy()
        pose[:3, :3] = pose[:3, :3] @ rotation_x(0.3 * half_cos(t))  # about the TCP's own x
        return pose
    return (1, 2), step


def cartesian_impedance_cosine(spec):
    def step(t, s0, s):
        pose = s0["toolTobase_pos_m"].reshape(4, 4).copy()
        pose[0, 3] += 0.05 * cos_profile(t)
        return pose
    return (3, 2), step


def elbow_sweep(spec):
    def step(t, s0, s):
        pose = s0["toolTobase_pos_m"].reshape(4, 4).copy()
        return pose, float(s0["psi_m"]) + 0.3 * cos_profile(t)
    return (1, 2), step


def torque_sinusoid(spec):
    amp = np.zeros(spec.n)
    amp[:4] = [0.5, -0.5, 0.3, -0.3]  # Nm on the big joints; the wrist floats (gravity comp.)

    def step(t, s0, s):  # on top of the controller's gravity compensation
        return amp * math.sin(2 * math.pi * min(t, T) / T)
    return (4, 0), step


TRAJECTORIES = {
    "joint_s_curve": (joint_s_curve, SEVEN + SIX),
    "joint_impedance_cosine": (joint_impedance_cosine, SEVEN + SIX),
    "cartesian_line_down": (cartesian_line_down, SEVEN + SIX),
    "cartesian_rotation": (cartesian_rotation, SEVEN + SIX),
    "cartesian_impedance_cosine": (cartesian_impedance_cosine, SEVEN + SIX),
    "elbow_sweep": (elbow_sweep, SEVEN),
    "torque_sinusoid": (torque_sinusoid, SEVEN + SIX),
}
CASES = [(name, model) for name, (_, models) in TRAJECTORIES.items() for model in models]


# Missed cycles in a row before bit 19: these runs are about which command runs and its time,
# not loss; a host that stalls the client process for 20 ms must not end them.
LOSS_THRESHOLD = 100
model_sim = sim_fixture(vary=("model", SEVEN + SIX), rt_priority=80, loss_threshold=LOSS_THRESHOLD)


def run_vendor(sim, name: str) -> tuple[dict, dict]:
    """Run one trajectory with the vendor client under state hiccups; (status, counters)."""
    spec = load_spec(sim.model)
    make, _ = TRAJECTORIES[name]
    modes, step = make(spec)
    sim.control.reset(motors_on=True)
    sim.control.set_joint_positions(start_pose(spec.n))
    client = VendorClient(sim, timeout_margin=TIMEOUT_MARGIN)
    try:
        with realtime():
            sim.control.set_hiccups(**HICCUPS, seed=7)
            client.start_move(*modes)
            stats = client.control(clock(step))
    except VendorError as e:  # what the controller saw, for the failure's message
        st = sim.control.status()
        raise VendorError(f"{e}; {st['last_error']}; {st['command_timing']}; "
                          f"client {client.stats}, stalled "
                          f"{stalled_cycles(client.log)} cycles") from None
    finally:
        sim.control.clear_faults()
        client.close()
    st = sim.control.status()
    counters = dict(st["command_timing"], client_resends=stats.resends,
                    hiccups=st["faults"]["hiccups"]["hiccups"],
                    client_stalled=stalled_cycles(client.log),
                    **{k: st["counters"][k] for k in MISS_CAUSES})
    return st, counters


def stalled_cycles(log: list[tuple[float, int, bool]]) -> int:
    """Cycles in which the host kept this test process from sending: the vendor loop sends a
    command at least every 1.5 ms (on a state, or on its receive timeout), so a longer gap
    between its sends is the process stalled, and its cycles are not the controller's to run."""
    sent = np.array([t for t, _id, _on_state in log])
    gaps = np.diff(sent)
    return int(sum(round(g / 1e-3) - 1 for g in gaps if g > 2e-3))


@pytest.mark.host_timing
@pytest.mark.parametrize("name", list(TRAJECTORIES))
def test_vendor_trajectories_run_to_the_end_with_state_hiccups(model_sim, name):
    if model_sim.model not in TRAJECTORIES[name][1]:
        pytest.skip(f"{name} needs a 7-joint arm")
    st, counters = run_vendor(model_sim, name)
    print(f"\n{name} {model_sim.model}: {counters}")  # pytest -s: the counters of this run
    assert not st["errors"], (st["last_error"], counters)
    assert not st["moving"]  # FINISHED -> StopMove
    # >= 0.99, or the cycles missed beyond those the host caused within 1 % of the rate's
    # 1000-cycle window. The host's: the cycles the simulator itself woke late in, and those no
    # command arrived for (the client sends at least every 1.5 ms when it runs: a cycle it sent
    # nothing for is one the host kept it from running), and after such a stall the cycles in
    # which only its answers to the states queued meanwhile arrived (stale, they do not run; one
    # such cycle per state it missed at most: two 30 ms stalls of this process gave 60 silent
    # cycles and 10-11 of these). What is left are cycles whose commands arrived and did not
    # run: a resend taken for a copy or a stale answer, the rule under test.
    host = counters["missed_while_late"] + counters["missed_silent"]
    catch_up = min(counters["missed_unusable"], counters["client_stalled"])
    assert st["success_rate"] >= 0.99 or counters["missed"] - host - catch_up <= 10, \
        (st["success_rate"], counters)
    assert counters["missed"] == sum(counters[k] for k in MISS_CAUSES), counters
    assert counters["hiccups"] >= 2 and counters["client_resends"] >= 1, counters
    assert counters["resends_executed"] >= 1, counters  # the resends ran, by arrival
    assert counters["stale_at_start"] > 20, counters  # the vendor's burst after the 1 s sleep


def test_hand_guiding_with_state_hiccups(model_sim):
    """StartDrag: no commands flow, the stalls must not matter; a push moves the arm."""
    sim = model_sim
    sim.control.reset(motors_on=True)
    client = VendorClient(sim)
    try:
        sim.control.set_hiccups(**HICCUPS, seed=7)
        q0 = np.array(sim.control.status()["q"])
        assert client.status(C.START_DRAG, space=1, type=2) == 0
        sim.control.set_external_force([3.0, 0, 0, 0, 0, 0])
        deadline = time.monotonic() + 1.5
        while time.monotonic() < deadline:
            client.recv_state(0.1)
        sim.control.clear_external_force()
        assert client.status(C.STOP_DRAG) == 0
    finally:
        sim.control.clear_faults()
        client.close()
    st = sim.control.status()
    assert not st["errors"], st["last_error"]
    assert st["faults"]["hiccups"]["hiccups"] >= 2
    assert np.abs(np.array(st["q"]) - q0).max() > 1e-3


@pytest.mark.host_timing  # which reflex, and after which stall, is the host's to decide
def test_first_per_id_trips_a_reflex_on_the_same_run():
    """Negative control: the same vendor run under the earlier rule (first command per id
    wins, derivatives over ids) stops with a reflex at the first stall: a discontinuity when
    the next id's derivative spans the stall, or instability when the dropped resends leave
    more cycles without a command than the threshold allows (which one depends on the stall)."""
    with SimProcess("xMatePro7", rt_priority=80, command_policy="first-per-id") as sim:
        with pytest.raises(VendorError, match="kCommand|kInstabilityDetection"):
            run_vendor(sim, "cartesian_line_down")
        st = sim.control.status()
        assert st["counters"]["duplicate_commands"] >= 1  # the resends were dropped
        assert st["counters"]["reflexes"] == 1


def test_ik_stays_continuous_through_the_singularity_and_the_elbow_sweep():
    """The simulator's IK (model.ik_track as the controller calls it) on the vendor's line down
    at the wrist singularity (6-joint arms: joint 5 at 0) and the elbow sweep (7-joint): every
    per-cycle joint step within the velocity limit, the pose reached once the swing is over."""
    worst = {}
    for model in SEVEN + SIX:
        spec = load_spec(model)
        m = RobotModel(spec)
        q = start_pose(spec.n)
        T0 = m.fk(q)
        psi0 = m.elbow_angle(q)
        limit = np.asarray(spec.dq_max) * spec.cycle_time
        cases = [("line", None)] + ([("elbow", psi0)] if spec.n == 7 else [])
        for what, psi_base in cases:
            q = start_pose(spec.n)
            step_max = np.zeros(spec.n)
            for k in range(1, int(T / spec.cycle_time) + 200):
                t = k * spec.cycle_time
                pose = T0.copy()
                psi = None
                if what == "line":
                    pose[2, 3] -= 0.2 * half_cos(t)
                else:
                    psi = psi_base + 0.3 * cos_profile(t)
                qn = m.ik_track(pose, q, psi, tol=1e-6, max_iter=20, max_step=0.9 * limit)
                step_max = np.maximum(step_max, np.abs(qn - q))
                q = qn
            assert (step_max <= limit).all(), (model, what, step_max / limit)
            err = np.abs(m.pose_error(pose, m.fk(q))).max()
            assert err < 1e-4, (model, what, err)  # the pose reached at the end
            worst[(model, what)] = round(float((step_max / limit).max()), 4)
    print("\nlargest per-cycle joint step / (dq_max * 1 ms):", worst)
    # the unbounded damped solution would need joints 4 and 6 to swing by joint 4's angle
    # (pi/3) at once on the 6-joint arms: the bound is what keeps it within the limit
    assert max(worst[(m, "line")] for m in SIX) > 0.5
