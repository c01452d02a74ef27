<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>control_msgs</name>
  <version>5.8.0</version>
  <description>
    Subset of ROS 2 Jazzy's control_msgs 5.8.0 (ros-controls/control_msgs, branch jazzy) for
    environments without it (the PyPI ros wheels): msg/JointTolerance, msg/JointComponentTolerance
    and action/FollowJointTrajectory, with exactly the upstream fields, so their RIHS01 type hashes
    are upstream's. Built only where `import control_msgs` fails; a full install uses its own.
  </description>
  <maintainer email="maintainers@users.noreply.example">rci_driver maintainers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>action_msgs</depend>
  <depend>builtin_interfaces</depend>
  <depend>std_msgs</depend>
  <depend>trajectory_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
