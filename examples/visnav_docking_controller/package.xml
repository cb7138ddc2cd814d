<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>visnav_docking_controller</name>
  <version>0.1.0</version>
  <description>Reference docking controller on VisNav estimates: a state machine (approach, align, final approach, contact; hold, retreat, abort with error codes) driven by /visnav/odom and the estimator's /diagnostics, and a thin rclpy node. An example to copy: it imports only ROS messages.</description>
  <maintainer email="visnav@example.com">VisNav maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>visnav_testbed</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
