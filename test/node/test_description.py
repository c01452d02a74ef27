"""The generated URDF (rci_driver.description) against our model, the simulator and a URDF parser.

Three independent readings of the same text: Pinocchio's URDF parser (urdfdom, as
robot_state_publisher and MoveIt read it), urdf_parser_py with the chain composed here in numpy,
and the simulated controller's own toolTobase pose over the real RCI link.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest
from helpers import connect_robot, poll_until
from urdf_parser_py.urdf import URDF

from rci_driver.client.robot import Robot
from rci_driver.description import frame_names, joint_names, urdf
from rci_driver.kinematics import RobotModel
from rci_driver.sim import SimProcess
from rci_driver.spec import MODELS, load_spec

N_CONFIGS = 1000
TOL = 1e-9
PREFIX = "left_"
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def random_tool(rng) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = pin.exp3(rng.normal(size=3))
    T[:3, 3] = rng.uniform(-0.15, 0.15, 3) + (0.0, 0.0, 0.1)
    return T


def random_load(rng, spec):
    A = rng.normal(size=(3, 3)) * 0.05
    return (float(rng.uniform(0.2, spec.payload_max)), rng.uniform(-0.05, 0.05, 3) + (0, 0, 0.05),
            A @ A.T + 1e-3 * np.eye(3))


def configs(spec, rng, k: int = N_CONFIGS) -> np.ndarray:
    return rng.uniform(spec.q_min, spec.q_max, size=(k, spec.n))


@pytest.fixture(params=MODELS)
def model(request) -> str:
    return request.param


def test_pinocchio_from_urdf_equals_our_model(model):
    """FK of every link, the flange and the TCP, the TCP Jacobian, and (with a payload) the
    inverse dynamics: identical to rci_driver.kinematics to 1e-9 over 1000 random configurations."""
    spec = load_spec(model)
    rng = np.random.default_rng(13)
    ours = RobotModel(spec)
    ours.set_tcp(random_tool(rng))
    ours.set_load(*random_load(rng, spec))
    text = urdf(spec, PREFIX, ours.flange_T_tcp, ours.load)
    pm = pin.buildModelFromXML(text)
    pd = pm.createData()
    assert pm.nq == spec.n
    assert list(pm.names)[1:] == joint_names(spec.n, PREFIX)
    np.testing.assert_array_equal(pm.lowerPositionLimit, spec.q_min)
    np.testing.assert_array_equal(pm.upperPositionLimit, spec.q_max)
    np.testing.assert_array_equal(pm.velocityLimit, spec.dq_max)
    np.testing.assert_array_equal(pm.effortLimit, spec.tau_max)
    names = frame_names(spec.n, PREFIX)
    theirs = [pm.getFrameId(f) for f in names[1:]]
    mine = [ours.pin_model.getFrameId(f) for f in
            [f"link{i + 1}" for i in range(spec.n)] + ["flange", "tcp"]]
    worst = {"pose": 0.0, "jacobian": 0.0, "rnea": 0.0}
    for q in configs(spec, rng):
        pin.computeJointJacobians(pm, pd, q)
        pin.updateFramePlacements(pm, pd)
        pin.forwardKinematics(ours.pin_model, ours.pin_data, q)
        pin.updateFramePlacements(ours.pin_model, ours.pin_data)
        for a, b in zip(theirs, mine, strict=True):
            err = np.abs(pd.oMf[a].homogeneous - ours.pin_data.oMf[b].homogeneous).max()
            worst["pose"] = max(worst["pose"], err)
        J = pin.getFrameJacobian(pm, pd, theirs[-1], LWA)
        worst["jacobian"] = max(worst["jacobian"], np.abs(J - ours.jacobian(q)).max())
        dq, ddq = rng.normal(size=spec.n), rng.normal(size=spec.n)
        tau = pin.rnea(pm, pd, q, dq, ddq)
        worst["rnea"] = max(worst["rnea"], np.abs(tau - ours.inverse_dynamics(q, dq, ddq)[0]).max())
    assert max(worst.values()) < TOL, worst


def _rpy(r, p, y) -> np.ndarray:
    return pin.rpy.rpyToMatrix(r, p, y)


def _origin(o) -> np.ndarray:
    T = np.eye(4)
    if o is not None:
        T[:3, :3] = _rpy(*(o.rpy or (0.0, 0.0, 0.0)))
        T[:3, 3] = o.xyz or (0.0, 0.0, 0.0)
    return T


def _rz(t: float) -> np.ndarray:
    T = np.eye(4)
    T[:2, :2] = [[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]]
    return T


def test_urdf_parser_py_reads_it_and_its_chain_is_our_model(model):
    """urdf_parser_py: names, types, limits, inertials as in config/robots; the chain composed in
    numpy from the parsed origins and axes gives our TCP pose (1e-9, 1000 configurations)."""
    spec = load_spec(model)
    rng = np.random.default_rng(7)
    ours = RobotModel(spec)
    ours.set_tcp(random_tool(rng))
    robot = URDF.from_xml_string(urdf(spec, PREFIX, ours.flange_T_tcp).encode())
    assert robot.name == model
    assert robot.get_root() == f"{PREFIX}base_link"
    assert [ln.name for ln in robot.links] == frame_names(spec.n, PREFIX)
    moving = [j for j in robot.joints if j.type != "fixed"]
    assert [j.name for j in moving] == joint_names(spec.n, PREFIX)
    assert all(j.type == "revolute" and list(j.axis) == [0, 0, 1] for j in moving)
    for i, j in enumerate(moving):
        assert (j.limit.lower, j.limit.upper) == (spec.q_min[i], spec.q_max[i])
        assert (j.limit.velocity, j.limit.effort) == (spec.dq_max[i], spec.tau_max[i])
        li = robot.link_map[j.child]
        assert li.inertial.mass == spec.links[i].mass
        np.testing.assert_array_equal(li.inertial.origin.xyz, spec.links[i].com)
        I = li.inertial.inertia
        np.testing.assert_array_equal(
            [[I.ixx, I.ixy, I.ixz], [I.ixy, I.iyy, I.iyz], [I.ixz, I.iyz, I.izz]],
            spec.links[i].inertia)
        assert li.visuals and li.collisions  # some geometry for RViz and collision checking
    chain = robot.get_chain(f"{PREFIX}base_link", f"{PREFIX}tcp", links=False)
    joints = [robot.joint_map[name] for name in chain]
    assert [j.type for j in joints] == ["revolute"] * spec.n + ["fixed", "fixed"]
    statics = [_origin(j.origin) for j in joints]
    worst = 0.0
    for q in configs(spec, rng):
        T = np.eye(4)
        for k, S in enumerate(statics):
            T = T @ S @ (_rz(q[k]) if k < spec.n else np.eye(4))
        worst = max(worst, np.abs(T - ours.fk(q)).max())
    assert worst < TOL, worst


def test_urdf_equals_what_the_simulator_reports(model):
    """Against the simulated controller over the real link: its toolTobase pose (RobotState,
    with a tool set by SetCoor) equals the URDF's TCP at the state's own q, 1000 random q."""
    spec = load_spec(model)
    rng = np.random.default_rng(29)
    tool = random_tool(rng)
    with SimProcess(model, rt_priority=0) as sim:
        robot = connect_robot(sim)
        try:
            robot.set_coor(tool)
            pm = pin.buildModelFromXML(urdf(spec, "", tool))
            pd = pm.createData()
            tcp = pm.getFrameId("tcp")
            worst = 0.0
            for q in configs(spec, rng):
                sim.control.set_joint_positions(q.tolist())
                state = _state_at(robot, q)
                pin.forwardKinematics(pm, pd, state.q)
                T = pin.updateFramePlacement(pm, pd, tcp).homogeneous
                worst = max(worst, np.abs(T - state.toolTobase_pos_m).max())
            assert worst < TOL, worst
        finally:
            robot.close()


def _state_at(robot: Robot, q: np.ndarray, timeout: float = 2.0):
    """The first state the controller sent after it was put at q."""
    def at_q():
        s = robot.read_state()  # blocks until the next state: no pause between the reads
        return s if np.abs(s.q - q).max() < 1e-12 else None

    return poll_until(at_q, timeout, f"the simulator to report q = {q.tolist()}", interval=0.0)


def test_bad_prefix_and_tool_are_refused_with_the_field_named():
    with pytest.raises(ValueError, match="prefix 'left arm' may hold only"):
        urdf("xMate3", "left arm")
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match="flange_T_tcp: pose rotation column norms"):
        urdf("xMate3", "", bad)
    with pytest.raises(ValueError, match="robot model 'xMate9'"):
        urdf("xMate9")


def test_command_line_prints_the_urdf():
    out = subprocess.run([sys.executable, "-m", "rci_driver.description", "--model", "xMate3",
                          "--prefix", PREFIX, "--tcp", "0", "0", "0.1", "0", "0", "0", "1"],
                         capture_output=True, text=True, timeout=60, check=True).stdout
    robot = URDF.from_xml_string(out.encode())
    assert robot.joint_map[f"{PREFIX}tcp_joint"].origin.xyz == [0.0, 0.0, 0.1]
    assert out == urdf("xMate3", PREFIX, np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.1],
                                                   [0, 0, 0, 1.0]]))
    bad = subprocess.run([sys.executable, "-m", "rci_driver.description", "--model", "xMate3",
                          "--prefix", "a-b"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "prefix 'a-b'" in bad.stderr
