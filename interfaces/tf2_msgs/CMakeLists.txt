cmake_minimum_required(VERSION 3.16)
project(tf2_msgs)

# Subset of upstream tf2_msgs (Jazzy): TFMessage only, same fields, hence the same type hash.
# Built only where the system has no tf2_msgs (the PyPI ros wheels): `pip install
# --no-build-isolation ./interfaces/tf2_msgs`. COLCON_IGNORE keeps colcon on a full install away.
# Self-configuring against the wheels exactly as rci_msgs/CMakeLists.txt (see there for why).
include("${CMAKE_CURRENT_SOURCE_DIR}/../../rci_msgs/cmake/from_wheels.cmake")
rci_use_ros_wheels()

find_package(ament_cmake REQUIRED)
rci_find_generators()
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

rci_fix_wheel_include_dirs()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
