<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>altitude_lqg</name>
  <version>0.1.0</version>
  <description>Robust LQG/LTR altitude controller for a quadrocopter (Rhein and Messnarz): controller and plant simulator nodes, identification from rosbag2 recordings, robustness and Monte Carlo analysis.</description>
  <maintainer email="maintainers@altitude-lqg.org">altitude_lqg maintainers</maintainer>
  <license file="LICENSE">Apache-2.0</license>

  <url type="website">https://altitude-lqg.org</url>
  <url type="repository">https://altitude-lqg.org/altitude_lqg.git</url>
  <url type="bugtracker">https://altitude-lqg.org/altitude_lqg/issues</url>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <!-- pip keys of ros/rosdistro (rosdep/python.yaml): rosdep installs them with pip -->
  <exec_depend>python-control-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- no key in ros/rosdistro yet: the package's own rosdep source, rosdep/altitude_lqg.yaml (README) -->
  <exec_depend>python3-pyulog-pip</exec_depend>
  <!-- px4_bridge only (optional: the bridge exits 2 with one line without it); build px4_msgs as PX4 documents -->
  <exec_depend condition="$ALQ_WITH_PX4 == 1">px4_msgs</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-catkin-pkg</test_depend>
  <!-- the linter colcon test runs (test/test_lint.py) -->
  <test_depend>python3-ruff-pip</test_depend>
  <!-- test_colcon.py and test_rosdep.py run colcon and rosdep themselves -->
  <test_depend>python3-colcon-common-extensions</test_depend>
  <test_depend>python3-rosdep</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
