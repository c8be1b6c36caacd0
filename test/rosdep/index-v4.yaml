%YAML 1.1
# The jazzy entry of ros/rosdistro's index-v4.yaml at commit 8468e88ccd523427f9131e39d2af0938f1c298b2
# (without its distribution_cache, which rosdep does not read), for test/test_rosdep.py.
---
distributions:
  jazzy:
    distribution: [jazzy/distribution.yaml]
    distribution_status: active
    distribution_type: ros2
    python_version: 3
type: index
version: 4
