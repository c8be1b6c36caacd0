"""`plant_simulator`: the nonlinear plant, vertical wind and the three altitude sensors as a ROS 2 node.

The physics and the sensors live in :class:`altitude_lqg.sim.vehicle.SimulatedVehicle` (no rclpy,
unit-testable, with fault-injection hooks); the node class
:class:`altitude_lqg.nodes.simulator_ros.PlantSimulatorNode` only translates it to topics and
parameters (``altitude_lqg.config.params.SIMULATOR``). This entry module imports no rclpy, so ``--help``
answers without it.

Real time (``lockstep: false``): a wall timer at the control rate advances the plant to the wall
clock (catching up on late timer calls) under the latest command (zero-order hold): the stamped
``thrust_setpoint`` when it arrives (stale or out-of-order stamps are dropped, counted), else
``thrust_cmd``. No fresh command for ``command_timeout_s``: ``command_timeout_action`` (motors off
by default, as an ESC's signal-loss cut-off), counted.

Lockstep (``lockstep: true``, as PX4 SITL): the simulator owns the time and publishes ``/clock``.
Per control period k:  publish the sensor samples released at t_k, ``ground_truth`` (when due) and
then ``/clock`` = t_k; wait for one ``thrust_cmd``; integrate one control period under it; k += 1.
Start-up handshake: the first /clock is sent once the thrust command has a publisher and /clock and
every enabled sensor topic have a subscriber; the current clock is re-sent if no command arrives
within ``lockstep_resend_s`` of wall time.

    altitude-lqg plant_simulator [--ros-args -p lockstep:=true -p plant_draw:=random -p seed:=3 ...]
"""

from __future__ import annotations

import sys

from altitude_lqg.config import params

USAGE = "\n".join(
    [
        __doc__.split("\n\n")[0],
        "",
        "usage: plant_simulator [--ros-args -p NAME:=VALUE ... | --params-file FILE]",
        "",
        *params.usage_lines("simulator"),
        "  qos_overrides.<topic>.{subscription,publisher}.{reliability,depth,history,durability}: rclpy's QoS",
        "    overriding, for every subscription and publisher (read-only, at start-up)",
        "Topics: sub thrust_setpoint (geometry_msgs/Vector3Stamped, preferred), thrust_cmd (std_msgs/Float64);",
        "  pub sensors/pressure (sensor_msgs/FluidPressure), sensors/gps (sensor_msgs/NavSatFix), slam/pose",
        "  (geometry_msgs/PoseStamped), ground_truth (nav_msgs/Odometry), /clock (rosgraph_msgs/Clock,",
        "  lockstep only).",
    ]
)


def parameter_table() -> list[tuple[str, object, params.Param]]:
    """(name, default, spec entry) of every simulator parameter."""
    return [(p.name, p.default, p) for p in params.node_params("simulator")]


def make_node() -> object:
    from altitude_lqg.nodes.simulator_ros import PlantSimulatorNode

    return PlantSimulatorNode()


def main(argv: list[str] | None = None) -> int:
    from altitude_lqg.nodes.common import run_node

    return run_node("plant_simulator", argv, USAGE, make_node)


if __name__ == "__main__":
    sys.exit(main())
