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
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import replace
from typing import Any

from altitude_lqg.design import DesignWeights, DigitalGains, design, sensor_observer_gain
from altitude_lqg.errors import UserError
from altitude_lqg.estimator import (
    DEFAULT_FREEZE_SAMPLES,
    DEFAULT_INTEGRATE_ESTIMATE,
    DEFAULT_OFFSET_TIME_CONSTANT_S,
    DEFAULT_PRIORITY,
    DEFAULT_TIMEOUT_S,
    AltitudeEstimator,
    EstimatorConfig,
    GpsConverter,
    PressureConverter,
    SlamConverter,
    SourceSettings,
    check_source,
)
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
SOURCE_FIELDS = (
    "rate_hz",
    "noise_std_m",
    "input_noise_scale",
    "timeout_s",
    "offset_time_constant_s",
    "integrate_estimate",
    "freeze_samples",
)
# parameters of EstimatorConfig with the same name
CONFIG_FIELDS = (
    "gate_sigma",
    "gate_max_consecutive",
    "max_measurement_age_s",
    "future_tolerance_s",
    "recovery_s",
    "min_switch_samples",
    "min_altitude_m",
    "max_altitude_m",
    "max_climb_rate_mps",
    "failsafe_margin",
    "failsafe_ramp_s",
    "failsafe_descent_mps",
    "failsafe_dead_reckoning_s",
    "gate_settle_s",
    "reference_time_constant_s",
    "u_min",
    "u_max",
)

USAGE = (
    __doc__.split("\n\n")[0]
    + """

usage: controller [--ros-args -p NAME:=VALUE ... | --params-file FILE]

Parameters (docs/nodes.md documents each; config/controller.yaml lists the defaults):
  gains_file ('' = design at start-up from plant_file), plant_file, rate_hz (1000), lockstep,
  sensor_source (pressure|gps|slam), source_priority, pressure_topic, gps_topic, slam_topic,
  slam_msg_type (pose|odometry), reference_pressure_pa (0 = first sample), gps_home_samples,
  min_altitude_m, max_altitude_m, max_climb_rate_mps (0 = no limit), gate_sigma,
  gate_max_consecutive, max_measurement_age_s, recovery_s, failsafe_margin, failsafe_ramp_s,
  pressure|gps|slam.{rate_hz,noise_std_m,input_noise_scale,timeout_s,offset_time_constant_s,
  integrate_estimate,freeze_samples},
  estimate_rate_hz, diagnostics_rate_hz.
Topics: sub altitude_setpoint (std_msgs/Float64, m above the start point), sensors/pressure
  (sensor_msgs/FluidPressure), sensors/gps (sensor_msgs/NavSatFix), slam/pose (geometry_msgs/
  PoseStamped or nav_msgs/Odometry), /clock (lockstep); pub thrust_cmd (std_msgs/Float64, [0, 1]),
  altitude_estimate (nav_msgs/Odometry), controller_state (std_msgs/Float64MultiArray),
  /diagnostics (diagnostic_msgs/DiagnosticArray).
Switch the source in flight: ros2 param set /altitude_controller sensor_source gps
"""
)


