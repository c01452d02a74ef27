"""Command shaping: whatever goes in, what comes out keeps to margin x the robot's limits.

Checked the way the controller checks: finite differences of consecutive outputs (velocity,
acceleration, jerk; Cartesian as norms in the body and the space frame; torque and its rate),
positions against the soft limits, on every cycle of every scenario.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from limit_checks import TOL, fd_ratios, make_pose, pose_fd_ratios

from rci_driver.kinematics import RobotModel
from rci_driver.motion import JointMotionGenerator
from rci_driver.numeric import lowpass_gain
from rci_driver.shaping import (
    CartesianShaper,
    JointShaper,
    ShapingConfig,
    ShapingError,
    TorqueShaper,
)
from rci_driver.sim.limits import CommandChecks
from rci_driver.spec import MODELS, load_spec

pytestmark = pytest.mark.unit  # the fast tier: no sockets, no processes

H = 0.001
OFF = ShapingConfig(cutoff_hz=1000.0)


def limits(sh):
    return sh.max_velocity, sh.max_acceleration, sh.max_jerk


def drive(sh: JointShaper, q0, targets) -> np.ndarray:
    """Outputs for a target sequence, with the rest state before them."""
    sh.reset(q0)
    return np.array([q0, q0, q0] + [sh.shape(x).copy() for x in targets])


def assert_safe(sh: JointShaper, out: np.ndarray) -> np.ndarray:
    r = fd_ratios(out, *limits(sh))
    assert (r <= TOL).all(), f"finite differences / limit (v, a, j) = {r}"
    assert (out >= sh.q_min - 1e-12).all() and (out <= sh.q_max + 1e-12).all()
    return r


def smooth_stream(sh: JointShaper, q0, n_cycles: int, share: float) -> np.ndarray:
    """A feasible trajectory from rest at q0 using `share` of the shaper's limits."""
    v, a, j = limits(sh)
    w = np.linspace(2.0, 6.0, len(q0))
    amp = share * np.minimum.reduce([v / w, a / w**2, j / w**3])
    t = np.arange(1, n_cycles + 1)[:, None] * H
    return q0 + amp * (1.0 - np.cos(w * t))


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("cutoff", [1000.0, 100.0])
def test_big_step_is_smooth_within_limits_and_converges(model, cutoff):
    spec = load_spec(model)
    sh = JointShaper(spec, ShapingConfig(cutoff_hz=cutoff))
    q0 = 0.5 * spec.q_min
    target = 0.9 * spec.q_max
    target[-1] = spec.q_max[-1] + 1.0  # beyond the limit: clamped to the soft limit
    out = drive(sh, q0, [target] * 5000)
    r = assert_safe(sh, out)
    # time-optimal: it does go to the limits (filtered, the step's tail is merged with 95 %);
    # its profile brakes with jerk_share of the jerk limit (headroom for a dropped command)
    r = r / np.array([1.0, 1.0, sh.config.jerk_share])
    assert (r > (0.99 if cutoff == 1000.0 else 0.94)).all(), r
    want = np.minimum(target, sh.q_max)
    np.testing.assert_allclose(out[-1], want, atol=1e-12)
    assert sh.q_max[-1] == pytest.approx(spec.q_max[-1] - math.radians(1.0))
    assert sh.at_rest() and np.abs(sh.velocity).max() < 1e-9
    assert np.abs(sh.acceleration).max() < 1e-6
    assert sh.mode == "pass"


@pytest.mark.parametrize("field,index", [("nan", 3), ("inf", 0), ("-inf", 5)])
def test_nan_inf_are_refused_naming_the_index(field, index):
    sh = JointShaper(load_spec("xMate7"))
    sh.reset(np.zeros(6))
    q = np.zeros(6)
    q[index] = float(field)
    with pytest.raises(ShapingError, match=rf"q_target\[{index}\] is {field}"):
        sh.shape(q)
    with pytest.raises(ShapingError, match=r"q_target has shape \(7,\), expected \(6,\)"):
        sh.shape(np.zeros(7))
    with pytest.raises(ShapingError, match=r"q_target has shape \(2, 3\)"):
        sh.shape(np.zeros((2, 3)))
    assert isinstance(ShapingError("x"), ValueError)
    with pytest.raises(ShapingError, match=r"q\[1\] is nan"):
        sh.reset([0, math.nan, 0, 0, 0, 0])
    out = sh.shape(np.zeros(6))  # a refused command leaves no trace
    assert np.array_equal(out, np.zeros(6)) and sh.at_rest()


