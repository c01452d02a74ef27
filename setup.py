"""rci_driver as an ament_python package: built by colcon on a ROS install, or by pip in a venv."""

import os
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "rci_driver"
HERE = Path(__file__).resolve().parent


def config_data_files() -> list[tuple[str, list[str]]]:
    """Every file under config/, installed under share/rci_driver/config with its sub-folders."""
    entries = []
    for folder, _dirs, files in sorted(os.walk(HERE / "config")):
        rel = Path(folder).relative_to(HERE)
        paths = sorted(str(rel / f) for f in files if not f.startswith("."))
        if paths:
            entries.append((f"share/{PACKAGE}/{rel.as_posix()}", paths))
    return entries


setup(
    name=PACKAGE,
    version="0.1.0",  # keep equal to package.xml
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", ["launch/rci_driver.launch.py"]),
        *config_data_files(),
    ],
    python_requires=">=3.10",
    zip_safe=False,
    maintainer="rci_driver maintainers",
    maintainer_email="maintainers@users.noreply.example",
    description="ROS 2 Jazzy driver for ROKAE xMate arms over RCI",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "sim = rci_driver.sim.__main__:main",
            "driver = rci_driver.node.__main__:main",
            "bringup = rci_driver.tools.bringup:main",
            "replay = rci_driver.tools.replay:main",
            "report = rci_driver.tools.report:main",
        ],
        # Real-time controller plugins, "name = module:Class" (see rci_driver/controllers/).
        # The built-in controllers are added here as they are written.
        "rci_driver.controllers": [
            "joint_position = rci_driver.controllers.joint_position:JointPosition",
            "joint_impedance = rci_driver.controllers.joint_impedance:JointImpedance",
            "cartesian_pose = rci_driver.controllers.cartesian_pose:CartesianPose",
            "cartesian_impedance = rci_driver.controllers.cartesian_impedance:CartesianImpedance",
            "joint_torque = rci_driver.controllers.joint_torque:JointTorque",
            "hand_guiding = rci_driver.controllers.hand_guiding:HandGuiding",
            "joint_trajectory = rci_driver.controllers.joint_trajectory:JointTrajectory",
            "move_joints = rci_driver.controllers.move:MoveJoints",
            "move_cartesian = rci_driver.controllers.move:MoveCartesian",
        ],
    },
)