def parameter_table() -> list[tuple[str, Any, dict[str, Any]]]:
    """(name, default, descriptor keyword arguments) of every controller parameter."""
    cfg = EstimatorConfig()
    t: list[tuple[str, Any, dict[str, Any]]] = [
        (
            "gains_file",
            "",
            {"description": "gains file written by `design` ('' = design at start-up)", "read_only": True},
        ),
        ("plant_file", "", {"description": "plant file for the start-up design ('' = packaged)", "read_only": True}),
        ("rate_hz", 1000.0, {"description": "control rate [Hz]", "read_only": True, "lo": 10.0, "hi": 10000.0}),
        ("lockstep", False, {"description": "tick once per /clock message (simulator lockstep)", "read_only": True}),
        ("sensor_source", cfg.sensor_source, {"description": "altitude source", "choices": SOURCES}),
        ("source_priority", list(DEFAULT_PRIORITY), {"description": "fallback order when the source times out"}),
        ("pressure_topic", "sensors/pressure", {"description": "FluidPressure topic", "read_only": True}),
        ("gps_topic", "sensors/gps", {"description": "NavSatFix topic", "read_only": True}),
        ("slam_topic", "slam/pose", {"description": "SLAM pose topic", "read_only": True}),
        (
            "slam_msg_type",
            "pose",
            {"description": "message type on slam_topic", "read_only": True, "choices": ("pose", "odometry")},
        ),
        (
            "reference_pressure_pa",
            0.0,
            {"description": "pressure at altitude 0 [Pa] (0 = first sample)", "read_only": True, "lo": 0.0, "hi": 2e5},
        ),
        (
            "gps_home_samples",
            10,
            {
                "description": "GPS fixes averaged for the home altitude",
                "read_only": True,
                "lo": 1,
                "hi": 10000,
                "integer": True,
            },
        ),
        (
            "gate_sigma",
            cfg.gate_sigma,
            {"description": "innovation gate, multiples of the innovation std", "lo": 1.0, "hi": 1000.0},
        ),
        (
            "gate_max_consecutive",
            cfg.gate_max_consecutive,
            {
                "description": "gated samples in a row that mark a source faulted",
                "lo": 1,
                "hi": 100000,
                "integer": True,
            },
        ),
        (
            "max_measurement_age_s",
            cfg.max_measurement_age_s,
            {"description": "older stamps are rejected [s]", "lo": 0.001, "hi": 60.0},
        ),
        (
            "future_tolerance_s",
            cfg.future_tolerance_s,
            {"description": "stamps this far ahead are accepted [s]", "lo": 0.0, "hi": 10.0},
        ),
        (
            "recovery_s",
            cfg.recovery_s,
            {
                "description": "requested source must deliver this long before it takes "
                "over again after a fallback [s]",
                "lo": 0.0,
                "hi": 600.0,
            },
        ),
        (
            "min_switch_samples",
            cfg.min_switch_samples,
            {
                "description": "a planned switch waits until the new source's offset has this many samples",
                "lo": 1,
                "hi": 1000000,
                "integer": True,
            },
        ),
        (
            "min_altitude_m",
            cfg.min_altitude_m,
            {"description": "lowest setpoint [m above start]", "lo": -1e4, "hi": 1e4},
        ),
        (
            "max_altitude_m",
            cfg.max_altitude_m,
            {"description": "highest setpoint [m above start]", "lo": -1e4, "hi": 1e4},
        ),
        (
            "max_climb_rate_mps",
            cfg.max_climb_rate_mps,
            {"description": "setpoint rate limit [m/s] (0 = none)", "lo": 0.0, "hi": 100.0},
        ),
        (
            "failsafe_margin",
            cfg.failsafe_margin,
            {"description": "no source: thrust u_trim - margin (slow descent)", "lo": 0.0, "hi": 0.5},
        ),
        (
            "failsafe_ramp_s",
            cfg.failsafe_ramp_s,
            {"description": "ramp time into the failsafe thrust [s]", "lo": 0.001, "hi": 60.0},
        ),
        (
            "failsafe_descent_mps",
            cfg.failsafe_descent_mps,
            {"description": "no source: descent rate held on the dead-reckoned velocity [m/s]", "lo": 0.0, "hi": 5.0},
        ),
        (
            "failsafe_dead_reckoning_s",
            cfg.failsafe_dead_reckoning_s,
            {"description": "no source: how long the dead-reckoned velocity is trusted [s]", "lo": 0.0, "hi": 60.0},
        ),
        (
            "gate_settle_s",
            cfg.gate_settle_s,
            {"description": "no innovation gating this long after a re-synchronisation [s]", "lo": 0.0, "hi": 60.0},
        ),
        (
            "reference_time_constant_s",
            cfg.reference_time_constant_s,
            {
                "description": "setpoint prefilter time constant [s] (0 = the paper's plain feed-forward, "
                "-1 = the one in the gains file)",
                "read_only": True,
                "lo": -1.0,
                "hi": 60.0,
            },
        ),
        ("u_min", cfg.u_min, {"description": "lowest thrust command", "read_only": True, "lo": 0.0, "hi": 1.0}),
        ("u_max", cfg.u_max, {"description": "highest thrust command", "read_only": True, "lo": 0.0, "hi": 1.0}),
        (
            "estimate_rate_hz",
            50.0,
            {
                "description": "altitude_estimate / controller_state rate [Hz]",
                "read_only": True,
                "lo": 0.1,
                "hi": 10000.0,
            },
        ),
        (
            "diagnostics_rate_hz",
            2.0,
            {"description": "/diagnostics rate [Hz]", "read_only": True, "lo": 0.1, "hi": 100.0},
        ),
        ("frame_id", "odom", {"description": "frame_id of altitude_estimate", "read_only": True}),
    ]
    for name in SOURCES:
        spec = DEFAULT_SENSORS[name]
        t += [
            (
                f"{name}.rate_hz",
                spec.rate_hz,
                {"description": f"{name} sample rate the observer assumes [Hz]", "lo": 0.01, "hi": 10000.0},
            ),
            (
                f"{name}.noise_std_m",
                spec.noise_std_m,
                {"description": f"{name} altitude noise std [m]", "lo": 1e-6, "hi": 1000.0},
            ),
            (
                f"{name}.input_noise_scale",
                spec.input_noise_scale,
                {"description": f"{name} observer LTR input-noise weight (1 = full recovery)", "lo": 1e-15, "hi": 1e3},
            ),
            (
                f"{name}.timeout_s",
                DEFAULT_TIMEOUT_S[name],
                {"description": f"{name} timeout -> fallback [s]", "lo": 0.001, "hi": 600.0},
            ),
            (
                f"{name}.offset_time_constant_s",
                DEFAULT_OFFSET_TIME_CONSTANT_S[name],
                {"description": f"{name} offset averaging window for bumpless switching [s]", "lo": 0.001, "hi": 1e5},
            ),
            (
                f"{name}.integrate_estimate",
                DEFAULT_INTEGRATE_ESTIMATE[name],
                {"description": f"{name}: integrator on r - z_hat instead of r - y (for a noisy source)"},
            ),
            (
                f"{name}.freeze_samples",
                DEFAULT_FREEZE_SAMPLES[name],
                {
                    "description": f"{name}: identical values in a row that mean a stuck sensor (0 = off)",
                    "lo": 0,
                    "hi": 100000,
                    "integer": True,
                },
            ),
        ]
    return t


