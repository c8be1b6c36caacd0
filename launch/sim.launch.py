"""Closed loop in a ROS 2 workspace: the altitude controller and the plant simulator, parameters from config/.

    ros2 launch altitude_lqg sim.launch.py
    ros2 launch altitude_lqg sim.launch.py sensor_source:=slam plant_draw:=random seed:=3
    ros2 launch altitude_lqg sim.launch.py lockstep:=true          # /clock from the simulator, sim time
    ros2 launch altitude_lqg sim.launch.py namespace:=uav1         # a second vehicle beside the first
    ros2 launch altitude_lqg sim.launch.py params_file:=my.yaml log_level:=debug

Arguments: sensor_source (pressure | gps | slam), plant_draw (nominal | random), seed (of the random
draw and the sensor noise), lockstep (the simulator advances one control period per thrust command
and publishes /clock), use_sim_time (of the controller; default: the value of lockstep), namespace
(default: none), params_file (a ROS 2 parameters file for both nodes, applied over config/'s: sections
``altitude_controller:`` and ``plant_simulator:``, or ``/**:`` for both; default: none), log_level (of
both nodes: debug | info | warn | error | fatal; default info).
Without ros2 launch (pip-only), `altitude-lqg demo` starts the same nodes as processes.
"""

from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription

PACKAGE = "altitude_lqg"


def _nodes(context: object) -> list[Node]:
    """Both nodes; params_file is known here (an empty one adds no file to the nodes' parameters)."""
    config = PathJoinSubstitution([FindPackageShare(PACKAGE), "config"])
    sensor_source = LaunchConfiguration("sensor_source")
    plant_draw = LaunchConfiguration("plant_draw")
    seed = LaunchConfiguration("seed")
    lockstep = LaunchConfiguration("lockstep")
    use_sim_time = LaunchConfiguration("use_sim_time")
    namespace = LaunchConfiguration("namespace")
    log_level = ["--log-level", LaunchConfiguration("log_level")]
    path = LaunchConfiguration("params_file").perform(context)
    user = [path] if path else []
    return [
        Node(
            package=PACKAGE,
            executable="plant_simulator",
            name="plant_simulator",
            namespace=namespace,
            output="screen",
            ros_arguments=log_level,
            parameters=[
                PathJoinSubstitution([config, "simulator.yaml"]),
                *user,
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
            ros_arguments=log_level,
            parameters=[
                PathJoinSubstitution([config, "controller.yaml"]),
                *user,
                {"sensor_source": sensor_source, "lockstep": lockstep, "use_sim_time": use_sim_time},
            ],
        ),
    ]


def generate_launch_description() -> LaunchDescription:
    lockstep = LaunchConfiguration("lockstep")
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
            DeclareLaunchArgument(
                "params_file",
                default_value="",
                description="parameters file for both nodes, over config/'s (sections by node name, or /**)",
            ),
            DeclareLaunchArgument(
                "log_level", default_value="info", description="log level of both nodes: debug|info|warn|error|fatal"
            ),
            OpaqueFunction(function=_nodes),
        ]
    )
