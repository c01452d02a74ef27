cmake_minimum_required(VERSION 3.16)
project(control_msgs)

# Subset of upstream control_msgs 5.8.0 (branch jazzy): JointTolerance, JointComponentTolerance and
# FollowJointTrajectory only, same fields, hence the same type hashes.
# Built only where the system has no control_msgs (the PyPI ros wheels): `pip install
# --no-build-isolation ./interfaces/control_msgs`. COLCON_IGNORE keeps colcon on a full install away.
# Self-configuring against the wheels exactly as rci_msgs/CMakeLists.txt (see there for why).
include("${CMAKE_CURRENT_SOURCE_DIR}/../../rci_msgs/cmake/from_wheels.cmake")
rci_use_ros_wheels()

find_package(ament_cmake REQUIRED)
rci_find_generators()
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(trajectory_msgs REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/JointTolerance.msg"
  "msg/JointComponentTolerance.msg"
  "action/FollowJointTrajectory.action"
  DEPENDENCIES builtin_interfaces std_msgs trajectory_msgs action_msgs
)

rci_fix_wheel_include_dirs()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
