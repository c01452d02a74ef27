"""rci_msgs as installed in the venv (`make setup` builds it with pip): every interface imports
and constructs, the installed definitions are the source tree's, constants match the wire's
numbering, and a RobotState survives CDR serialization."""

from __future__ import annotations

import importlib
import math
import re
import sys
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from helpers import REPO
from rclpy.serialization import deserialize_message, serialize_message

from rci_driver import protocol as wire

pytestmark = pytest.mark.unit  # the fast tier: no sockets, no processes

MSGS_SRC = REPO / "rci_msgs"
KINDS = ("msg", "srv", "action")


def interface_names(kind: str) -> list[str]:
    return sorted(p.stem for p in (MSGS_SRC / kind).glob(f"*.{kind}"))


ALL = [(kind, name) for kind in KINDS for name in interface_names(kind)]


def test_every_source_interface_is_listed_in_cmake():
    cmake = (MSGS_SRC / "CMakeLists.txt").read_text()
    listed = set(re.findall(r'"((?:msg|srv|action)/\w+\.(?:msg|srv|action))"', cmake))
    in_tree = {f"{kind}/{name}.{kind}" for kind, name in ALL}
    assert listed == in_tree


def test_versions_agree():
    xml_version = ET.parse(MSGS_SRC / "package.xml").getroot().findtext("version")
    project = tomllib.loads((MSGS_SRC / "pyproject.toml").read_text())["project"]
    assert project["version"] == xml_version


@pytest.mark.parametrize(("kind", "name"), ALL)
def test_installed_definition_is_current(kind, name):
    installed = Path(sys.prefix) / "share" / "rci_msgs" / kind / f"{name}.{kind}"
    assert installed.is_file(), f"{installed} missing: run `make setup`"
    assert installed.read_text() == (MSGS_SRC / kind / f"{name}.{kind}").read_text(), (
        f"{installed} differs from the source tree: run `make setup`"
    )


@pytest.mark.parametrize(("kind", "name"), ALL)
def test_constructs(kind, name):
    cls = getattr(importlib.import_module(f"rci_msgs.{kind}"), name)
    if kind == "msg":
        cls()
    elif kind == "srv":
        cls.Request()
        resp = cls.Response()
        assert resp.success is False and resp.message == ""
    else:
        cls.Goal()
        cls.Result()
        cls.Feedback()


def test_ament_index_finds_rci_msgs():
    from ament_index_python.packages import get_package_share_directory

    share = Path(get_package_share_directory("rci_msgs"))
    assert (share / "msg" / "RobotState.msg").is_file()


def _constants(cls, prefix: str = "") -> dict[str, int]:
    """The integer constants of a generated class whose names start with `prefix` (removed)."""
    return {
        k[len(prefix) :]: getattr(cls, k)
        for k in dir(cls)
        if k.startswith(prefix) and k.isupper() and isinstance(getattr(cls, k), int)
    }


def _enum_map(enum) -> dict[str, int]:
    return {m.name: int(m) for m in enum}


def test_robot_state_constants_are_the_wires():
    from rci_msgs.msg import RobotState as M

    assert _constants(M, "MOTION_GENERATOR_") == _enum_map(wire.MotionGeneratorMode)
    assert _constants(M, "CONTROLLER_") == _enum_map(wire.ControllerMode)
    assert _constants(M, "ROBOT_MODE_") == _enum_map(wire.RobotMode)
    assert _constants(M, "SAFETY_STOP_") == _enum_map(wire.SafetyStopState)
    assert M.N_ERRORS == wire.N_ERRORS == len(M().errors)


def test_service_constants_are_the_wires():
    from rci_msgs.srv import (
        GetDigitalInput,
        GetSafetyStopState,
        SetDigitalOutput,
        SetForceControlFrame,
        StartDrag,
    )

    assert _constants(SetDigitalOutput.Request) == _enum_map(wire.DigitalOutput)
    assert _constants(GetDigitalInput.Request) == _enum_map(wire.DigitalInput)
    assert _constants(SetForceControlFrame.Request) == _enum_map(wire.FcFrameType)
    assert _constants(GetSafetyStopState.Response) == _enum_map(wire.SafetyStopState)
    drag = _constants(StartDrag.Request)
    assert {k: drag[k] for k in ("JOINT", "CARTESIAN")} == _enum_map(wire.DragSpace)
    assert {k: drag[k] for k in ("TRANSLATION", "ROTATION", "FREE")} == _enum_map(wire.DragType)


