"""Fly a PX4 vehicle: the altitude controller and the px4_bridge (uXRCE-DDS, px4_msgs), docs/px4.md.

    ros2 launch altitude_lqg px4.launch.py                          # stream setpoints, engage on request
    ros2 service call /px4_bridge/engage std_srvs/srv/Trigger       # then: offboard + arm
    ros2 topic pub --once /altitude_setpoint std_msgs/msg/Float64 "{data: 2.0}"
    ros2 launch altitude_lqg px4.launch.py horizontal_hold:=true
    ros2 launch altitude_lqg px4.launch.py namespace:=uav1 px4_namespace:=px4_1 target_system:=2

Arguments: thrust_model_factor (the residual thrust curvature left after PX4's THR_MDL_FAC
linearisation: 0 on a tuned vehicle; `identify` reports it), engage_on_start (switch to
offboard and arm by itself once the setpoint stream has warmed up; default false), horizontal_hold
(a level attitude setpoint holds NO horizontal position; default false), rate_hz (setpoint rate),
gains_file (controller gains from `design`, '' = designed at start-up), namespace (of both nodes),
px4_namespace (PX4's /fmu prefix of this vehicle: px4_1, ... in a multi-vehicle SITL; '' = /fmu),
target_system (the vehicle's MAV_SYS_ID: PX4 ignores commands for another system), use_sim_time (both
nodes on /clock, e.g. a PX4 SITL that publishes it; default false), params_file (a parameters file for
both nodes, sections ``px4_bridge:`` / ``altitude_controller:`` or ``/**:``; default none), log_level.
The controller flies PX4's own fused altitude (px4/altitude, source px4) as its only source. Without
ros2 launch (pip-only): the two `altitude-lqg` command lines in docs/px4.md.
"""

from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

PACKAGE = "altitude_lqg"


def _nodes(context: object) -> list[Node]:
    """Both nodes; params_file is known here (an empty one adds no file)."""
    namespace = LaunchConfiguration("namespace")
    use_sim_time = LaunchConfiguration("use_sim_time")
    log_level = ["--log-level", LaunchConfiguration("log_level")]
    path = LaunchConfiguration("params_file").perform(context)
    user = [path] if path else []
    return [
        Node(
            package=PACKAGE,
            executable="px4_bridge",
            name="px4_bridge",
            namespace=namespace,
            output="screen",
            ros_arguments=log_level,
            parameters=[
                *user,
                {
                    "thrust_model_factor": LaunchConfiguration("thrust_model_factor"),
                    "engage_on_start": LaunchConfiguration("engage_on_start"),
                    "horizontal_hold": LaunchConfiguration("horizontal_hold"),
                    "rate_hz": LaunchConfiguration("rate_hz"),
                    "px4_namespace": LaunchConfiguration("px4_namespace"),
                    "target_system": LaunchConfiguration("target_system"),
                    "use_sim_time": use_sim_time,
                },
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
                *user,
                {
                    "gains_file": LaunchConfiguration("gains_file"),
                    # PX4's fused estimate is the only source: never fused again with raw sensors
                    # (the fallback order names sources that never arrive here: px4 timing out
                    # leaves none, and the controller descends in its failsafe)
                    "sensor_source": "px4",
                    "use_sim_time": use_sim_time,
                },
            ],
        ),
    ]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "thrust_model_factor",
                default_value="0.0",
                description="residual thrust curvature after PX4's THR_MDL_FAC, in [0, 1] (0: PX4's setpoint linear)",
            ),
            DeclareLaunchArgument(
                "engage_on_start", default_value="false", description="offboard + arm once the stream has warmed up"
            ),
            DeclareLaunchArgument(
                "horizontal_hold", default_value="false", description="hold x/y with roll/pitch (level otherwise)"
            ),
            DeclareLaunchArgument("rate_hz", default_value="100.0", description="attitude setpoint rate [Hz]"),
            DeclareLaunchArgument("gains_file", default_value="", description="gains from `design` ('' = design)"),
            DeclareLaunchArgument("namespace", default_value="", description="namespace of both nodes"),
            DeclareLaunchArgument("use_sim_time", default_value="false", description="both nodes on /clock time"),
            DeclareLaunchArgument(
                "px4_namespace", default_value="", description="PX4's /fmu topic prefix (px4_1, ...; '' = /fmu)"
            ),
            DeclareLaunchArgument("target_system", default_value="1", description="MAV_SYS_ID of the vehicle"),
            DeclareLaunchArgument(
                "params_file", default_value="", description="parameters file for both nodes (by node name, or /**)"
            ),
            DeclareLaunchArgument(
                "log_level", default_value="info", description="log level of both nodes: debug|info|warn|error|fatal"
            ),
            OpaqueFunction(function=_nodes),
        ]
    )
