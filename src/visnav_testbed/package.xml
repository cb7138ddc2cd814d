<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>visnav_testbed</name>
  <version>0.1.0</version>
  <description>VisNav testbed: the offline closed loop (world, estimator, controller), Monte Carlo campaigns on Dask and their reports, the pytest plugin for docking controllers.</description>
  <maintainer email="visnav@example.com">VisNav maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>visnav_msgs_py</exec_depend>
  <exec_depend>visnav_sim</exec_depend>
  <exec_depend>visnav_estimator</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- campaigns: Dask scheduler and workers, Parquet results, report plots -->
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-dask</exec_depend>
  <exec_depend>python3-distributed</exec_depend>
  <exec_depend>python3-pyarrow</exec_depend>
  <exec_depend>python3-pytest</exec_depend>
  <!-- the live stack (visnav_testbed.live): an observer node and the Trigger client -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
