<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>maptr_ros</name>
  <version>0.1.0</version>
  <description>Online vectorized HD-map construction (MapTR) from six surround-view cameras: lane dividers, pedestrian crossings and road boundaries as vectors.</description>
  <maintainer email="maptr-ros@example.com">maptr_ros developers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>sensor_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>std_msgs</depend>
  <depend>visualization_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>maptr_msgs</depend>

  <exec_depend>tf2_ros_py</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-shapely</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-imageio</exec_depend>
  <!-- torch, rosbags and nuscenes-devkit have no dependable rosdep keys: install them with
       pip from requirements.txt (see README, "On a ROS 2 install"). -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>lifecycle_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
