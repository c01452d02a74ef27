cmake_minimum_required(VERSION 3.16)
project(rci_msgs)

# Builds three ways: colcon on a sourced ROS 2 Jazzy install, plain cmake, and
# `pip install ./rci_msgs` (scikit-build-core) against the ros-jazzy-* wheels of the running
# Python environment. In the last case nothing is sourced, so find the wheels' prefix from Python
# and point AMENT_PREFIX_PATH (read by the typesupport discovery at configure time) and
# CMAKE_PREFIX_PATH at it. On a sourced install the prefix is already in both: nothing changes.
find_package(Python3 REQUIRED COMPONENTS Interpreter)
execute_process(
  COMMAND "${Python3_EXECUTABLE}" -c
    "import pathlib, rosidl_generator_py as m; print(pathlib.Path(m.__file__).resolve().parents[4])"
  OUTPUT_VARIABLE _ros_prefix
  OUTPUT_STRIP_TRAILING_WHITESPACE
  RESULT_VARIABLE _ros_prefix_result
  ERROR_QUIET)
if(_ros_prefix_result EQUAL 0 AND EXISTS "${_ros_prefix}/share/ament_index")
  set(_ament_prefix_path "$ENV{AMENT_PREFIX_PATH}")
  string(REPLACE ":" ";" _ament_prefixes "${_ament_prefix_path}")
  if(NOT _ros_prefix IN_LIST _ament_prefixes)
    if(_ament_prefix_path STREQUAL "")
      set(ENV{AMENT_PREFIX_PATH} "${_ros_prefix}")
    else()
      set(ENV{AMENT_PREFIX_PATH} "${_ament_prefix_path}:${_ros_prefix}")
    endif()
  endif()
  list(APPEND CMAKE_PREFIX_PATH "${_ros_prefix}")
endif()

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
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

# The ros wheels were built in a manylinux container: their exported *__rosidl_generator_py
# targets list include directories under /opt/python/... that do not exist here, and CMake refuses
# to generate with a missing imported include directory. Drop those entries (no-op elsewhere).
get_property(_imported_targets DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_target IN LISTS _imported_targets)
  get_target_property(_includes ${_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(_includes)
    list(FILTER _includes EXCLUDE REGEX "^/opt/python/")
    set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_includes}")
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
