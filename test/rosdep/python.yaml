# The rosdep keys package.xml names, as ros/rosdistro defines them in rosdep/python.yaml at commit
# 8468e88ccd523427f9131e39d2af0938f1c298b2 (2026-08-22), the debian and ubuntu lines only (Jazzy's
# platforms: ubuntu noble, debian bookworm; python3-pil as at commit 000730dc5f916eb05b15d3f183bd1c17bf1b4722).
# rosdep/base.yaml defines none of them.
# test/test_rosdep.py serves this file to the real rosdep in place of the default sources.
python-control-pip:
  debian:
    pip:
      packages: [control]
  ubuntu:
    pip:
      packages: [control]
python3-catkin-pkg:
  debian: [python3-catkin-pkg]
  ubuntu: [python3-catkin-pkg]
python3-colcon-common-extensions:
  debian: [python3-colcon-common-extensions]
  ubuntu: [python3-colcon-common-extensions]
python3-hypothesis:
  debian: [python3-hypothesis]
  ubuntu: [python3-hypothesis]
python3-matplotlib:
  debian: [python3-matplotlib]
  ubuntu: [python3-matplotlib]
python3-numpy:
  debian: [python3-numpy]
  ubuntu: [python3-numpy]
python3-pil:
  debian: [python3-pil]
  ubuntu: [python3-pil]
python3-pytest:
  debian: [python3-pytest]
  ubuntu: [python3-pytest]
python3-rosbags-pip:
  debian:
    pip:
      packages: [rosbags]
  ubuntu:
    pip:
      packages: [rosbags]
python3-rosdep:
  debian: [python3-rosdep]
  ubuntu: [python3-rosdep]
python3-ruff-pip:
  debian:
    pip:
      packages: [ruff]
  ubuntu:
    pip:
      packages: [ruff]
python3-scipy:
  debian: [python3-scipy]
  ubuntu: [python3-scipy]
python3-yaml:
  debian: [python3-yaml]
  ubuntu: [python3-yaml]
