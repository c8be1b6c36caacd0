%YAML 1.1
# The repositories of ros/rosdistro's jazzy/distribution.yaml at commit
# 8468e88ccd523427f9131e39d2af0938f1c298b2 (2026-08-22) that release the ROS packages package.xml
# depends on (rosdep resolves each released package to ros-jazzy-<name> on the release platforms),
# their release entries only; px4_msgs has no release in Jazzy (source only: build it in the workspace).
---
release_platforms:
  debian:
  - bookworm
  ubuntu:
  - noble
repositories:
  ament_index:
    release:
      packages:
      - ament_index_cpp
      - ament_index_python
      tags:
        release: release/jazzy/{package}/{version}
      url: https://github.com/ros2-gbp/ament_index-release.git
      version: 1.8.4-1
    status: maintained
  common_interfaces:
    release:
      packages:
      - actionlib_msgs
      - common_interfaces
      - diagnostic_msgs
      - geometry_msgs
      - nav_msgs
      - sensor_msgs
      - sensor_msgs_py
      - shape_msgs
      - std_msgs
      - std_srvs
      - stereo_msgs
      - trajectory_msgs
      - visualization_msgs
      tags:
        release: release/jazzy/{package}/{version}
      url: https://github.com/ros2-gbp/common_interfaces-release.git
      version: 5.3.8-1
    status: maintained
  launch:
    release:
      packages:
      - launch
      - launch_pytest
      - launch_testing
      - launch_testing_ament_cmake
      - launch_xml
      - launch_yaml
      tags:
        release: release/jazzy/{package}/{version}
      url: https://github.com/ros2-gbp/launch-release.git
      version: 3.4.11-1
    status: developed
  launch_ros:
    release:
      packages:
      - launch_ros
      - launch_testing_ros
      - ros2launch
      tags:
        release: release/jazzy/{package}/{version}
      url: https://github.com/ros2-gbp/launch_ros-release.git
      version: 0.26.12-1
    status: maintained
  px4_msgs:
    source:
      type: git
      url: https://github.com/PX4/px4_msgs.git
      version: main
    status: maintained
  rcl_interfaces:
    release:
      packages:
      - action_msgs
      - builtin_interfaces
      - composition_interfaces
      - lifecycle_msgs
      - rcl_interfaces
      - rosgraph_msgs
      - service_msgs
      - statistics_msgs
      - test_msgs
      - type_description_interfaces
      tags:
        release: release/jazzy/{package}/{version}
      url: https://github.com/ros2-gbp/rcl_interfaces-release.git
      version: 2.0.4-1
    status: maintained
  rclpy:
    release:
      tags:
        release: release/jazzy/{package}/{version}
      url: https://github.com/ros2-gbp/rclpy-release.git
      version: 7.1.11-1
    status: maintained
type: distribution
version: 2
