cmake_minimum_required(VERSION 3.16)
project(rci_msgs)

# Builds three ways: colcon on a sourced ROS 2 Jazzy install, plain cmake, and
# `pip install ./rci_msgs` (scikit-build-core) against the ros-jazzy-* wheels of the running
# Python environment. In the last case nothing is sourced, so find the wheels' prefix from Python
# and point AMENT_PREFIX_PATH (read by the typesupport discovery at configure time) and
# CMAKE_PREFIX_PATH at it. On a sourced install the prefix is already in both: nothing changes.
include("${CMAKE_CURRENT_SOURCE_DIR}/cmake/from_wheels.cmake")
rci_use_ros_wheels()

find_package(ament_cmake REQUIRED)
rci_find_generators()
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/RobotState.msg"
  "msg/IOState.msg"
  "msg/ControllerState.msg"
  "msg/ControllerInfo.msg"
  "msg/LinkStatistics.msg"
  "msg/LoopCycle.msg"
  "msg/ServiceCall.msg"
  "srv/SetMotorPower.srv"
  "srv/GetMotorState.srv"
  "srv/SetCollisionBehavior.srv"
  "srv/SetCartesianLimit.srv"
  "srv/SetJointLimit.srv"
  "srv/SetJointImpedance.srv"
  "srv/SetCartesianImpedance.srv"
  "srv/SetTcp.srv"
  "srv/SetLoad.srv"
  "srv/SetFilters.srv"
  "srv/SetTorqueFilterCutoff.srv"
  "srv/SetDesiredWrench.srv"
  "srv/SetForceControlFrame.srv"
  "srv/SetDigitalOutput.srv"
  "srv/GetDigitalInput.srv"
  "srv/StartDrag.srv"
  "srv/GetSafetyStopState.srv"
  "srv/EnableVirtualGuide.srv"
  "srv/LoadRobotModel.srv"
  "srv/SwitchController.srv"
  "srv/ListControllers.srv"
  "action/MoveJoints.action"
  "action/MoveCartesian.action"
  DEPENDENCIES std_msgs geometry_msgs action_msgs
)

rci_fix_wheel_include_dirs()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
