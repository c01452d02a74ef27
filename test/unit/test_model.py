"""rci_driver.kinematics against independent computations (numpy DH, finite differences, energy)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rci_driver.kinematics import IKError, RobotModel
from rci_driver.spec import MODELS, load_spec

pytestmark = pytest.mark.unit  # the fast tier: no sockets, no processes

SEVEN = [m for m in MODELS if load_spec(m).n == 7]
SIX = [m for m in MODELS if load_spec(m).n == 6]
G = 9.81


@pytest.fixture(scope="module", params=MODELS)
def robot(request) -> RobotModel:
    return RobotModel(load_spec(request.param))


@pytest.fixture(autouse=True)
def _reset(request):
    """Every test starts from the default TCP and no load (module-scoped models are shared)."""
    yield
    if "robot" in request.fixturenames:
        r = request.getfixturevalue("robot")
        r.set_tcp(np.eye(4))
        r.set_load(0.0, np.zeros(3), np.zeros((3, 3)))


# -- independent numpy kinematics --------------------------------------------------------------


def rz(t):
    c, s = math.cos(t), math.sin(t)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def rx(t):
    c, s = math.cos(t), math.sin(t)
    T = np.eye(4)
    T[1:3, 1:3] = [[c, -s], [s, c]]
    return T


def tz(d):
    T = np.eye(4)
    T[2, 3] = d
    return T


def tx(a):
    T = np.eye(4)
    T[0, 3] = a
    return T


def dh_chain(spec, q):
    """DH frames 0..n: frames[i] = T_1 ... T_i,
    T_i = Rz(theta_i + q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)."""
    frames = [np.eye(4)]
    for i in range(spec.n):
        Ti = (rz(spec.dh_theta[i] + q[i]) @ tz(spec.dh_d[i]) @ tx(spec.dh_a[i])
              @ rx(spec.dh_alpha[i]))
        frames.append(frames[-1] @ Ti)
    return frames


def body_frames(spec, q):
    """Frame of body i: DH frame i-1 turned by Rz(q_i) (theta_i sits in the next placement)."""
    f = dh_chain(spec, q)
    return [f[i] @ rz(q[i]) for i in range(spec.n)]


def potential(spec, q, load=None):
    V = 0.0
    for B, link in zip(body_frames(spec, q), spec.links):
        V += link.mass * G * (B[:3, :3] @ link.com + B[:3, 3])[2]
    if load is not None:
        m, com = load
        F = dh_chain(spec, q)[-1]
        V += m * G * (F[:3, :3] @ com + F[:3, 3])[2]
    return V


def rot_log(R):
    """Rotation vector of R (axis * angle), numpy only."""
    c = max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))
    ang = math.acos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if ang < 1e-12:
        return v / 2.0
    return v * ang / (2.0 * math.sin(ang))


def random_q(spec, rng, margin=0.9):
    return rng.uniform(spec.q_min * margin, spec.q_max * margin)


def tool(offset=(0.01, -0.02, 0.12), rpy_z=0.4):
    T = rz(rpy_z) @ rx(0.3)
    T[:3, 3] = offset
    return T


# -- kinematics --------------------------------------------------------------------------------


def test_pinocchio_limits_from_spec(robot):
    m, s = robot.pin_model, robot.spec
    assert m.nq == robot.n == s.n
    np.testing.assert_allclose(m.lowerPositionLimit, s.q_min)
    np.testing.assert_allclose(m.upperPositionLimit, s.q_max)
    np.testing.assert_allclose(m.velocityLimit, s.dq_max)
    np.testing.assert_allclose(m.effortLimit, s.tau_max)
    np.testing.assert_allclose(m.gravity.linear, [0.0, 0.0, -G])


def test_fk_at_zero_is_dh_product(robot):
    q = np.zeros(robot.n)
    expected = dh_chain(robot.spec, q)[-1]
    np.testing.assert_allclose(robot.fk(q), expected, atol=1e-12)
    np.testing.assert_allclose(robot.flange_pose(q), expected, atol=1e-12)
    # the DH table in config/robots: the zero pose points up (Pro) or elbow forward (xMate3/7)
    s = robot.spec
    np.testing.assert_allclose(expected[:3, 3], [s.dh_a.sum(), 0.0, s.dh_d.sum()], atol=1e-12)


def test_fk_random_is_dh_product(robot):
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = random_q(robot.spec, rng, 1.0)
        np.testing.assert_allclose(robot.fk(q), dh_chain(robot.spec, q)[-1], atol=1e-12)


def test_tcp_moves_fk_by_tool_offset(robot):
    rng = np.random.default_rng(2)
    q = random_q(robot.spec, rng)
    flange = robot.flange_pose(q)
    np.testing.assert_allclose(robot.fk(q), flange)
    T_tool = tool()
    robot.set_tcp(T_tool)
    T = robot.fk(q)
    np.testing.assert_allclose(T, flange @ T_tool, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3] - flange[:3, 3], flange[:3, :3] @ T_tool[:3, 3], atol=1e-12)
    np.testing.assert_allclose(robot.flange_pose(q), flange)  # flange is unaffected
    robot.set_tcp(np.eye(4))
    np.testing.assert_allclose(robot.fk(q), flange)
    bad = np.eye(4)
    bad[3, 0] = 1.0
    with pytest.raises(ValueError, match="flange_T_tcp: pose bottom row"):
        robot.set_tcp(bad)


def test_jacobian_matches_finite_differences(robot):
    rng = np.random.default_rng(3)
    robot.set_tcp(tool())
    h = 1e-6
    for _ in range(5):
        q = random_q(robot.spec, rng)
        J = robot.jacobian(q)
        assert J.shape == (6, robot.n)
        fd = np.empty((6, robot.n))
        for j in range(robot.n):
            dq = np.zeros(robot.n)
            dq[j] = h
            Tp, Tm = robot.fk(q + dq), robot.fk(q - dq)
            fd[:3, j] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            fd[3:, j] = rot_log(Tp[:3, :3] @ Tm[:3, :3].T) / (2 * h)
        np.testing.assert_allclose(J[:3], fd[:3], atol=1e-7)
        np.testing.assert_allclose(J[3:], fd[3:], atol=1e-7)
        T2, J2 = robot.fk_and_jacobian(q)
        np.testing.assert_allclose(T2, robot.fk(q), atol=1e-14)
        np.testing.assert_allclose(J2, J, atol=1e-14)


def test_pose_error_definition(robot):
    rng = np.random.default_rng(4)
    Ta, Tb = robot.fk(random_q(robot.spec, rng)), robot.fk(random_q(robot.spec, rng))
    e = robot.pose_error(Ta, Tb)
    np.testing.assert_allclose(e[:3], Ta[:3, 3] - Tb[:3, 3])
    np.testing.assert_allclose(e[3:], rot_log(Ta[:3, :3] @ Tb[:3, :3].T), atol=1e-10)
    np.testing.assert_allclose(robot.pose_error(Ta, Ta), np.zeros(6), atol=1e-12)


def test_bad_q_shape_is_rejected(robot):
    with pytest.raises(ValueError, match=f"q must have {robot.n} values"):
        robot.fk(np.zeros(robot.n + 1))


# -- inverse kinematics ------------------------------------------------------------------------


def assert_reaches(robot, q, T, tol=1e-6):
    e = robot.pose_error(T, robot.fk(q))
    assert np.linalg.norm(e[:3]) < tol, e
    assert np.linalg.norm(e[3:]) < tol, e
    assert np.all(q >= robot.spec.q_min) and np.all(q <= robot.spec.q_max)


def test_ik_round_trip_near_seed(robot):
    rng = np.random.default_rng(5)
    robot.set_tcp(tool())
    for _ in range(25):
        q_true = random_q(robot.spec, rng)
        T = robot.fk(q_true)
        seed = np.clip(q_true + rng.normal(0.0, 0.1, robot.n), robot.spec.q_min, robot.spec.q_max)
        q = robot.ik(T, seed)
        assert_reaches(robot, q, T)
        # nearest to the seed: no farther than the configuration the pose came from
        assert np.linalg.norm(q - seed) <= np.linalg.norm(q_true - seed) + 1e-4


def test_ik_round_trip_far_seed(robot):
    rng = np.random.default_rng(6)
    for _ in range(10):
        T = robot.fk(random_q(robot.spec, rng))
        assert_reaches(robot, robot.ik(T, np.zeros(robot.n)), T)


@pytest.mark.parametrize("model", SIX)
def test_ik_six_joint_prefers_the_seed_branch(model):
    """Seeding on one IK branch returns that branch, not another solution of the same pose."""
    r = RobotModel(load_spec(model))
    q_true = np.array([0.4, -0.6, 0.9, 0.5, -0.8, 1.0])
    T = r.fk(q_true)
    np.testing.assert_allclose(r.ik(T, q_true + 0.05), q_true, atol=1e-6)
    # a wrist-flip seed (q4 + pi, -q5, q6 + pi) is another exact solution
    flip = q_true + [0, 0, 0, -math.pi, 0, math.pi]
    flip[4] = -q_true[4]
    assert_reaches(r, flip, T, tol=1e-9)
    np.testing.assert_allclose(r.ik(T, flip + 0.05), flip, atol=1e-6)


@pytest.mark.parametrize("model", SEVEN)
def test_ik_with_elbow_angle(model):
    r = RobotModel(load_spec(model))
    rng = np.random.default_rng(7)
    for _ in range(15):
        q_true = random_q(r.spec, rng, 0.8)
        T = r.fk(q_true)
        psi = math.remainder(r.elbow_angle(q_true) + rng.uniform(-0.5, 0.5), 2 * math.pi)
        q = r.ik(T, q_true, psi=psi)
        assert_reaches(r, q, T)
        assert abs(math.remainder(r.elbow_angle(q) - psi, 2 * math.pi)) < 1e-6


def test_ik_unreachable_says_why(robot):
    T = np.eye(4)
    T[:3, 3] = [3.0, 0.0, 0.5]
    pattern = r"unreachable.*reaches [0-9.]+ m; residual: position at least [0-9.e+-]+ m"
    with pytest.raises(IKError, match=pattern):
        robot.ik(T, np.zeros(robot.n), max_iter=20)


def test_ik_limits_block_says_why(robot):
    q = np.zeros(robot.n)
    q[1], q[3 if robot.n == 7 else 2] = 2.4, 0.3  # joint 2 beyond its 120 degree limit
    with pytest.raises(IKError, match=r"joint limits block the solution .*joint\(s\) \[.*2.*\]"):
        robot.ik(robot.fk(q), np.zeros(robot.n), max_iter=30)


@pytest.mark.parametrize("model", SIX)
def test_closed_form_branches(model):
    """The 6-joint closed-form seeds are exact solutions, and include the one we came from."""
    r = RobotModel(load_spec(model))
    rng = np.random.default_rng(15)
    qs = [random_q(r.spec, rng, 1.0) for _ in range(30)]
    qs.append(np.array([0.3, -0.4, 0.5, 0.7, 0.0, 0.2]))  # wrist singular
    for q_true in qs:
        T = r.flange_pose(q_true)
        exact, _ = r._ik.analytic_6(T, q_true)
        assert exact, q_true
        for q in exact:
            assert np.abs(r.pose_error(T, r.flange_pose(q))).max() < 1e-9
            assert np.all(q >= r.spec.q_min) and np.all(q <= r.spec.q_max)
        if abs(q_true[4]) > 1e-3:
            np.testing.assert_allclose(exact[0], q_true, atol=1e-9)


def test_ik_rejects_bad_input(robot):
    T = robot.fk(np.full(robot.n, 0.2))
    bad = T.copy()
    bad[:3, 0] *= 1.01
    with pytest.raises(ValueError, match="IK target: pose rotation column norms"):
        robot.ik(bad, np.zeros(robot.n))
    with pytest.raises(ValueError, match="q_seed"):
        robot.ik(T, np.zeros(robot.n - 1))
    if robot.n == 6:
        with pytest.raises(ValueError, match="psi .* only applies to 7-joint"):
            robot.ik(T, np.zeros(6), psi=0.3)
    with pytest.raises(IKError):  # IKError is a ValueError and is what callers catch
        raise IKError("x")
    assert issubclass(IKError, ValueError)


# -- elbow angle -------------------------------------------------------------------------------


def elbow_independent(spec, q):
    """psi from the definition, with numpy DH points and projected vectors (not atan2 of Y, X)."""
    f = dh_chain(spec, q)
    S, E, W = f[1][:3, 3], f[3][:3, 3], f[5][:3, 3]
    u = (W - S) / np.linalg.norm(W - S)
    ref = np.array([0.0, 0.0, 1.0])
    if np.linalg.norm(np.cross(u, ref)) < 1e-9:
        ref = np.array([1.0, 0.0, 0.0])
    r = ref - (ref @ u) * u
    e = (E - S) - ((E - S) @ u) * u
    r, e = r / np.linalg.norm(r), e / np.linalg.norm(e)
    ang = math.acos(max(-1.0, min(1.0, r @ e)))
    return ang if np.cross(r, e) @ u >= 0 else -ang


@pytest.mark.parametrize("model", SEVEN)
def test_elbow_angle_definition(model):
    r = RobotModel(load_spec(model))
    s = r.spec
    rng = np.random.default_rng(8)
    for _ in range(20):
        q = random_q(s, rng)
        assert abs(math.remainder(r.elbow_angle(q) - elbow_independent(s, q), 2 * math.pi)) < 1e-9
    # points: S on the base z axis at d1; W fixed by the flange pose
    q = random_q(s, rng)
    f = dh_chain(s, q)
    np.testing.assert_allclose(f[1][:3, 3], [0.0, 0.0, s.dh_d[0]], atol=1e-12)
    F = r.flange_pose(q)
    np.testing.assert_allclose(f[5][:3, 3], F[:3, 3] - s.dh_d[6] * F[:3, 2], atol=1e-12)


@pytest.mark.parametrize("model", SEVEN)
def test_elbow_angle_behaves(model):
    r = RobotModel(load_spec(model))
    # zero-configuration family: the arm in the vertical x-z plane, elbow bent one way or the other
    for q1 in (0.0, 0.7, -2.0):
        up = np.array([q1, 0.5, 0.0, 1.0, 0.0, 0.3, 0.0])
        down = np.array([q1, 0.5, 0.0, -1.0, 0.0, 0.3, 0.0])
        assert abs(r.elbow_angle(up)) < 1e-9  # elbow on the +z side of S->W
        assert abs(abs(r.elbow_angle(down)) - math.pi) < 1e-9
    assert r.elbow_angle(np.zeros(7)) == 0.0  # stretched: undefined, reported as 0
    # joint 1 turns the whole arm about base z: psi does not change
    q = np.array([0.0, 0.6, 0.4, 1.1, -0.3, 0.5, 0.2])
    for q1 in (0.5, -1.5):
        assert abs(r.elbow_angle(q + [q1, 0, 0, 0, 0, 0, 0]) - r.elbow_angle(q)) < 1e-9
    # joint 3 rotates the elbow plane, monotonically for small steps, right-handed about S->W
    psis = [r.elbow_angle(q + [0, 0, d, 0, 0, 0, 0]) for d in (-0.2, -0.1, 0.0, 0.1, 0.2)]
    assert np.all(np.diff(psis) > 0.02), psis
    # true self-motion (joints moved in the null space of the pose Jacobian) changes psi
    psi0, grad = r.elbow_gradient(q)
    J = r.jacobian(q)
    null = np.linalg.svd(J)[2][-1]
    assert abs(grad @ null) > 0.1
    h = 1e-6
    fd = np.array([(r.elbow_angle(q + h * e) - r.elbow_angle(q - h * e)) / (2 * h)
                   for e in np.eye(7)])
    np.testing.assert_allclose(grad, fd, atol=1e-6)
    assert psi0 == pytest.approx(r.elbow_angle(q))


@pytest.mark.parametrize("model", SIX)
def test_elbow_angle_zero_for_six_joints(model):
    r = RobotModel(load_spec(model))
    assert r.elbow_angle(np.full(6, 0.3)) == 0.0


# -- dynamics ----------------------------------------------------------------------------------


def test_gravity_is_gradient_of_potential(robot):
    rng = np.random.default_rng(9)
    h = 1e-6
    for _ in range(5):
        q = random_q(robot.spec, rng)
        fd = np.array([(potential(robot.spec, q + h * e) - potential(robot.spec, q - h * e))
                       / (2 * h) for e in np.eye(robot.n)])
        np.testing.assert_allclose(robot.gravity(q), fd, atol=1e-6)
        tot, inert, cor, grav = robot.inverse_dynamics(q, np.zeros(robot.n), np.zeros(robot.n))
        np.testing.assert_allclose(grav, fd, atol=1e-6)
        np.testing.assert_allclose(tot, grav, atol=1e-12)
        np.testing.assert_allclose(inert, 0.0, atol=1e-12)
        np.testing.assert_allclose(cor, 0.0, atol=1e-12)


def test_mass_matrix_rnea_columns_crba_spd(robot):
    rng = np.random.default_rng(10)
    z = np.zeros(robot.n)
    for _ in range(5):
        q = random_q(robot.spec, rng)
        g = robot.gravity(q)
        cols = np.column_stack([robot.inverse_dynamics(q, z, e)[0] - g for e in np.eye(robot.n)])
        M = robot.mass_matrix(q)
        np.testing.assert_allclose(M, cols, atol=1e-10)
        np.testing.assert_allclose(M, M.T, atol=1e-14)
        assert np.linalg.eigvalsh(M).min() > 0.0


def test_inverse_dynamics_split_and_energy(robot):
    """total = M ddq + C dq + g, and d/dt(kinetic energy) = dq . (tau - g) along a trajectory."""
    rng = np.random.default_rng(11)
    n = robot.n
    q0, amp = random_q(robot.spec, rng, 0.6), rng.uniform(0.2, 0.6, n)
    w, ph = rng.uniform(1.0, 3.0, n), rng.uniform(0, 2 * math.pi, n)

    def traj(t):
        return (q0 + amp * np.sin(w * t + ph), amp * w * np.cos(w * t + ph),
                -amp * w * w * np.sin(w * t + ph))

    def kinetic(t):
        q, dq, _ = traj(t)
        return 0.5 * dq @ robot.mass_matrix(q) @ dq

    h = 1e-5
    for t in np.linspace(0.0, 0.5, 6):
        q, dq, ddq = traj(t)
        tot, inert, cor, grav = robot.inverse_dynamics(q, dq, ddq)
        np.testing.assert_allclose(tot, inert + cor + grav, atol=1e-10)
        np.testing.assert_allclose(inert, robot.mass_matrix(q) @ ddq, atol=1e-10)
        np.testing.assert_allclose(grav, robot.gravity(q), atol=1e-12)
        np.testing.assert_allclose(cor + grav, robot.nonlinear_effects(q, dq), atol=1e-10)
        dke = (kinetic(t + h) - kinetic(t - h)) / (2 * h)
        assert dke == pytest.approx(dq @ (tot - grav), rel=1e-6, abs=1e-7)
        # the Coriolis/centrifugal part is quadratic in dq
        np.testing.assert_allclose(robot.inverse_dynamics(q, 2 * dq, ddq)[2], 4 * cor, atol=1e-9)


def test_the_one_pass_calls_give_what_the_separate_ones_give(robot):
    """fk_and_elbow, elbow_angle_placed after fk_and_jacobian and torque_and_gravity (the
    simulator's cycle) are the same numbers, to the bit, as fk, elbow_angle and
    inverse_dynamics' total and gravity: fewer passes, not another computation."""
    rng = np.random.default_rng(12)
    n = robot.n
    robot.set_tcp(tool())
    robot.set_load(1.5, np.array([0.01, 0.0, 0.05]), np.diag([0.01, 0.01, 0.005]))
    for _ in range(5):
        q, dq, ddq = random_q(robot.spec, rng), rng.uniform(-1, 1, n), rng.uniform(-5, 5, n)
        T, psi = robot.fk_and_elbow(q)
        assert np.array_equal(T, robot.fk(q)) and psi == robot.elbow_angle(q)
        T, J = robot.fk_and_jacobian(q)
        assert robot.elbow_angle_placed() == robot.elbow_angle(q)
        tau, g = robot.torque_and_gravity(q, dq, ddq)
        total, _, _, gravity = robot.inverse_dynamics(q, dq, ddq)
        assert np.array_equal(tau, total) and np.array_equal(g, gravity)
        if n == 7:
            assert psi != 0.0  # a 7-joint arm's elbow angle was computed, not defaulted


def test_load_changes_gravity_by_weight_times_lever(robot):
    """Joint 2's axis is horizontal through the shoulder: the extra torque is m g times the load's
    horizontal distance from that axis."""
    s = robot.spec
    rng = np.random.default_rng(12)
    mass, com = 2.5, np.array([0.02, -0.03, 0.08])
    for _ in range(4):
        q = random_q(s, rng, 0.7)
        q[0] = 0.0  # joint 2 axis along base y
        g0 = robot.gravity(q)
        robot.set_load(mass, com, np.diag([0.01, 0.02, 0.03]))
        dg = robot.gravity(q) - g0
        robot.set_load(0.0, np.zeros(3), np.zeros(9))
        np.testing.assert_allclose(robot.gravity(q), g0, atol=1e-12)  # mass 0 removes it
        f = dh_chain(s, q)
        axis2, S = f[1][:3, 2], f[1][:3, 3]
        np.testing.assert_allclose(abs(axis2), [0.0, 1.0, 0.0], atol=1e-12)
        p = f[-1][:3, :3] @ com + f[-1][:3, 3]
        lever = p[0] - S[0]
        assert abs(dg[1]) == pytest.approx(mass * G * abs(lever), rel=1e-9, abs=1e-12)
        # sign: g = dV/dq, V = m g z; z changes by (axis x (p - S))_z per unit q2
        assert dg[1] == pytest.approx(mass * G * np.cross(axis2, p - S)[2], rel=1e-9, abs=1e-12)
        # the whole load term against the potential with the load
        h = 1e-6
        fd = np.array([(potential(s, q + h * e, (mass, com)) - potential(s, q - h * e, (mass, com)))
                       / (2 * h) for e in np.eye(s.n)])
        np.testing.assert_allclose(dg + g0, fd, atol=1e-6)


def test_load_inertia_about_last_axis(robot):
    q = np.full(robot.n, 0.3)
    M0 = robot.mass_matrix(q)
    mass, com, inertia = 1.5, np.array([0.03, 0.04, 0.1]), np.diag([0.01, 0.02, 0.05])
    robot.set_load(mass, com, inertia.ravel())
    dM = robot.mass_matrix(q)[-1, -1] - M0[-1, -1]
    assert dM == pytest.approx(inertia[2, 2] + mass * (com[0] ** 2 + com[1] ** 2), rel=1e-12)
    with pytest.raises(ValueError, match="load mass"):
        robot.set_load(-1.0, com, inertia)
    with pytest.raises(ValueError, match="symmetric"):
        robot.set_load(1.0, com, [[1, 2, 0], [0, 1, 0], [0, 0, 1]])
    with pytest.raises(ValueError, match="com must be 3"):
        robot.set_load(1.0, [0.0, 0.0], inertia)


def test_forward_dynamics_inverts_inverse_dynamics(robot):
    rng = np.random.default_rng(13)
    robot.set_tcp(tool())
    robot.set_load(1.0, np.array([0.0, 0.01, 0.05]), np.diag([0.002, 0.002, 0.001]))
    for _ in range(5):
        q = random_q(robot.spec, rng)
        dq, ddq = rng.normal(0, 1.0, robot.n), rng.normal(0, 2.0, robot.n)
        tau = robot.inverse_dynamics(q, dq, ddq)[0]
        np.testing.assert_allclose(robot.forward_dynamics(q, dq, tau), ddq, atol=1e-8)
        # a wrench at the TCP (base axes): tau + J^T f is what the joints see
        f = rng.normal(0, 10.0, 6)
        J = robot.jacobian(q)
        np.testing.assert_allclose(robot.forward_dynamics(q, dq, tau - J.T @ f, f), ddq, atol=1e-8)


def test_forward_dynamics_external_wrench_against_pinocchio_fext(robot):
    """Cross-check the TCP wrench mapping with Pinocchio's own per-joint external forces."""
    import pinocchio as pin

    robot.set_tcp(tool())
    rng = np.random.default_rng(14)
    q, dq, tau = random_q(robot.spec, rng), rng.normal(0, 1, robot.n), rng.normal(0, 5, robot.n)
    f = np.array([5.0, -3.0, 8.0, 0.4, 0.2, -0.6])
    p = robot.fk(q)[:3, 3]
    m, d = robot.pin_model, robot.pin_data
    pin.forwardKinematics(m, d, q)
    world = pin.Force(f[:3], f[3:] + np.cross(p, f[:3]))  # same wrench about the base origin
    fext = [pin.Force.Zero() for _ in range(m.njoints)]
    fext[-1] = d.oMi[m.njoints - 1].actInv(world)
    expected = pin.aba(m, d, q, dq, tau, pin.StdVec_Force(fext))
    np.testing.assert_allclose(robot.forward_dynamics(q, dq, tau, f), expected, atol=1e-9)
    with pytest.raises(ValueError, match="f_ext_base must be a 6-vector"):
        robot.forward_dynamics(q, dq, tau, np.zeros(3))


def test_listeners_hear_each_tool_and_payload_change_and_no_refused_one():
    """robot_description follows the tool and payload by these calls, not by polling."""
    robot = RobotModel(load_spec("xMatePro7"))
    heard = []
    robot.on_change.append(lambda: heard.append((robot.flange_T_tcp, robot.load)))
    robot.set_tcp(tool())
    assert len(heard) == 1 and np.allclose(heard[0][0], tool())
    with pytest.raises(ValueError, match="flange_T_tcp"):
        robot.set_tcp(np.full((4, 4), np.nan))
    robot.set_load(1.5, np.array([0.0, 0.0, 0.05]), np.eye(3) * 1e-3)
    assert len(heard) == 2 and heard[1][1][0] == 1.5
    with pytest.raises(ValueError, match="mass"):
        robot.set_load(-1.0, np.zeros(3), np.eye(3))
    assert len(heard) == 2