def config_from(values: dict[str, Any]) -> EstimatorConfig:
    """EstimatorConfig from parameter values (raises UserError with the reason)."""
    sources = {}
    for name in SOURCES:
        spec = replace(
            DEFAULT_SENSORS[name],
            rate_hz=float(values[f"{name}.rate_hz"]),
            noise_std_m=float(values[f"{name}.noise_std_m"]),
            input_noise_scale=float(values[f"{name}.input_noise_scale"]),
        )
        if not (math.isfinite(spec.input_noise_scale) and spec.input_noise_scale > 0):
            raise UserError(f"{name}.input_noise_scale must be positive, got {spec.input_noise_scale}")
        sources[name] = SourceSettings(
            spec,
            float(values[f"{name}.timeout_s"]),
            float(values[f"{name}.offset_time_constant_s"]),
            bool(values[f"{name}.integrate_estimate"]),
            int(values[f"{name}.freeze_samples"]),
        )
    prio = tuple(str(s) for s in values["source_priority"])
    kwargs = {k: values[k] for k in CONFIG_FIELDS}
    ints = ("gate_max_consecutive", "min_switch_samples")
    return EstimatorConfig(
        sensor_source=check_source(values["sensor_source"]),
        source_priority=prio,
        sources=sources,
        **{k: (int(v) if k in ints else float(v)) for k, v in kwargs.items()},
    )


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


