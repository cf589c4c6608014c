<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>free_sim</name>
  <version>0.1.0</version>
  <description>Lumped dynamic model of a FREE (thesis ch. 2-3), the simulator node (drop-in for the rig) and the stand-ins that need its physics: simulated camera, IMU emulator node, simulated DAQ backend.</description>
  <maintainer email="bench@free-bench.invalid">FREE bench developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>free_common</exec_depend>
  <!-- stand-ins implement the drivers' interfaces: the simulated DAQ backend, the IMU emulator node -->
  <exec_depend>free_drivers</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <!-- the simulated camera renders with OpenCV (pip: opencv-python-headless) -->
  <exec_depend>python3-opencv</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
