# rosdep keys this package needs that ros/rosdistro does not define (yet): a rosdep source of its own.
# Add it once per machine (README, "In a ROS 2 Jazzy workspace"):
#   echo "yaml file://$HOME/ws/src/altitude_lqg/rosdep/altitude_lqg.yaml" \
#     | sudo tee /etc/ros/rosdep/sources.list.d/50-altitude-lqg.list && rosdep update
# Named as ros/rosdistro names pip keys (python3-<name>-pip, e.g. python3-rosbags-pip); to be proposed upstream.
python3-pyulog-pip:
  debian:
    pip:
      packages: [pyulog]
  ubuntu:
    pip:
      packages: [pyulog]