def _make_node_class() -> type:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from rcl_interfaces.msg import SetParametersResult
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import FluidPressure, NavSatFix
    from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

    from altitude_lqg.nodes.common import (
        PeriodStats,
        clock_qos,
        descriptor,
        reliable_qos,
        s_to_stamp,
        shutdown_safe,
        stamp_to_s,
        stream_qos,
    )

    table = parameter_table()
    defaults = {name: default for name, default, _ in table}

    class AltitudeControllerNode(Node):
        def __init__(self) -> None:
            super().__init__(NODE_NAME)
            self._values: dict[str, Any] = dict(defaults)
            self.estimator: AltitudeEstimator | None = None
            # validate before declaring, so -p and --params-file overrides are validated too
            self.add_on_set_parameters_callback(self._validate)
            self.add_post_set_parameters_callback(self._apply)
            self.declare_parameters("", [(n, v, descriptor(**kw)) for n, v, kw in table])
            self._values = {n: self.get_parameter(n).value for n in defaults}
            v = self._values
            self.rate_hz = float(v["rate_hz"])
            self.lockstep = bool(v["lockstep"])
            overrides = {k: p.value for k, p in getattr(self, "_parameter_overrides", {}).items()}
            gains = load_gains(v["gains_file"], v["plant_file"], self.rate_hz, overrides)
            self.gains = gains
            self._gains_origin = (
                f"from {v['gains_file']}"
                if v["gains_file"]
                else "from --params-file"
                if "gains.kd" in overrides
                else "designed at start-up"
            )
            try:
                self.estimator = AltitudeEstimator(gains, config_from(v))
            except UserError:
                raise
            except Exception as err:  # e.g. a Riccati solver failing for extreme noise settings
                raise UserError(f"observer design failed for these source settings: {err}") from None
            self.conv_pressure = PressureConverter(float(v["reference_pressure_pa"]))
            self.conv_gps = GpsConverter(home_samples=int(v["gps_home_samples"]))
            self.conv_slam = SlamConverter()
            qos = reliable_qos()
            # sensor subscriptions first: in one executor pass they are served before /clock (see module doc)
            self.create_subscription(FluidPressure, v["pressure_topic"], self._on_pressure, qos)
            self.create_subscription(NavSatFix, v["gps_topic"], self._on_gps, qos)
            slam_type = Odometry if v["slam_msg_type"] == "odometry" else PoseStamped
            self.create_subscription(slam_type, v["slam_topic"], self._on_slam, qos)
            self.create_subscription(Float64, "altitude_setpoint", self._on_setpoint, qos)
            self.thrust_pub = self.create_publisher(Float64, "thrust_cmd", stream_qos(self.lockstep))
            self.estimate_pub = self.create_publisher(Odometry, "altitude_estimate", qos)
            self.state_pub = self.create_publisher(Float64MultiArray, "controller_state", qos)
            self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
            self._estimate_period = 1.0 / float(v["estimate_rate_hz"])
            self._diag_period = 1.0 / float(v["diagnostics_rate_hz"])
            self._next_estimate = -math.inf
            self._next_diag = -math.inf
            self._last_tick_t: float | None = None
            self._thrust_msg = Float64(data=float(self.estimator.u))
            self._state_msg = Float64MultiArray()
            self._state_msg.layout.dim = [
                MultiArrayDimension(label=",".join(STATE_LABELS), size=len(STATE_LABELS), stride=len(STATE_LABELS))
            ]
            self.frame_id = v["frame_id"]
            # wall-clock statistics (benchmark and diagnostics)
            self.periods = PeriodStats()
            self.compute = PeriodStats()
            self.latency = PeriodStats()
            self.stamp_age = PeriodStats()
            self._pending_arrivals: list[float] = []
            self._last_wall: float | None = None
            self.late = 0
            self.missed = 0
            self.clock_repeats = 0
            self.clock_backwards = 0
            self._rate_window = (time.monotonic(), 0)
            self.achieved_rate_hz = math.nan
            self.ticks = 0
            if self.lockstep:
                self.create_subscription(Clock, "/clock", shutdown_safe(self._on_clock), clock_qos())
            else:
                self.create_timer(1.0 / self.rate_hz, shutdown_safe(self._on_timer))
            c = self.estimator.config
            self.get_logger().info(
                f"altitude controller at {self.rate_hz:g} Hz ({'lockstep on /clock' if self.lockstep else 'timer'}),"
                f" source {c.sensor_source}, fallback order {list(c.source_priority)}, "
                f"gains {self._gains_origin} "
                f"(kd={[round(float(k), 3) for k in gains.kd]})"
            )

        # -- parameters ----------------------------------------------------------------------------

        def _validate(self, params: list[Parameter]) -> SetParametersResult:
            merged = dict(self._values)
            for p in params:
                if p.name in defaults:
                    merged[p.name] = p.value
            try:
                for p in params:
                    if p.name == "sensor_source":
                        check_source(p.value)
                    if p.name == "slam_msg_type" and p.value not in ("pose", "odometry"):
                        raise UserError(f"slam_msg_type must be 'pose' or 'odometry', got {p.value!r}")
                    if p.name == "source_priority" and not isinstance(p.value, (list, tuple)):
                        raise UserError("source_priority must be a list of source names")
                cfg = config_from(merged)
                if float(merged["reference_pressure_pa"]) != 0.0:
                    PressureConverter(float(merged["reference_pressure_pa"]))
                if self.estimator is not None:
                    for name in SOURCES:
                        if any(p.name.startswith(name + ".") for p in params):
                            spec = cfg.sources[name].spec
                            try:
                                sensor_observer_gain(
                                    self.gains, spec.period_s, spec.noise_std_m, spec.input_noise_scale
                                )
                            except UserError:
                                raise
                            except Exception as err:
                                raise UserError(f"no observer for these {name} settings: {err}") from None
            except UserError as err:
                return SetParametersResult(successful=False, reason=str(err))
            except (TypeError, ValueError) as err:
                return SetParametersResult(successful=False, reason=f"bad parameter value: {err}")
            return SetParametersResult(successful=True)

        def _apply(self, params: list[Parameter]) -> None:
            try:
                self._apply_checked(params)
            except Exception as err:  # validated before; never let a parameter change kill the node
                self.get_logger().error(f"applying {[p.name for p in params]} failed: {err}")

        def _apply_checked(self, params: list[Parameter]) -> None:
            for p in params:
                if p.name in defaults:
                    self._values[p.name] = p.value
            est = self.estimator
            if est is None:
                return  # declaration: the constructor builds everything from the values
            names = {p.name for p in params}
            new = config_from(self._values)
            for name in SOURCES:
                if any(n.startswith(name + ".") for n in names):
                    est.set_source_settings(name, new.sources[name])
            if names & {"source_priority", *CONFIG_FIELDS}:
                est.config = replace(est.config, **{k: getattr(new, k) for k in (*CONFIG_FIELDS, "source_priority")})
                est.set_limits()  # re-clamp the setpoint to new limits
            if "sensor_source" in names:
                est.request_source(new.sensor_source)
                self.get_logger().info(f"sensor_source -> {new.sensor_source} (bumpless switch)")

        # -- inputs --------------------------------------------------------------------------------

        def _now(self) -> float:
            """Node clock [s]; in lockstep the time of the last /clock tick (so use_sim_time is optional)."""
            if self.lockstep:
                return 0.0 if self._last_tick_t is None else self._last_tick_t
            return self.get_clock().now().nanoseconds * 1e-9

        def _submit(self, source: str, value: float | str, stamp: Any) -> None:
            est = self.estimator
            st = stamp_to_s(stamp)
            reason = est.submit(source, value, st, self._now())
            if reason is None and not self.lockstep:
                self._pending_arrivals.append(time.monotonic())
                if st > 0:
                    self.stamp_age.add(time.time() - st)
            elif reason is not None and reason != "initialising":
                self.get_logger().warning(f"{source} sample rejected: {reason}", throttle_duration_sec=2.0)

        def _on_pressure(self, msg: FluidPressure) -> None:
            self._submit("pressure", self.conv_pressure(float(msg.fluid_pressure)), msg.header.stamp)

        def _on_gps(self, msg: NavSatFix) -> None:
            self._submit("gps", self.conv_gps(int(msg.status.status), float(msg.altitude)), msg.header.stamp)

        def _on_slam(self, msg: Any) -> None:
            pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
            self._submit("slam", self.conv_slam(float(pose.position.z)), msg.header.stamp)

        def _on_setpoint(self, msg: Float64) -> None:
            reason = self.estimator.set_setpoint(float(msg.data))
            if reason is not None:
                self.get_logger().warning(
                    f"setpoint {msg.data!r} {'clamped to' if reason == 'clamped' else 'rejected:'} "
                    f"{self.estimator.setpoint_m if reason == 'clamped' else reason}",
                    throttle_duration_sec=2.0,
                )

        # -- ticking -------------------------------------------------------------------------------

        def _on_clock(self, msg: Clock) -> None:
            t = stamp_to_s(msg.clock)
            if self._last_tick_t is not None and t <= self._last_tick_t:
                if t == self._last_tick_t:
                    # the simulator re-sent the clock (its command may be lost): answer it again
                    self.clock_repeats += 1
                    self.thrust_pub.publish(self._thrust_msg)
                else:
                    self.clock_backwards += 1
                    self.get_logger().warning(f"/clock went backwards to {t:.3f} s; ignored", throttle_duration_sec=2.0)
                return
            self._tick(t)

        def _on_timer(self) -> None:
            self._tick(self._now())

        def _tick(self, now: float) -> None:
            w0 = time.monotonic()
            if self._last_wall is not None:
                period = w0 - self._last_wall
                self.periods.add(period)
                nominal = 1.0 / self.rate_hz
                if period > 1.5 * nominal:
                    self.late += 1
                if period >= 2.0 * nominal:
                    self.missed += int(period / nominal) - 1
            self._last_wall = w0
            self._last_tick_t = now
            est = self.estimator
            u = est.tick(now)
            self._thrust_msg.data = float(u)
            self.thrust_pub.publish(self._thrust_msg)
            self.ticks += 1
            if self._pending_arrivals:
                # message arrival (callback) -> the thrust command that used it, published above
                w1 = time.monotonic()
                for arrival in self._pending_arrivals:
                    self.latency.add(w1 - arrival)
                self._pending_arrivals.clear()
            if est.events:
                for line in est.events:
                    self.get_logger().info(line)
                est.events.clear()
            if now >= self._next_estimate:
                self._next_estimate = max(self._next_estimate + self._estimate_period, now)
                self._publish_estimate(now)
            if now >= self._next_diag:
                self._next_diag = max(self._next_diag + self._diag_period, now)
                self._publish_diagnostics(now)
            self.compute.add(time.monotonic() - w0)

        # -- outputs -------------------------------------------------------------------------------

        def _publish_estimate(self, now: float) -> None:
            ctl = self.estimator.ctl
            m = Odometry()
            s_to_stamp(now, m.header.stamp)
            m.header.frame_id = self.frame_id
            m.child_frame_id = "base_link"
            m.pose.pose.position.z = float(ctl.z)
            m.pose.pose.orientation.w = 1.0
            m.twist.twist.linear.z = float(ctl.v)
            self.estimate_pub.publish(m)
            e = self.estimator
            self._state_msg.data = [
                float(ctl.z),
                float(ctl.v),
                float(ctl.dt_n + self.gains.hover_thrust_n),
                float(ctl.x_i),
                float(e.u),
                float(e.info.r_m),
                float(e.setpoint_m),
                1.0 if e.info.failsafe else 0.0,
            ]
            self.state_pub.publish(self._state_msg)

        def diagnostics_values(self, now: float) -> dict[str, str]:
            st = self.estimator.status(now)
            out = {k: (f"{v:.6g}" if isinstance(v, float) else str(v)) for k, v in st.items()}
            w0, n0 = self._rate_window
            wnow = time.monotonic()
            if wnow - w0 > 0.2:
                self.achieved_rate_hz = (self.ticks - n0) / (wnow - w0)
                self._rate_window = (wnow, self.ticks)
            p50, p99 = self.periods.percentiles(50, 99)
            c50, c99 = self.compute.percentiles(50, 99)
            l50, l99 = self.latency.percentiles(50, 99)
            a50, a99 = self.stamp_age.percentiles(50, 99)
            out.update(
                {
                    "tick.count": str(self.ticks),
                    "tick.rate_hz": f"{self.achieved_rate_hz:.1f}",
                    "tick.period_p50_ms": f"{p50 * 1e3:.3f}",
                    "tick.period_p99_ms": f"{p99 * 1e3:.3f}",
                    "tick.period_max_ms": f"{self.periods.max() * 1e3:.3f}",
                    "tick.late_1.5T": str(self.late),
                    "tick.missed_deadlines": str(self.missed),
                    "tick.compute_p50_us": f"{c50 * 1e6:.1f}",
                    "tick.compute_p99_us": f"{c99 * 1e6:.1f}",
                    "latency.sensor_to_thrust_p50_ms": f"{l50 * 1e3:.3f}",
                    "latency.sensor_to_thrust_p99_ms": f"{l99 * 1e3:.3f}",
                    "latency.samples": str(self.latency.count),
                    "latency.stamp_age_at_arrival_p50_ms": f"{a50 * 1e3:.3f}",
                    "latency.stamp_age_at_arrival_p99_ms": f"{a99 * 1e3:.3f}",
                    "clock.repeats": str(self.clock_repeats),
                    "clock.backwards": str(self.clock_backwards),
                }
            )
            return out

        def _publish_diagnostics(self, now: float) -> None:
            e = self.estimator
            values = self.diagnostics_values(now)
            if e.info.failsafe:
                level = DiagnosticStatus.ERROR
                msg = (
                    "waiting for the first altitude measurement"
                    if e.failsafe_entries == 0
                    else "failsafe descent: no altitude source"
                )
            elif e.active != e.requested:
                level = DiagnosticStatus.WARN
                msg = f"fallback: {e.active} active, {e.requested} unavailable"
            else:
                level = DiagnosticStatus.OK
                msg = f"{e.active} active"
            status = DiagnosticStatus(
                level=level,
                name=f"{self.get_fully_qualified_name()}: altitude estimator",
                message=msg,
                hardware_id="altitude_lqg",
                values=[KeyValue(key=k, value=v) for k, v in values.items()],
            )
            arr = DiagnosticArray(status=[status])
            s_to_stamp(now, arr.header.stamp)
            self.diag_pub.publish(arr)

    return AltitudeControllerNode


def make_node() -> Any:
    return _make_node_class()()


def main(argv: list[str] | None = None) -> int:
    from altitude_lqg.nodes.common import run_node

    return run_node("controller", argv, USAGE, make_node)


if __name__ == "__main__":
    sys.exit(main())