def test_controller_state_status_constants():
    from rci_msgs.msg import ControllerState

    assert ControllerState.STATUS_RUNNING == "running"
    assert ControllerState.STATUS_STOPPED == "stopped"
    assert ControllerState.STATUS_FAILED == "failed"


def _robot_state(n: int):
    from rci_msgs.msg import RobotState

    rng = np.random.default_rng(n)
    m = RobotState()
    m.header.frame_id = "base"
    m.header.stamp.sec, m.header.stamp.nanosec = 1_700_000_000, 123_456_789
    m.model = "xMatePro7" if n == 7 else "xMate3"
    m.message_id = 2**63 + 5
    for field in ("q", "q_c", "dq_m", "dq_c", "ddq_c", "tau_m", "tau_m_filtered", "tau_c",
                  "tau_vel_c", "theta_m", "theta_vel_m", "motor_tau", "motor_tau_filtered"):
        setattr(m, field, rng.normal(size=n))
    pose = np.eye(4)
    pose[:3, 3] = (0.3, -0.1, 0.5)
    m.tool_to_base_pos_m = pose.ravel()
    m.tool_to_base_pos_c = pose.ravel()
    m.tcp_pose.position.x, m.tcp_pose.orientation.w = 0.3, 1.0
    m.tool_to_base_vel_c = rng.normal(size=6)
    m.tau_ext_in_base = rng.normal(size=6)
    m.psi_m, m.psi_c = 0.25, -0.5
    errors = [False] * wire.N_ERRORS
    errors[wire.ErrorBit.COLLISION] = True
    m.errors = errors
    m.error_names = wire.error_names(errors)
    m.control_command_success_rate = 0.998
    m.motion_generator_mode = RobotState.MOTION_GENERATOR_CARTESIAN_POSITION
    m.controller_mode = RobotState.CONTROLLER_CARTESIAN_IMPEDANCE
    m.robot_mode = RobotState.ROBOT_MODE_REFLEX
    m.motor_power, m.connected = True, True
    m.safety_stop = RobotState.SAFETY_STOP_GSTOP
    return m


@pytest.mark.parametrize("n", [6, 7])
def test_robot_state_round_trip(n):
    from rci_msgs.msg import RobotState

    m = _robot_state(n)
    data = serialize_message(m)
    back = deserialize_message(data, RobotState)
    assert back == m
    assert len(back.q) == n and back.error_names == ["kCollision"]
    assert back.message_id == 2**63 + 5
    np.testing.assert_array_equal(np.asarray(back.tool_to_base_pos_m).reshape(4, 4)[:3, 3],
                                  (0.3, -0.1, 0.5))


def test_array_kinds():
    """Joint arrays follow the arm's n; wire-fixed sizes are fixed.

    Beware: serialization does not check a fixed array's length (it reads past a short one),
    and assignment checks it only with ROS_PYTHON_CHECK_FIELDS=1.
    """
    from rci_msgs.msg import IOState, RobotState
    from rci_msgs.srv import SetCartesianImpedance, SetJointImpedance, SetLoad

    rs = RobotState.get_fields_and_field_types()
    assert rs["q"] == rs["tau_m"] == rs["theta_m"] == "sequence<double>"
    assert rs["tool_to_base_pos_m"] == rs["tool_to_base_pos_c"] == "double[16]"
    assert rs["tau_ext_in_base"] == rs["tool_to_base_vel_c"] == "double[6]"
    assert rs["errors"] == "boolean[20]" and rs["error_names"] == "sequence<string>"
    assert rs["tcp_pose"] == "geometry_msgs/Pose"
    assert IOState.get_fields_and_field_types()["digital_inputs"] == "boolean[6]"
    assert SetCartesianImpedance.Request.get_fields_and_field_types()["stiffness"] == "double[6]"
    assert SetJointImpedance.Request.get_fields_and_field_types()["stiffness"] == "sequence<double>"
    assert SetLoad.Request.get_fields_and_field_types()["inertia"] == "double[9]"


