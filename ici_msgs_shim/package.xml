<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ici_msgs_shim</name>
  <version>0.1.0</version>
  <description>The wire contract of ici: landmark observations, maps, poses and intrinsics in standard ROS 2 messages, plus bag generation, conversion and replay tools.</description>
  <maintainer email="maintainers@ici.invalid">ici maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ici_geometry</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <!-- /tf; no PyPI wheel: make setup builds it from ros2_ws/interfaces/tf2_msgs (optional at run time) -->
  <exec_depend>tf2_msgs</exec_depend>
  <!-- the transform listener on a full install; without it (the PyPI wheels) ici reads /tf itself -->
  <exec_depend>tf2_ros</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-rosbags</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
