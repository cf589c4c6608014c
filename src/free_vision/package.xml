<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>free_vision</name>
  <version>0.1.0</version>
  <description>Camera measurement of the end cap: camera driver, tracker, calibration, IMU/camera rotation fusion and the image compressor.</description>
  <maintainer email="bench@free-bench.invalid">FREE bench developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>free_common</exec_depend>
  <exec_depend>free_analysis</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