def test_move_cartesian_free_elbow_is_nan():
    from rci_msgs.action import MoveCartesian

    goal = MoveCartesian.Goal(speed_factor=0.5, elbow=math.nan)
    goal.target.orientation.w = 1.0
    back = deserialize_message(serialize_message(goal), MoveCartesian.Goal)
    assert math.isnan(back.elbow) and back.speed_factor == 0.5


def test_list_controllers_nests_controller_info():
    from rci_msgs.msg import ControllerInfo
    from rci_msgs.srv import ListControllers

    resp = ListControllers.Response(
        controllers=[ControllerInfo(name="joint_position", active=True, parameter_names=["gain"])],
        active="joint_position",
        success=True,
    )
    back = deserialize_message(serialize_message(resp), ListControllers.Response)
    assert back.controllers[0].parameter_names == ["gain"] and back.active == "joint_position"


# control_msgs 5.8.0 (Jazzy), as ../shared/spec/ros-interfaces.md lists it: the fields, in order,
# that its type hash is computed from. Rolling's 6.x adds a goal `priority` and feedback indices,
# a different hash that Jazzy's MoveIt would refuse. Where the system has control_msgs this checks
# the system's package, which must be the same.
CONTROL_MSGS_5_8 = {
    "Goal": [("trajectory", "trajectory_msgs/JointTrajectory"),
             ("multi_dof_trajectory", "trajectory_msgs/MultiDOFJointTrajectory"),
             ("path_tolerance", "sequence<control_msgs/JointTolerance>"),
             ("component_path_tolerance", "sequence<control_msgs/JointComponentTolerance>"),
             ("goal_tolerance", "sequence<control_msgs/JointTolerance>"),
             ("component_goal_tolerance", "sequence<control_msgs/JointComponentTolerance>"),
             ("goal_time_tolerance", "builtin_interfaces/Duration")],
    "Result": [("error_code", "int32"), ("error_string", "string")],
    "Feedback": [("header", "std_msgs/Header"), ("joint_names", "sequence<string>"),
                 ("desired", "trajectory_msgs/JointTrajectoryPoint"),
                 ("actual", "trajectory_msgs/JointTrajectoryPoint"),
                 ("error", "trajectory_msgs/JointTrajectoryPoint"),
                 ("multi_dof_joint_names", "sequence<string>"),
                 ("multi_dof_desired", "trajectory_msgs/MultiDOFJointTrajectoryPoint"),
                 ("multi_dof_actual", "trajectory_msgs/MultiDOFJointTrajectoryPoint"),
                 ("multi_dof_error", "trajectory_msgs/MultiDOFJointTrajectoryPoint")],
    "JointTolerance": [("name", "string"), ("position", "double"), ("velocity", "double"),
                       ("acceleration", "double")],
    "JointComponentTolerance": [("joint_name", "string"), ("component", "uint16"),
                                ("position", "double"), ("velocity", "double"),
                                ("acceleration", "double")],
}


def test_control_msgs_has_the_jazzy_5_8_fields():
    """The hash is upstream's exactly when the fields are (the spec page): the same generator built
    our tf2_msgs, whose hash test_tf checks against the one Jazzy nodes announce."""
    pytest.importorskip("control_msgs")
    from control_msgs.action import FollowJointTrajectory
    from control_msgs.msg import JointComponentTolerance, JointTolerance

    types = {"Goal": FollowJointTrajectory.Goal, "Result": FollowJointTrajectory.Result,
             "Feedback": FollowJointTrajectory.Feedback, "JointTolerance": JointTolerance,
             "JointComponentTolerance": JointComponentTolerance}
    for name, want in CONTROL_MSGS_5_8.items():
        assert list(types[name].get_fields_and_field_types().items()) == want, name
    r = FollowJointTrajectory.Result
    assert (r.SUCCESSFUL, r.INVALID_GOAL, r.INVALID_JOINTS, r.OLD_HEADER_TIMESTAMP,
            r.PATH_TOLERANCE_VIOLATED, r.GOAL_TOLERANCE_VIOLATED) == (0, -1, -2, -3, -4, -5)
    c = JointComponentTolerance
    assert (c.X_AXIS, c.Y_AXIS, c.Z_AXIS, c.TRANSLATION, c.ROTATION) == (1, 2, 3, 4, 5)