def test_shaper_needs_reset_and_checks_its_config():
    spec = load_spec("xMate3")
    with pytest.raises(RuntimeError, match="before reset"):
        JointShaper(spec).shape(np.zeros(6))
    with pytest.raises(ValueError, match=r"cutoff_hz 0\.0 is outside \(0, 1000\] Hz"):
        ShapingConfig(cutoff_hz=0.0)
    with pytest.raises(ValueError, match=r"cutoff_hz 1200 is outside"):
        ShapingConfig(cutoff_hz=1200)
    with pytest.raises(ValueError, match=r"margin 1\.5 is outside \(0, 1\]"):
        ShapingConfig(margin=1.5)
    with pytest.raises(ValueError, match=r"ShapingConfig\.q_min\[2\] is nan"):
        JointShaper(spec, ShapingConfig(q_min=[0, 0, math.nan, 0, 0, 0]))
    with pytest.raises(ValueError, match=r"joint 1: soft limits .* are empty"):
        JointShaper(spec, ShapingConfig(q_min=np.full(6, 1.0), q_max=np.full(6, 0.5)))


def test_hold_from_full_speed_stops_within_limits():
    spec = load_spec("xMatePro7")
    sh = JointShaper(spec, OFF)
    q0 = 0.8 * spec.q_min
    sh.reset(q0)
    out = [q0] * 3
    for _ in range(700):  # a far step: after 0.7 s the joints are at or near full speed
        out.append(sh.shape(0.8 * spec.q_max).copy())
    assert sh.mode == "chase"
    assert (np.abs(sh.velocity) / sh.max_velocity).max() > 0.99
    steps = 0
    while not sh.at_rest():
        out.append(sh.hold().copy())
        steps += 1
        assert steps < 1000
    assert sh.mode == "hold" and steps > 100
    held = out[-1].copy()
    for _ in range(50):
        out.append(sh.hold().copy())
    assert np.array_equal(out[-1], held)
    assert_safe(sh, np.array(out))
    # each joint braked as hard as it may: none takes longer than its own fastest stop
    v0 = (out[703] - out[702]) / H
    t_min = np.abs(v0) / sh.max_acceleration + sh.max_acceleration / sh.max_jerk
    held_seg = np.array(out[703:])
    moving = np.abs(np.diff(held_seg, axis=0)).max(axis=0) > 0
    t_stop = np.array([np.flatnonzero(np.diff(held_seg[:, i]) != 0).max() + 1 for i in
                       np.flatnonzero(moving)]) * H
    assert (t_stop <= t_min[moving] + 0.005).all(), (t_stop, t_min)
    # and resuming from the hold is smooth too
    for _ in range(3000):
        out.append(sh.shape(q0).copy())
    assert_safe(sh, np.array(out))
    np.testing.assert_allclose(out[-1], q0, atol=1e-12)


def test_feasible_stream_passes_unchanged_and_the_filter_is_the_vendors():
    spec = load_spec("xMatePro3")
    sh = JointShaper(spec, OFF)
    q0 = np.full(7, 0.1)
    x = smooth_stream(sh, q0, 3000, 0.9)
    out = drive(sh, q0, x)
    assert np.array_equal(out[3:], x)  # 1000 Hz = off: pass-through, bit for bit
    sh = JointShaper(spec, ShapingConfig(cutoff_hz=50.0))
    out = drive(sh, q0, x)
    g = lowpass_gain(50.0, H)
    assert g == pytest.approx(2 * math.pi * 50 * H / (2 * math.pi * 50 * H + 1))
    y, want = q0.copy(), []
    for xi in x:
        y = y + g * (xi - y)
        want.append(y)
    np.testing.assert_allclose(out[3:], want, rtol=0, atol=1e-12)  # filtered, then passed
    assert sh.mode == "pass"


def test_a_first_order_lowpass_never_enlarges_finite_differences():
    """Why filtering after the rate limiter would also be safe (rci_driver.shaping.machine)."""
    spec = load_spec("xMatePro7")
    gen = JointMotionGenerator(spec, 1.0, 0.7 * spec.q_max)
    gen.start(0.7 * spec.q_min)
    q = [0.7 * spec.q_min] * 3
    done = False
    while not done:
        step, done = gen.step()
        q.append(step)
    q = np.array(q + [q[-1]] * 3)
    for cutoff in (10.0, 100.0, 500.0):
        g = lowpass_gain(cutoff, H)
        y = q.copy()
        for k in range(1, len(y)):
            y[k] = y[k - 1] + g * (q[k] - y[k - 1])
        before = fd_ratios(q, gen.max_velocity, gen.max_acceleration, gen.max_jerk)
        after = fd_ratios(y, gen.max_velocity, gen.max_acceleration, gen.max_jerk)
        assert (after <= before * TOL).all(), (cutoff, before, after)


