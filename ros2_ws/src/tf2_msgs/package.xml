<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <!-- Only tf2_msgs/msg/TFMessage, built here because PyPI has no ros-jazzy-tf2-msgs wheel.
       The definition is identical to ROS 2 Jazzy's, so its type hash matches and it talks to
       every real /tf publisher and subscriber. -->
  <name>tf2_msgs</name>
  <version>0.36.0</version>
  <description>TFMessage of ROS 2 tf2_msgs (subset built by clseg).</description>
  <maintainer email="dev@clseg.invalid">clseg developers</maintainer>
  <license>BSD-3-Clause</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>geometry_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export><build_type>ament_cmake</build_type></export>
</package>
