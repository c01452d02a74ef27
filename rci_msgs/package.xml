<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rci_msgs</name>
  <version>0.1.0</version>
  <description>
    Messages, services and actions of the rci_driver ROS 2 driver for ROKAE xMate arms (RCI).
    Enumerations use the RCI wire's 0-based numbering (see each file's constants).
  </description>
  <maintainer email="maintainers@users.noreply.example">rci_driver maintainers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>action_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