@pytest.mark.parametrize("model", ["xMatePro7", "xMate3"])
def test_jump_in_a_moving_stream_recovers_to_exact_pass_through(model):
    spec = load_spec(model)
    sh = JointShaper(spec, OFF)
    q0 = np.zeros(spec.n)
    x = smooth_stream(sh, q0, 4000, 0.6)
    x[1500:] += 0.2  # the caller's stream jumps
    sh.reset(q0)
    out, modes = [q0] * 3, []
    for xi in x:
        out.append(sh.shape(xi).copy())
        modes.append(sh.mode)
    assert_safe(sh, np.array(out))
    assert modes[:1500] == ["pass"] * 1500
    assert "chase" in modes[1500:] and "merge" in modes[1500:]
    back = max(i for i, m in enumerate(modes) if m != "pass")
    assert back < 3000  # caught up with the moving stream in finite time ...
    assert np.array_equal(np.array(out[3 + back + 1:]), x[back + 1:])  # ... and exactly


def test_noise_and_coarse_staircases_are_chased_safely():
    spec = load_spec("xMate7")
    sh = JointShaper(spec)
    rng = np.random.default_rng(7)
    q0 = np.zeros(6)
    x = smooth_stream(sh, q0, 3000, 0.5)
    assert_safe(sh, drive(sh, q0, x + rng.normal(0.0, 2e-3, x.shape)))
    stairs = x[(np.arange(len(x)) // 10) * 10]  # a 100 Hz setpoint stream, unfiltered
    assert_safe(sh, drive(sh, q0, stairs))


def test_runs_into_the_soft_limits_stop_inside_them():
    spec = load_spec("xMatePro3")
    user_max = np.full(7, 1.0)
    sh = JointShaper(spec, ShapingConfig(cutoff_hz=1000.0, q_max=user_max))
    assert (sh.q_max <= 1.0).all()
    q0 = np.zeros(7)
    # a feasible stream: speeds up smoothly (quintic) to 80 % and heads on through q_max
    tau = np.minimum(np.arange(1, 2500) * H / 0.6, 1.0)
    speed = 0.8 * sh.max_velocity * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)[:, None]
    ramp = q0 + np.cumsum(speed, axis=0) * H
    out = drive(sh, q0, ramp)
    assert_safe(sh, out)
    np.testing.assert_allclose(out[-1], sh.q_max, atol=1e-12)
    passed = np.flatnonzero((out[3:] == ramp).all(axis=1))
    assert passed.size > 300  # it did follow the stream exactly, then braked in time
    down = [sh.q_min - 1.0] * 4000  # and a step far below q_min (the robot's, less 1 deg)
    sh.reset(out[-1])
    out2 = np.array([out[-1]] * 3 + [sh.shape(d).copy() for d in down])
    assert_safe(sh, out2)
    np.testing.assert_allclose(out2[-1], spec.q_min + math.radians(1.0), atol=1e-12)


segments = st.lists(
    st.tuples(st.sampled_from(["step", "stream", "fast", "hold", "noise"]),
              st.integers(20, 400), st.floats(-1.0, 1.0)),
    min_size=2, max_size=6)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(segments=segments, model=st.sampled_from(MODELS), cutoff=st.sampled_from([1000.0, 80.0]))
def test_any_command_sequence_stays_within_limits(segments, model, cutoff):
    spec = load_spec(model)
    sh = JointShaper(spec, ShapingConfig(cutoff_hz=cutoff))
    rng = np.random.default_rng(len(segments))
    mid, half = (spec.q_max + spec.q_min) / 2, (spec.q_max - spec.q_min) / 2
    q = mid + 0.3 * half
    sh.reset(q)
    out = [q] * 3
    for kind, length, u in segments:
        if kind == "hold":
            out += [sh.hold().copy() for _ in range(length)]
            continue
        if kind == "step":
            xs = [mid + 1.2 * u * half] * length  # may lie beyond the limits
        else:
            w = rng.uniform(1.0, 8.0, spec.n)
            share = 2.0 if kind == "fast" else 0.7
            amp = share * np.minimum.reduce([sh.max_velocity / w, sh.max_acceleration / w**2,
                                             sh.max_jerk / w**3])
            t = np.arange(length)[:, None] * H
            xs = list(out[-1] + u * amp * np.sin(w * t))
            if kind == "noise":
                xs = [x + rng.normal(0.0, 1e-3, spec.n) for x in xs]
        out += [sh.shape(x).copy() for x in xs]
    assert_safe(sh, np.array(out))


# --- against the simulated controller's own checks, with lost states --------------------------

def controller_checks(spec, start_q, start_pose=None) -> CommandChecks:
    """The simulator's command checks (rci_driver/sim/limits.py), its limits set to the
    shaping margin (0.9, plus 1e-9 for rounding): differences over message-id time."""
    chk = CommandChecks(spec, spec.cycle_time, 0.9 * (1 + 1e-9) - 1.0, start_tolerance=1e-9,
                        strict_start=True)
    chk.start(np.asarray(start_q, dtype=float),
              np.eye(4) if start_pose is None else start_pose)
    return chk


def message_ids(n: int, seed: int) -> np.ndarray:
    """n ids, one per cycle, but now and then 1 or 2 states lost (ids skip)."""
    rng = np.random.default_rng(seed)
    gaps = np.where(rng.random(n) < 0.03, rng.integers(2, 4, n), 1)
    return np.cumsum(gaps)


def joint_scenario(spec, sh, ids):
    """Targets for the ids: a feasible stream, a jump in it, a far step, a stop (None)."""
    q0 = np.zeros(spec.n)
    amp = 0.5 * np.minimum.reduce([sh.max_velocity / 3, sh.max_acceleration / 9,
                                   sh.max_jerk / 27])
    for i, cid in enumerate(ids):
        t = cid * H
        if i < 1500:
            yield q0 + amp * (1 - np.cos(3 * t)) + (0.15 if i >= 700 else 0.0)
        elif i < 2600:
            yield 0.7 * sh.q_max
        elif i < 3000:
            yield None  # no command from the caller: hold
        else:
            yield 0.5 * sh.q_max


@pytest.mark.parametrize("model", ["xMatePro7", "xMate3"])
def test_lost_states_pass_the_controllers_checks(model):
    spec = load_spec(model)
    sh = JointShaper(spec)
    ids = message_ids(4500, seed=spec.n)
    q0 = np.zeros(spec.n)
    sh.reset(q0)
    chk = controller_checks(spec, q0)
    last, modes = 0, set()
    for cid, x in zip(ids, joint_scenario(spec, sh, ids)):
        k = int(cid - last)
        last = cid
        out = sh.hold(k) if x is None else sh.shape(x, k)
        modes.add(sh.mode)
        problem = chk.joint_motion(out, int(cid))
        assert problem is None, f"{problem.name}: {problem.detail} (mode {sh.mode})"
    assert modes == {"pass", "merge", "chase", "hold"}
    np.testing.assert_allclose(out, 0.5 * sh.q_max, atol=1e-12)


def test_ignoring_lost_states_trips_the_controllers_checks():
    """The negative control of the test above: one cycle assumed where two passed."""
    spec = load_spec("xMatePro7")
    sh = JointShaper(spec)
    ids = message_ids(4500, seed=spec.n)
    sh.reset(np.zeros(spec.n))
    chk = controller_checks(spec, np.zeros(spec.n))
    for cid, x in zip(ids, joint_scenario(spec, sh, ids)):
        out = sh.hold() if x is None else sh.shape(x)
        problem = chk.joint_motion(out, int(cid))
        if problem is not None:
            break
    assert problem is not None and problem.name == "kCommandJointAccelerationDiscontinuity"


def test_lost_states_cartesian_and_torque_pass_the_controllers_checks():
    spec = load_spec("xMatePro7")
    ids = message_ids(3000, seed=3)
    t0 = make_pose([0.4, 0.0, 0.5], [math.pi, 0, 0])
    far = make_pose([0.2, 0.3, 0.3], [2.0, 1.0, 0.5])
    sh = CartesianShaper(spec)
    sh.reset(t0)
    chk = controller_checks(spec, np.zeros(7), t0)
    last = 0
    for i, cid in enumerate(ids):
        k, last = int(cid - last), cid
        t = cid * H
        if i < 1000:
            x = make_pose([0.4 + 0.1 * (1 - math.cos(2 * t)), 0.0, 0.5],
                          [math.pi + 0.3 * (1 - math.cos(2 * t)), 0, 0])
            out = sh.shape(x, k)
        elif i < 2500:
            out = sh.shape(far, k)
        else:
            out = sh.hold(k)
        problem = chk.pose_motion(out, RobotModel.pose_error(out, chk.last_pose), int(cid))
        assert problem is None, f"{problem.name}: {problem.detail} (mode {sh.mode})"
    tq = TorqueShaper(spec)
    tq.reset()
    last = 0
    for i, cid in enumerate(ids):
        k, last = int(cid - last), cid
        out = tq.shape(np.full(7, 80.0 if (i // 300) % 2 else -80.0), k) if i < 2500 \
            else tq.hold(k)
        problem = chk.torque_command(out, int(cid))
        assert problem is None, f"{problem.name}: {problem.detail}"
    assert tq.at_rest()
    with pytest.raises(ValueError, match=r"cycles 0 must be a whole number in 1\.\."):
        sh.shape(far, 0)
    with pytest.raises(ValueError, match=r"cycles 1\.5 must be a whole number"):
        tq.shape(np.zeros(7), 1.5)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(segments=segments, model=st.sampled_from(MODELS), cutoff=st.sampled_from([1000.0, 80.0]),
       seed=st.integers(0, 2**16))
def test_any_sequence_with_lost_states_passes_the_controllers_checks(segments, model, cutoff,
                                                                     seed):
    spec = load_spec(model)
    sh = JointShaper(spec, ShapingConfig(cutoff_hz=cutoff))
    rng = np.random.default_rng(seed)
    mid, half = (spec.q_max + spec.q_min) / 2, (spec.q_max - spec.q_min) / 2
    sh.reset(mid)
    chk = controller_checks(spec, mid)
    cid = 0
    for kind, length, u in segments:
        w = rng.uniform(1.0, 8.0, spec.n)
        amp = (2.0 if kind == "fast" else 0.7) * np.minimum.reduce(
            [sh.max_velocity / w, sh.max_acceleration / w**2, sh.max_jerk / w**3])
        base, goal = sh.position, mid + 1.2 * u * half
        for i in range(length):
            k = int(rng.integers(2, 5)) if cid and rng.random() < 0.05 else 1
            cid += k
            if kind == "hold":
                out = sh.hold(k)
            elif kind == "step":
                out = sh.shape(goal, k)
            else:
                x = base + u * amp * np.sin(w * i * H)
                out = sh.shape(x + rng.normal(0, 1e-3, spec.n) if kind == "noise" else x, k)
            problem = chk.joint_motion(out, cid)
            assert problem is None, f"{problem.name}: {problem.detail} ({kind}, {sh.mode})"


# --- Cartesian ---------------------------------------------------------------------------------

def cart_limits(sh: CartesianShaper):
    return sh.max_velocity, sh.max_acceleration, sh.max_jerk


def assert_cart_safe(sh: CartesianShaper, poses) -> np.ndarray:
    for frame in ("body", "space"):
        r = pose_fd_ratios(poses, *cart_limits(sh), frame=frame)
        assert (r <= TOL).all(), f"{frame}: (translation, rotation) x (v, a, j) = {r}"
    return r


@pytest.mark.parametrize("cutoff", [1000.0, 100.0])
def test_cartesian_step_within_limits_and_converges(cutoff):
    spec = load_spec("xMatePro7")
    sh = CartesianShaper(spec, ShapingConfig(cutoff_hz=cutoff))
    t0 = make_pose([0.4, 0.0, 0.5], [math.pi, 0, 0])
    t1 = make_pose([0.1, 0.3, 0.3], [2.1, 1.2, 0.8])
    sh.reset(t0)
    poses = [t0] * 3 + [sh.shape(t1).copy() for _ in range(2500)]
    r = assert_cart_safe(sh, poses)
    assert r[:, 1].min() > 0.99  # both translation and rotation use their acceleration
    np.testing.assert_allclose(poses[-1], t1, atol=1e-12)
    assert sh.at_rest() and sh.mode == "pass"
    assert np.array_equal(sh.pose, poses[-1])


def test_cartesian_stream_passes_unchanged_and_hold_stops():
    spec = load_spec("xMate3")
    sh = CartesianShaper(spec, OFF)
    t0 = make_pose([0.4, 0.0, 0.5], [math.pi, 0, 0])
    s = np.arange(1, 5001) * H  # crosses a re-basing of the rotation sums (REBASE cycles)
    stream = [make_pose([0.4 + 0.1 * (1 - math.cos(2 * t)), 0.1 * (1 - math.cos(3 * t)), 0.5],
                        [math.pi + 0.3 * (1 - math.cos(2.5 * t)), 0.4 * (1 - math.cos(1.5 * t)),
                         0.0]) for t in s]
    sh.reset(t0)
    out = [sh.shape(t).copy() for t in stream]
    assert all(np.array_equal(a, b) for a, b in zip(out, stream))
    far = make_pose([1.5, 1.0, 1.5], [1.0, 0.5, 1.0])
    poses = [t0] * 3
    sh.reset(t0)
    poses += [sh.shape(far).copy() for _ in range(400)]
    speed = np.abs(sh.velocity)
    assert np.linalg.norm(speed[:3]) > 0.5 * sh.max_velocity[0]
    steps = 0
    while not sh.at_rest():
        poses.append(sh.hold().copy())
        steps += 1
        assert steps < 1000
    assert_cart_safe(sh, poses)


cart_segments = st.lists(
    st.tuples(st.sampled_from(["step", "flip", "stream", "fast", "hold", "noise"]),
              st.integers(20, 300), st.integers(0, 2**16)),
    min_size=2, max_size=6)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(segments=cart_segments, cutoff=st.sampled_from([1000.0, 100.0]))
def test_any_pose_sequence_stays_within_limits(segments, cutoff):
    sh = CartesianShaper(load_spec("xMatePro7"), ShapingConfig(cutoff_hz=cutoff))
    t0 = make_pose([0.4, 0.0, 0.5], [math.pi, 0, 0])
    sh.reset(t0)
    out = [t0] * 3
    for kind, length, seed in segments:
        rng = np.random.default_rng(seed)
        if kind == "hold":
            out += [sh.hold().copy() for _ in range(length)]
            continue
        base = out[-1]
        if kind == "step":
            xs = [make_pose(rng.uniform(-0.5, 0.5, 3), rng.normal(0.0, 1.5, 3))] * length
        elif kind == "flip":  # a rotation almost pi away: the direction to it is ill-defined
            axis = rng.normal(size=3)
            x = base.copy()
            x[:3, :3] = base[:3, :3] @ make_pose([0, 0, 0], (math.pi - 1e-9) * axis
                                                 / np.linalg.norm(axis))[:3, :3]
            xs = [x] * length
        else:
            w, k = rng.uniform(1.0, 6.0), (3.0 if kind == "fast" else 0.5)
            dp, dr = (d / np.linalg.norm(d) for d in rng.normal(size=(2, 3)))
            xs = []
            for i in range(length):
                u = k * 0.9 / w * math.sin(w * i * H)
                x = make_pose(base[:3, 3] + 0.5 * u * dp, [0, 0, 0])
                x[:3, :3] = base[:3, :3] @ make_pose([0, 0, 0], u * dr)[:3, :3]
                if kind == "noise":
                    x[:3, 3] += rng.normal(0.0, 1e-3, 3)
                    x[:3, :3] = x[:3, :3] @ make_pose([0, 0, 0], rng.normal(0, 1e-3, 3))[:3, :3]
                xs.append(x)
        out += [sh.shape(x).copy() for x in xs]
    assert_cart_safe(sh, out)


def test_cartesian_refuses_bad_poses():
    sh = CartesianShaper(load_spec("xMate7"))
    sh.reset(np.eye(4))
    bad = np.eye(4)
    bad[1, 3] = math.nan
    with pytest.raises(ShapingError, match=r"pose_target\[1, 3\] is nan"):
        sh.shape(bad)
    with pytest.raises(ShapingError, match=r"pose_target has shape \(3, 3\)"):
        sh.shape(np.eye(3))
    mirrored = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(ShapingError, match=r"not a rotation .*det = -1"):
        sh.shape(mirrored)


# --- torque ------------------------------------------------------------------------------------

def test_torque_is_clamped_rate_limited_and_held_to_zero():
    spec = load_spec("xMatePro7")
    sh = TorqueShaper(spec, OFF)
    sh.reset()
    wild = [np.full(7, 500.0), -np.full(7, 500.0), np.zeros(7)] * 4
    out = [np.zeros(7)] + [sh.shape(t).copy() for t in wild for _ in range(150)]
    out = np.array(out)
    assert (np.abs(out) <= 0.9 * spec.tau_max + 1e-12).all()
    assert (np.abs(out) >= 0.9 * spec.tau_max - 1e-9).any()
    rate = np.abs(np.diff(out, axis=0)) / H
    assert (rate <= 0.9 * spec.dtau_max * TOL).all() and (rate >= 0.9 * spec.dtau_max * 0.99).any()
    sh.shape(np.full(7, 20.0))
    for _ in range(100):
        sh.shape(np.full(7, 20.0))
    assert not sh.at_rest()
    held = [sh.hold().copy() for _ in range(100)]
    assert sh.at_rest() and np.array_equal(held[-1], np.zeros(7))
    assert (np.abs(np.diff(held, axis=0)) <= 0.9 * spec.dtau_max * H * TOL).all()
    with pytest.raises(ShapingError, match=r"tau\[4\] is nan"):
        sh.shape([0, 0, 0, 0, math.nan, 0, 0])


@pytest.mark.parametrize("kind", [JointShaper, CartesianShaper, TorqueShaper])
def test_every_public_attribute_of_a_shaper_reads_after_reset(kind):
    """A shaper offers only what it has: TorqueShaper once inherited velocity/acceleration
    from the position shapers without their history, and reading them raised AttributeError."""
    spec = load_spec("xMatePro7")
    sh = kind(spec)
    sh.reset(make_pose([0.4, 0.0, 0.5], [0.0, 0.0, 0.0]) if kind is CartesianShaper else
             None if kind is TorqueShaper else np.zeros(spec.n))
    names = [n for n in dir(type(sh)) if not n.startswith("_")]
    for name in names:
        getattr(sh, name)  # a property that raises fails the test here
    assert ("velocity" in names) == (kind is not TorqueShaper)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(segments=segments, model=st.sampled_from(MODELS), cutoff=st.sampled_from([1000.0, 80.0]),
       seed=st.integers(0, 2**16))
def test_fast_pass_decides_as_the_numpy_path(segments, model, cutoff, seed):
    """JointShaper's float fast path (PassStream) must send exactly what the general path
    sends, cycle by cycle, through steps, holds, lost cycles, near-limit runs and reads."""
    import rci_driver.shaping.joint as shaping  # where JointShaper reads FAST_PASS

    spec = load_spec(model)
    cfg = ShapingConfig(cutoff_hz=cutoff)
    fast, slow = JointShaper(spec, cfg), JointShaper(spec, cfg)
    rng = np.random.default_rng(seed)
    mid, half = (spec.q_max + spec.q_min) / 2, (spec.q_max - spec.q_min) / 2
    q = mid + 0.3 * half
    fast.reset(q)
    slow.reset(q)
    last = q

    def both(call, *args):
        a = getattr(fast, call)(*args).copy()
        shaping.FAST_PASS = False
        try:
            b = getattr(slow, call)(*args).copy()
        finally:
            shaping.FAST_PASS = True
        np.testing.assert_array_equal(a, b)
        assert fast.mode == slow.mode
        return a

    for kind, length, u in segments:
        if kind == "hold":
            for _ in range(length):
                last = both("hold")
            continue
        w = rng.uniform(1.0, 8.0, spec.n)
        amp = 0.7 * np.minimum.reduce([fast.max_velocity / w, fast.max_acceleration / w**2,
                                       fast.max_jerk / w**3])
        for k in range(length):
            if kind == "step":
                x = mid + 1.2 * u * half  # may lie beyond the soft limits
            else:
                x = last + u * amp * np.sin(w * k * H) * (3.0 if kind == "fast" else 1.0)
                if kind == "noise":
                    x = x + rng.normal(0.0, 1e-3, spec.n)
            cycles = int(rng.choice([2, 3, 7])) if rng.random() < 0.03 else 1
            out = both("shape", list(x) if k % 2 else x, cycles)
            if rng.random() < 0.02:  # readers in the middle of a fast run see the same state
                np.testing.assert_array_equal(fast.position, slow.position)
                np.testing.assert_array_equal(fast.velocity, slow.velocity)
                assert fast.at_rest() == slow.at_rest()
        last = out
    with pytest.raises(ShapingError, match=r"q_target\[1\]"):
        bad = np.array(last)
        bad[1] = np.nan
        fast.shape(bad)


@pytest.mark.parametrize("model", MODELS)
def test_a_proposal_accepted_is_what_shape_sends_and_anything_between_voids_it(model):
    """The loop shapes a cycle ahead with propose() and keeps it with accept() once it is
    sent; a shaper used so must send exactly what shape() sends. Whatever else is done to the
    shaper between the two (a shape, a hold, a reader) voids the proposal: accepting a stale
    one would record a command that was not sent."""
    spec = load_spec(model)
    ahead, now = JointShaper(spec), JointShaper(spec)
    rng = np.random.default_rng(7)
    q0 = (spec.q_min + spec.q_max) / 2
    ahead.reset(q0)
    now.reset(q0)
    targets = smooth_stream(now, q0, 801, 0.5)
    targets[150:] += 0.02  # a jump in the stream: chase, merge, then the steady pass again
    accepted = voided = 0
    for k, x in enumerate(targets[:-1]):
        b = now.shape(x).copy()
        p = ahead.propose(x)
        if p is not None and rng.random() < 0.1:  # something else comes first
            reader = ("position", "velocity", "acceleration")[rng.integers(3)]
            getattr(ahead, reader)
            assert ahead.proposal is None
            voided += 1
            p = None
        if p is None:
            a = ahead.shape(x).copy()
        else:
            assert ahead.proposal is p
            a = np.array(p)
            ahead.accept()
            assert ahead.proposal is None
            accepted += 1
        np.testing.assert_array_equal(a, b, err_msg=f"cycle {k}")
        assert ahead.mode == now.mode
    assert accepted > 250 and voided > 20
    assert ahead.propose(targets[-1]) is not None
    ahead.hold()
    assert ahead.proposal is None
    assert ahead.propose(np.full(spec.n, np.nan)) is None  # the general path names it


def test_a_smooth_stream_runs_on_the_fast_pass():
    spec = load_spec("xMatePro7")
    sh = JointShaper(spec)
    q0 = np.zeros(spec.n)
    drive(sh, q0, smooth_stream(sh, q0, 200, 0.5))
    assert sh.mode == "pass" and sh._fast.rows is not None  # the float path carried it
    rows = sh._fast.rows
    x = smooth_stream(sh, q0, 204, 0.5)[201:]  # t = 202, 203, 204 (201 lost)
    for cycles, target in zip((2, 1, 1), x):  # a lost state and the two cycles after it
        sh.shape(target, cycles)
        assert sh.mode == "pass" and sh._fast.rows is rows, cycles  # in floats as well
    assert (sh._k0, sh._k1, sh._k2) == (1, 1, 1)  # the lost cycle has left the stencils
    sh.hold()
    assert sh._fast.rows is None  # and handed its state back to the general path


def drop_some(spec, sh, targets, seed: int):
    """Shape `targets`, but let the controller drop single commands now and then (late ones:
    it keeps only the answer to its newest state). Its checks over what it executed, and the
    executed (ids, commands)."""
    rng = np.random.default_rng(seed)
    q0 = np.asarray(targets[0], dtype=float)
    sh.reset(q0)
    chk = controller_checks(spec, q0)
    dropped = False
    ids, sent = [], []
    for cid, x in enumerate(targets, 1):
        out = sh.shape(x)
        if not dropped and rng.random() < 0.05:
            dropped = True
            continue
        dropped = False
        problem = chk.joint_motion(out, cid)
        if problem is not None:
            return problem, None
        ids.append(cid)
        sent.append(out.copy())
    return None, (np.array(ids) * H, np.array(sent))


@pytest.mark.parametrize("model", ["xMatePro7", "xMate3"])
def test_a_dropped_command_cannot_trip_the_jerk_check(model):
    """The controller's jerk is the divided difference over the intervals it spans, so the
    samples of a time-optimal S-curve pass with commands missing; da / (mean of the last two
    dt) would read up to 4/3 of the true jerk there (negative control)."""
    spec = load_spec(model)
    q0 = 0.3 * spec.q_min
    steps = [q0] * 5 + [0.3 * spec.q_max] * 1500 + [q0] * 1500  # time-optimal chases
    worst = 0.0
    for seed in range(3):
        problem, (t, q) = drop_some(spec, JointShaper(spec, OFF), steps, seed)
        assert problem is None
        v = np.diff(q, axis=0) / np.diff(t)[:, None]
        a = np.diff(v, axis=0) / ((t[2:] - t[:-2]) / 2)[:, None]
        j_mean2 = np.diff(a, axis=0) / ((t[3:] - t[1:-2]) / 2)[:, None]
        worst = max(worst, float((np.abs(j_mean2) / (0.9 * spec.dddq_max)).max()))
    assert worst > 1.0  # the other estimator would have tripped
