"""`controller` (node `altitude_controller`): the LQG/LTR altitude controller as a ROS 2 node.

A thin wrapper of :class:`~altitude_lqg.estimator.AltitudeEstimator`: message callbacks convert and
submit measurements, the tick (a timer at ``rate_hz``, or in lockstep one tick per /clock message)
calls ``estimator.tick(now)`` and publishes ``thrust_cmd``. Parameters are validated before they are
declared or set (the on-set callback builds the new configuration and rejects it with the reason if
it is invalid, leaving the node unchanged); the post-set callback applies them.

Order within a lockstep tick: the simulator publishes the sensor samples of t_k before /clock t_k;
one participant's messages reach this node in order, and the executor serves the sensor
subscriptions before the /clock subscription (creation order), so samples released at t_k are
applied in the command of tick k.

    altitude-lqg controller [--ros-args -p sensor_source:=slam -p lockstep:=true -p use_sim_time:=true ...]

This module is the entry point and imports no rclpy (``--help`` answers without it); the node class
is :class:`altitude_lqg.nodes.controller_ros.AltitudeControllerNode`, its parameters are
``altitude_lqg.params.CONTROLLER``.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from typing import Any

from altitude_lqg import params
from altitude_lqg.design import DesignWeights, DigitalGains, design
from altitude_lqg.errors import UserError
from altitude_lqg.estimator import EstimatorConfig, SourceSettings
from altitude_lqg.gains_io import gains_from_dict, load_gains_file
from altitude_lqg.model import load_plant
from altitude_lqg.sensors import DEFAULT_SENSORS, SOURCES

NODE_NAME = "altitude_controller"
STATE_LABELS = (
    "z_hat_m",
    "v_hat_mps",
    "thrust_hat_n",
    "integrator_m_s",
    "thrust_cmd",
    "reference_m",
    "setpoint_m",
    "failsafe",
)

USAGE = "\n".join(
    [
        __doc__.split("\n\n")[0],
        "",
        "usage: controller [--ros-args -p NAME:=VALUE ... | --params-file FILE]",
        "",
        *params.usage_lines("controller"),
        "  qos_overrides.<topic>.subscription.{reliability,depth,history,durability}: rclpy's QoS overriding",
        "Topics: sub altitude_setpoint (std_msgs/Float64, m above the start point), sensors/pressure",
        "  (sensor_msgs/FluidPressure), sensors/gps (sensor_msgs/NavSatFix), slam/pose (geometry_msgs/",
        "  PoseStamped or nav_msgs/Odometry), /clock (lockstep); pub thrust_cmd (std_msgs/Float64, [0, 1]),",
        "  thrust_setpoint (geometry_msgs/Vector3Stamped, vector.z = thrust_cmd, stamp = the tick's time),",
        "  altitude_estimate (nav_msgs/Odometry), controller_state (std_msgs/Float64MultiArray),",
        "  /diagnostics (diagnostic_msgs/DiagnosticArray).",
        "Switch the source in flight: ros2 param set /altitude_controller sensor_source gps",
    ]
)


def parameter_table() -> list[tuple[str, object, params.Param]]:
    """(name, default, spec entry) of every controller parameter."""
    return [(p.name, p.default, p) for p in params.node_params("controller")]


def config_from(values: dict[str, object]) -> EstimatorConfig:
    """EstimatorConfig from parameter values, each set on the core field its spec entry names.

    The core's ``__post_init__`` checks (ranges, choices, cross-field rules) raise UserError with the reason.
    """
    top: dict[str, object] = {}
    per: dict[str, dict[str, dict[str, object]]] = {s: {"SensorSpec": {}, "SourceSettings": {}} for s in SOURCES}
    for p in params.node_params("controller"):
        if not p.field:
            continue
        cls, attr = p.field.split(".", 1)
        value = values[p.name]
        if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
            value = tuple(value)  # type: ignore[arg-type]
        if cls == "EstimatorConfig":
            top[attr] = value
        else:
            per[p.source][cls][attr] = value
    sources = {
        s: SourceSettings(replace(DEFAULT_SENSORS[s], **per[s]["SensorSpec"]), **per[s]["SourceSettings"])  # type: ignore[arg-type]
        for s in SOURCES
    }
    return EstimatorConfig(sources=sources, **top)  # type: ignore[arg-type]


GAINS_SECTIONS = ("gains", "plant", "weights")


def gains_from_overrides(overrides: dict[str, Any]) -> DigitalGains | None:
    """Gains from parameter overrides ``gains.*``, ``plant.*``, ``weights.*`` (the gains file given with
    ``--params-file``), or None if there are none. Raises UserError naming a missing or bad entry."""
    if not any(k.split(".", 1)[0] == "gains" for k in overrides):
        return None
    sections: dict[str, dict[str, Any]] = {k: {} for k in GAINS_SECTIONS}
    for key, value in overrides.items():
        head, _, tail = key.partition(".")
        if head in sections and tail:
            sections[head][tail] = list(value) if isinstance(value, (list, tuple)) else value
    return gains_from_dict({"/**": {"ros__parameters": sections}})


def load_gains(
    gains_file: str, plant_file: str, rate_hz: float, overrides: dict[str, Any] | None = None
) -> DigitalGains:
    """The flown gains: ``gains_file``, else a gains file passed with --params-file, else a start-up design."""
    gains = load_gains_file(gains_file) if gains_file else gains_from_overrides(overrides or {})
    if gains is None:
        return design(load_plant(plant_file or None).nominal, DesignWeights(), rate_hz)
    if abs(gains.rate_hz - rate_hz) > 1e-6 * rate_hz:
        where = gains_file or "the --params-file gains"
        raise UserError(f"{where} are for {gains.rate_hz:g} Hz but rate_hz is {rate_hz:g}")
    return gains


def make_node() -> object:
    from altitude_lqg.nodes.controller_ros import AltitudeControllerNode

    return AltitudeControllerNode()


def main(argv: list[str] | None = None) -> int:
    from altitude_lqg.nodes.common import run_node

    return run_node("controller", argv, USAGE, make_node)


if __name__ == "__main__":
    sys.exit(main())
