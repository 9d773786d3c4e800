<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tf2_msgs</name>
  <version>0.36.0</version>
  <description>
    tf2_msgs/msg/TFMessage only, built from source because no tf2_msgs wheel exists on PyPI.
    The message is identical to ROS 2 Jazzy geometry2's (same RIHS01 type hash), so it
    interoperates with every /tf and /tf_static publisher and subscriber. geometry2's
    TF2Error msg, FrameGraph srv and LookupTransform action are left out (nothing here uses them).
  </description>
  <maintainer email="maintainers@ici.invalid">ici maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>geometry_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
