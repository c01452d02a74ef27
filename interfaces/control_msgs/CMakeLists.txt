cmake_minimum_required(VERSION 3.16)
project(control_msgs)

# Subset of upstream control_msgs 5.8.0 (branch jazzy): JointTolerance, JointComponentTolerance and
# FollowJointTrajectory only, same fields, hence the same type hashes.
# Built only where the system has no control_msgs (the PyPI ros wheels): `pip install
# --no-build-isolation ./interfaces/control_msgs`. COLCON_IGNORE keeps colcon on a full install away.
# Self-configuring against the wheels exactly as rci_msgs/CMakeLists.txt (see there for why).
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

# The wheels' exported targets name include folders under /opt/python/ that do not exist here.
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
