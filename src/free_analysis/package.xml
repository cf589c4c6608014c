<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>free_analysis</name>
  <version>0.1.0</version>
  <description>Offline bag I/O and analysis of bench runs (read, write, recover, export, metrics, reports, identification, validation); plain Python, no rclpy.</description>
  <maintainer email="bench@free-bench.invalid">FREE bench developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>free_common</exec_depend>
  <exec_depend>free_sim</exec_depend>
  <exec_depend>free_control</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-lz4</exec_depend>
  <exec_depend>python3-ruamel.yaml</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <test_depend>ament_index_python</test_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
