"""`controller` (node `altitude_controller`): the altitude controller as a ROS 2 node.

A thin wrapper of the estimator core: by default (``estimator: fused``)
:class:`~altitude_lqg.estimators.fused.FusedEstimator` (every healthy source in one Kalman filter, the
flight controller's trajectory and phases), with ``estimator:=ltr`` the paper's LQG/LTR loop
:class:`~altitude_lqg.estimators.ltr.AltitudeEstimator`. Message callbacks convert and submit measurements,
the tick (a timer at ``rate_hz``, or in lockstep one tick per /clock message) calls
``estimator.tick(now)`` and publishes ``thrust_cmd``. Parameters are validated before they are declared
or set (the on-set callback builds the new configuration and rejects it with the reason if it is
invalid, leaving the node unchanged); the post-set callback applies them.

Order within a lockstep tick: the simulator publishes the sensor samples of t_k before /clock t_k;
one participant's messages reach this node in order, and the executor serves the sensor
subscriptions before the /clock subscription (creation order), so samples released at t_k are
applied in the command of tick k.

    altitude-lqg controller [--ros-args -p sensor_source:=slam -p lockstep:=true -p use_sim_time:=true ...]

This module is the entry point and imports neither rclpy nor scipy (``--help`` answers at once, and
SIGINT is handled from the start); the node class is
:class:`altitude_lqg.nodes.controller_ros.AltitudeControllerNode`, its parameters are
``altitude_lqg.config.params.CONTROLLER``, parameters -> core configuration and gains in
:mod:`altitude_lqg.nodes.controller_config`.
"""

from __future__ import annotations

import sys

from altitude_lqg.config import params

USAGE = "\n".join(
    [
        __doc__.split("\n\n")[0],
        "",
        "usage: controller [--ros-args -p NAME:=VALUE ... | --params-file FILE]",
        "",
        *params.usage_lines("controller"),
        "  qos_overrides.<topic>.{subscription,publisher}.{reliability,depth,history,durability}: rclpy's QoS",
        "    overriding, for every subscription and publisher (read-only, at start-up)",
        "Topics: sub altitude_setpoint (std_msgs/Float64, m above the start point), sensors/pressure",
        "  (sensor_msgs/FluidPressure), sensors/gps (sensor_msgs/NavSatFix), slam/pose (geometry_msgs/",
        "  PoseStamped, nav_msgs/Odometry or geometry_msgs/PoseWithCovarianceStamped), /clock (lockstep); a",
        "  positive variance in a message is that sample's noise; pub thrust_cmd (std_msgs/Float64, [0, 1]),",
        "  thrust_setpoint (geometry_msgs/Vector3Stamped, vector.z = thrust_cmd, stamp = the tick's time),",
        "  altitude_estimate (nav_msgs/Odometry, with the z and z' variances), controller_state",
        "  (std_msgs/Float64MultiArray),",
        "  /diagnostics (diagnostic_msgs/DiagnosticArray).",
        "Switch the source in flight: ros2 param set /altitude_controller sensor_source gps",
    ]
)


def parameter_table() -> list[tuple[str, object, params.Param]]:
    """(name, default, spec entry) of every controller parameter."""
    return [(p.name, p.default, p) for p in params.node_params("controller")]


def make_node() -> object:
    from altitude_lqg.nodes.controller_ros import AltitudeControllerNode

    return AltitudeControllerNode()


def main(argv: list[str] | None = None) -> int:
    from altitude_lqg.nodes.common import run_node

    return run_node("controller", argv, USAGE, make_node)


if __name__ == "__main__":
    sys.exit(main())
