"""`ros2 launch rci_driver rci_driver.launch.py robot_ip:=192.168.0.160 namespace:=left ...`

The same arguments as `ros2 run rci_driver bringup` (rci_driver/tools/bringup.py, which does the
work): one process with the driver node, robot_description, TF and the FollowJointTrajectory
action; use_fake_hardware:=true starts the built-in simulator on loopback instead of a robot.
"""

import sys

from launch.actions import DeclareLaunchArgument, ExecuteProcess
from launch.substitutions import LaunchConfiguration

from launch import LaunchDescription
from rci_driver.tools.bringup import HELP, Args, text

ARGUMENTS = [(name, getattr(Args, name)) for name in HELP]


def generate_launch_description() -> LaunchDescription:
    declared = [DeclareLaunchArgument(name, default_value=text(default),
                                      description=HELP[name]) for name, default in ARGUMENTS]
    cmd = [sys.executable, "-m", "rci_driver.bringup"]
    for name, _ in ARGUMENTS:
        cmd += [[f"{name}:=", LaunchConfiguration(name)]]
    return LaunchDescription([*declared, ExecuteProcess(cmd=cmd, output="screen",
                                                        sigterm_timeout="10")])
