"""Closed loop in a ROS 2 workspace: the altitude controller and the plant simulator, parameters from config/.

    ros2 launch altitude_lqg sim.launch.py
    ros2 launch altitude_lqg sim.launch.py sensor_source:=slam plant_draw:=random seed:=3
    ros2 launch altitude_lqg sim.launch.py lockstep:=true          # /clock from the simulator, sim time
    ros2 launch altitude_lqg sim.launch.py namespace:=uav1         # a second vehicle beside the first

Arguments: sensor_source (pressure | gps | slam), plant_draw (nominal | random), seed (of the random
draw and the sensor noise), lockstep (the simulator advances one control period per thrust command
and publishes /clock), use_sim_time (of the controller; default: the value of lockstep), namespace
(default: none).
Without ros2 launch (pip-only), `altitude-lqg demo` starts the same nodes as processes.
"""

from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription

PACKAGE = "altitude_lqg"


def generate_launch_description() -> LaunchDescription:
    config = PathJoinSubstitution([FindPackageShare(PACKAGE), "config"])
    sensor_source = LaunchConfiguration("sensor_source")
    plant_draw = LaunchConfiguration("plant_draw")
    seed = LaunchConfiguration("seed")
    lockstep = LaunchConfiguration("lockstep")
    use_sim_time = LaunchConfiguration("use_sim_time")
    namespace = LaunchConfiguration("namespace")
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "sensor_source", default_value="pressure", description="altitude source: pressure | gps | slam"
            ),
            DeclareLaunchArgument(
                "plant_draw",
                default_value="nominal",
                description="simulated plant: nominal (Table 1) | random (seeded draw inside the Table 1 box)",
            ),
            DeclareLaunchArgument("seed", default_value="0", description="seed of the plant draw and sensor noise"),
            DeclareLaunchArgument(
                "lockstep",
                default_value="false",
                description="simulator publishes /clock and advances one control period per thrust command",
            ),
            DeclareLaunchArgument(
                "use_sim_time", default_value=lockstep, description="controller on /clock time (default: lockstep)"
            ),
            DeclareLaunchArgument("namespace", default_value="", description="namespace of both nodes (vehicle)"),
            Node(
                package=PACKAGE,
                executable="plant_simulator",
                name="plant_simulator",
                namespace=namespace,
                output="screen",
                parameters=[
                    PathJoinSubstitution([config, "simulator.yaml"]),
                    # no use_sim_time here: in lockstep the simulator publishes /clock, on its own wall clock
                    {"plant_draw": plant_draw, "seed": seed, "lockstep": lockstep},
                ],
            ),
            Node(
                package=PACKAGE,
                executable="controller",
                name="altitude_controller",
                namespace=namespace,
                output="screen",
                parameters=[
                    PathJoinSubstitution([config, "controller.yaml"]),
                    {"sensor_source": sensor_source, "lockstep": lockstep, "use_sim_time": use_sim_time},
                ],
            ),
        ]
    )
