<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>free_common</name>
  <version>0.1.0</version>
  <description>FREE bench shared core: topic contract, QoS, units, raw CDR, hot loop, parameters, diagnostics, one run_node.</description>
  <maintainer email="bench@free-bench.invalid">FREE bench developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <test_depend>rosgraph_msgs</test_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- image_msg's JPEG/PNG (CompressedImage) only: pip opencv-python-headless -->
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
