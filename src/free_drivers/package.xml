<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>free_drivers</name>
  <version>0.1.0</version>
  <description>Rig drivers, per device a protocol module (no rclpy) and its node: TR regulators via NI USB-6001 DAQ, serial IMUs, four-FREE module commander; byte-exact pty emulators of the serial devices.</description>
  <maintainer email="bench@free-bench.invalid">FREE bench developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>free_common</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-nidaqmx-pip</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- nidaqmx (pip) + the NI-DAQmx driver are needed only for backend:=nidaqmx; no rosdep key -->
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
