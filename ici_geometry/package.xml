<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ici_geometry</name>
  <version>0.1.0</version>
  <description>
    ROS-free geometry shared by every ici package: the pinhole camera model,
    rotations and quaternions, projection-matrix decomposition and seeded
    synthetic scenes (a camera moving through a landmark field while it zooms).
  </description>
  <maintainer email="maintainers@ici.invalid">ici maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
