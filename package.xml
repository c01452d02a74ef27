<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rci_driver</name>
  <version>0.1.0</version>
  <description>
    A Python driver and ROS 2 node for ROKAE xMate arms (xMatePro3/7, xMate3/7) over RCI, with a
    simulated controller, real-time controller plugins and MCAP recording.
  </description>
  <maintainer email="maintainers@users.noreply.example">rci_driver maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>rci_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>control_msgs</exec_depend>
  <exec_depend>launch</exec_depend>  <!-- launch/rci_driver.launch.py only -->
  <!-- Python libraries (pip: see requirements.txt) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>urdfdom_py</test_depend>  <!-- urdf_parser_py -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
