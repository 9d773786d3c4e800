<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ici_bringup</name>
  <version>0.1.0</version>
  <description>Runs ici_localizer and ici_selfcalib together: one process (ici-bringup PARAMS.yaml) or a launch file.</description>
  <maintainer email="maintainers@ici.invalid">ici maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ici_geometry</exec_depend>
  <exec_depend>ici_msgs_shim</exec_depend>
  <exec_depend>ici_localizer</exec_depend>
  <exec_depend>ici_selfcalib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
