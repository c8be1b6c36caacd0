"""The parameters of the `controller` and `plant_simulator` nodes, each declared once, and their rules; no ROS.

One :class:`Param` per parameter: name, default, unit, range or choices, read-only, description and
the core field it sets (``"EstimatorConfig.gate_sigma"``, ``"SensorSpec.rate_hz"``; '' for what only
the node uses, such as topic names). Names with ``{s}`` stand for one parameter per altitude source
(``pressure.rate_hz``, ``gps.rate_hz``, ...). Everything else follows from these tables:

- the nodes' parameter descriptors and ``--help`` text (:func:`usage_lines`);
- the range and choice checks: :func:`check_fields` is what ``EstimatorConfig``, ``SourceSettings``
  and ``SensorSpec`` call in ``__post_init__``, so the core and the node apply one rule;
- ``config/controller.yaml``, ``config/simulator.yaml`` and the parameter tables of ``docs/nodes.md``
  (``python -m altitude_lqg.config.params --write`` regenerates them, ``--check`` compares).

A default given as :data:`CORE` is read from the core field (``EstimatorConfig()``,
``default_sources()``, ``DEFAULT_SENSORS``), so a default lives in one place. Adding a parameter is
one entry here plus the core field.

Ranges are closed intervals, as ROS parameter ranges are.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, fields
from typing import Any

from altitude_lqg.core.errors import UserError

MAX_RATE_MARGIN = 0.9  # the highest TrajectoryLimits.rate_margin (the trajectory reads it from here)

SOURCE_NAMES = ("pressure", "gps", "slam", "px4")  # = sensors.SOURCES (the sensors import this module)
SLAM_MSG_TYPES = ("pose", "odometry", "pose_with_covariance")
CORE: Any = object()  # default: the core field's default
ESTIMATORS = ("fused", "ltr")  # the controller's ``estimator`` choices
FUSED: tuple[str, ...] = ("fused",)
LTR: tuple[str, ...] = ("ltr",)


@dataclass(frozen=True)
class Param:
    """One node parameter (see the module docstring)."""

    name: str
    description: str
    default: Any = CORE
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = False
    field: str = ""
    source: str = ""  # set when ``{s}`` is expanded
    source_defaults: tuple[tuple[str, Any], ...] = ()  # per-source exceptions to ``default``
    frame: str = ""  # "id": a tf2 frame id (no leading '/', no spaces, not empty); "prefix": may be empty
    # the controller estimators that read it; a writable one that the running estimator does not read is
    # refused at run time and warned about at start-up when not at its default (refusal, unread_settings)
    estimators: tuple[str, ...] = ESTIMATORS
    source_estimators: tuple[tuple[str, tuple[str, ...]], ...] = ()  # per-source exceptions to ``estimators``

    @property
    def integer(self) -> bool:
        return isinstance(self.default, int) and not isinstance(self.default, bool)

    @property
    def numeric(self) -> bool:
        return self.lo is not None

    @property
    def labelled(self) -> str:
        """The description, led by the one estimator that reads it (``fused: ...``, ``ltr: ...``)."""
        return f"{self.estimators[0]}: {self.description}" if len(self.estimators) == 1 else self.description

    def text(self) -> str:
        """Description with the unit, for descriptors, YAML comments and the help."""
        return f"{self.labelled} [{self.unit}]" if self.unit else self.labelled


def _p(name: str, description: str, **kw: Any) -> Param:
    return Param(name, description, **kw)


def _f(name: str, description: str, **kw: Any) -> Param:
    """A parameter only ``estimator: fused`` reads."""
    return Param(name, description, estimators=FUSED, **kw)


def _l(name: str, description: str, **kw: Any) -> Param:
    """A parameter only ``estimator: ltr`` (the paper's loop) reads."""
    return Param(name, description, estimators=LTR, **kw)


# -- the controller (node altitude_controller) ------------------------------------------------

CONTROLLER: tuple[Param, ...] = (
    _p("gains_file", "gains file written by `design` ('' = design at start-up)", default="", read_only=True),
    _p("plant_file", "plant file for the start-up design ('' = packaged)", default="", read_only=True),
    _p("rate_hz", "control rate", default=1000.0, unit="Hz", lo=10.0, hi=10000.0, read_only=True),
    _p("lockstep", "tick once per /clock message (simulator lockstep)", default=False, read_only=True),
    _p("sensor_source", "altitude source", choices=SOURCE_NAMES, field="EstimatorConfig.sensor_source"),
    _p(
        "source_priority",
        "fallback order when the source times out (names from sensor_source's choices, no repeats)",
        choices=SOURCE_NAMES,
        field="EstimatorConfig.source_priority",
    ),
    _p("pressure_topic", "FluidPressure topic", default="sensors/pressure", read_only=True),
    _p("gps_topic", "NavSatFix topic", default="sensors/gps", read_only=True),
    _p("gps_velocity_topic", "GPS vertical velocity (geometry_msgs/TwistStamped, twist.linear.z up, stamped as the"
       " fix)", default="sensors/gps/velocity", read_only=True),
    _p("slam_topic", "SLAM pose topic", default="slam/pose", read_only=True),
    _p("slam_msg_type", "message type on slam_topic: geometry_msgs/PoseStamped, nav_msgs/Odometry or"
       " geometry_msgs/PoseWithCovarianceStamped (the last two: a positive pose covariance[14] is that sample's"
       " variance)", default="pose", choices=SLAM_MSG_TYPES, read_only=True),
    _p(
        "px4_topic",
        "PX4 altitude topic (geometry_msgs/PoseWithCovarianceStamped, as px4_bridge publishes: z up, "
        "covariance[14] = epv^2, stamp = PX4's sample time)",
        default="px4/altitude",
        read_only=True,
    ),
    _p(
        "px4_state_topic",
        "PX4's state from px4_bridge (std_msgs/Float64MultiArray [engaged, armed, landed, nav_state, "
        "thrust_flown]): while PX4 does not fly the commands the estimator holds (no integration, no phase "
        "change; '' = off)",
        default="px4/state",
        read_only=True,
    ),
    _p(
        "px4_state_timeout_s",
        "px4_state_topic silent this long after it has spoken: held (the bridge is gone)",
        default=0.5,
        unit="s",
        lo=0.05,
        hi=10.0,
    ),
    _p(
        "reference_pressure_pa",
        "pressure at altitude 0 (0 = first sample, else within the valid pressures from 1000 Pa)",
        default=0.0,
        unit="Pa",
        lo=0.0,
        hi=2e5,
        read_only=True,
    ),
    _p("gps_home_samples", "GPS fixes averaged for the home altitude", default=10, lo=1, hi=10000, read_only=True),
    _p(
        "gate_sigma",
        "innovation gate, multiples of the innovation std",
        lo=1.0,
        hi=1000.0,
        field="EstimatorConfig.gate_sigma",
    ),
    _p(
        "gate_max_consecutive",
        "gated samples in a row that mark a source faulted",
        lo=1,
        hi=100000,
        field="EstimatorConfig.gate_max_consecutive",
    ),
    _p(
        "max_measurement_age_s",
        "older stamps are rejected",
        unit="s",
        lo=0.001,
        hi=60.0,
        field="EstimatorConfig.max_measurement_age_s",
    ),
    _p(
        "future_tolerance_s",
        "stamps this far ahead are accepted",
        unit="s",
        lo=0.0,
        hi=10.0,
        field="EstimatorConfig.future_tolerance_s",
    ),
    _p(
        "recovery_s",
        "requested source must deliver this long before it takes over again after a fallback",
        unit="s",
        lo=0.0,
        hi=600.0,
        field="EstimatorConfig.recovery_s",
    ),
    _p(
        "min_switch_samples",
        "a planned switch waits until the new source's offset has this many samples (fused: a source faulted in"
        " flight is the height reference again after this many samples since its re-anchoring)",
        lo=1,
        hi=1000000,
        field="EstimatorConfig.min_switch_samples",
    ),
    _p(
        "min_altitude_m",
        "lowest setpoint (below max_altitude_m)",
        unit="m above start",
        lo=-1e4,
        hi=1e4,
        field="EstimatorConfig.min_altitude_m",
    ),
    _p(
        "max_altitude_m",
        "highest setpoint",
        unit="m above start",
        lo=-1e4,
        hi=1e4,
        field="EstimatorConfig.max_altitude_m",
    ),
    _p(
        "max_climb_rate_mps",
        "climb rate limit (estimator ltr: of the setpoint, 0 = none; fused: of the trajectory, which cruises at"
        " (1 - rate_margin) of it, 0 = the trajectory's default {climb_rate_mps:g} m/s; set in"
        " flight: from the next tick)",
        unit="m/s",
        lo=0.0,
        hi=100.0,
        field="EstimatorConfig.max_climb_rate_mps",
    ),
    _p(
        "failsafe_margin",
        "no source: thrust u_trim - margin (slow descent)",
        lo=0.0,
        hi=0.5,
        field="EstimatorConfig.failsafe_margin",
    ),
    _l(
        "failsafe_ramp_s",
        "ramp time into the failsafe thrust",
        unit="s",
        lo=0.001,
        hi=60.0,
        field="EstimatorConfig.failsafe_ramp_s",
    ),
    _l(
        "failsafe_descent_mps",
        "descent rate held on the dead-reckoned velocity with no source (the fused estimator holds the altitude)",
        unit="m/s",
        lo=0.0,
        hi=5.0,
        field="EstimatorConfig.failsafe_descent_mps",
    ),
    _p(
        "failsafe_dead_reckoning_s",
        "no source: how long the dead-reckoned velocity is trusted",
        unit="s",
        lo=0.0,
        hi=60.0,
        field="EstimatorConfig.failsafe_dead_reckoning_s",
    ),
    _l(
        "gate_settle_s",
        "no innovation gating this long after a re-synchronisation",
        unit="s",
        lo=0.0,
        hi=60.0,
        field="EstimatorConfig.gate_settle_s",
    ),
    _p(
        "reference_time_constant_s",
        "setpoint prefilter time constant (0 = the paper's plain feed-forward, -1 = the gains file's, "
        "which `design --search` may set; nothing between -1 and 0)",
        unit="s",
        lo=-1.0,
        hi=60.0,
        read_only=True,
        field="EstimatorConfig.reference_time_constant_s",
    ),
    _p("u_min", "lowest thrust command (below u_max)", lo=0.0, hi=1.0, read_only=True, field="EstimatorConfig.u_min"),
    _p("u_max", "highest thrust command", lo=0.0, hi=1.0, read_only=True, field="EstimatorConfig.u_max"),
    _p(
        "estimate_rate_hz",
        "altitude_estimate / controller_state rate",
        default=50.0,
        unit="Hz",
        lo=0.1,
        hi=10000.0,
        read_only=True,
    ),
    _p("diagnostics_rate_hz", "/diagnostics rate", default=2.0, unit="Hz", lo=0.1, hi=100.0, read_only=True),
    _p("frame_prefix", "prepended to every frame id the node publishes (several vehicles: 'uav1/')", default="",
       read_only=True, frame="prefix"),
    _p("frame_id", "frame_id of altitude_estimate (its pose's frame)", default="odom", read_only=True, frame="id"),
    _p("child_frame_id", "the vehicle's frame: child_frame_id of altitude_estimate, whose twist is in it (the"
       " estimate's orientation is the identity, so its axes are frame_id's: twist.linear.z is the vertical rate;"
       " name a gravity-aligned frame of the vehicle if its base_link tilts in tf), and thrust_setpoint's frame",
       default="base_link", read_only=True, frame="id"),
    # -- the fused estimator and the flight controller (estimator: fused); read-only: set at start-up
    _p(
        "estimator",
        "fused (every healthy source in one filter, sensor_source = the height reference) or ltr (the paper's"
        " observer on the active source)",
        default="fused",
        choices=("fused", "ltr"),
        read_only=True,
    ),
    _f("force_noise_n", "calm-air white force noise on the vertical motion with a precise source (SLAM,"
       " px4) healthy", unit="N s^0.5", lo=0.0, hi=1e3, read_only=True, field="ForceModel.precise.force_noise_n"),
    _f("disturbance_rw_n", "calm-air random walk of the disturbance (trim) state with a precise source"
       " healthy", unit="N/s^0.5", lo=0.0, hi=1e3, read_only=True, field="ForceModel.precise.disturbance_rw_n"),
    _f("barometer_force_noise_n", "calm-air white force noise with the barometer the most precise healthy"
       " source", unit="N s^0.5", lo=0.0, hi=1e3, read_only=True, field="ForceModel.barometer.force_noise_n"),
    _f("barometer_disturbance_rw_n", "calm-air disturbance random walk with the barometer the most precise"
       " healthy source", unit="N/s^0.5", lo=0.0, hi=1e3, read_only=True,
       field="ForceModel.barometer.disturbance_rw_n"),
    _f("fast_force_noise_n", "the adaptation's fastest white force noise (a gust: the precise and the"
       " barometer classes)", unit="N s^0.5", lo=0.0, hi=1e3, read_only=True,
       field="ForceModel.fast.fast_force_noise_n"),
    _f("fast_disturbance_rw_n", "the adaptation's fastest disturbance random walk (the stiffer, the smaller"
       " a gust's peak and the noisier the command in it)", unit="N/s^0.5", lo=0.0, hi=1e3, read_only=True,
       field="ForceModel.fast.fast_disturbance_rw_n"),
    _f("thrust_noise_n", "white noise on the thrust lag", unit="N s^0.5", lo=0.0, hi=1e4, read_only=True,
       field="FusedSettings.thrust_noise_n"),
    _f("drag_uncertainty_n_s_per_m", "drag uncertainty; in a manoeuvre the disturbance's random walk grows"
       " by it times the planned acceleration", unit="N s/m", lo=0.0, hi=1e3, read_only=True,
       field="FusedSettings.drag_uncertainty_n_s_per_m"),
    _f("gps_only_disturbance_rw_n", "disturbance random walk while GPS is the only source (not adapted)",
       unit="N/s^0.5", lo=0.0, hi=1e3, read_only=True, field="ForceModel.gps.disturbance_rw_n"),
    _f("gps_only_force_noise_n", "white force noise while GPS is the only source (not adapted)",
       unit="N s^0.5", lo=0.0, hi=1e3, read_only=True, field="ForceModel.gps.force_noise_n"),
    _f("precise_position_weight", "LQR position weight q_z flown with a precise source healthy (0: the"
       " gains' own; stiffer: a gust's peak falls, the command's noise grows; docs/nodes.md)", lo=0.0, hi=1e6,
       read_only=True, field="PositionWeight.precise"),
    _f("barometer_position_weight", "the same with the barometer the most precise healthy source",
       lo=0.0, hi=1e6, read_only=True, field="PositionWeight.barometer"),
    _f("adaptation", "adapt the force model to the innovations (calm air quiet, fast in a gust); false:"
       " the calm setting always", read_only=True, field="AdaptationSettings.enabled"),
    _f("adaptation_threshold", "innovation evidence (in sigmas of its own noise) above which the force"
       " model leaves the calm setting", lo=0.5, hi=100.0, read_only=True, field="AdaptationSettings.threshold"),
    _f("adaptation_full", "evidence at which the fastest setting is flown", lo=0.6, hi=200.0,
       read_only=True, field="AdaptationSettings.full"),
    _f("adaptation_release_s", "time constant of the return to the calm setting once the evidence is gone",
       unit="s", lo=0.01, hi=1e3, read_only=True, field="AdaptationSettings.release_s"),
    _f("height_reset_s", "a height reference failing the gate this long with no source to contradict it"
       " is reset to (EKF2's reset after a sustained failure)", unit="s", lo=0.05, hi=1e3, read_only=True,
       field="FusedSettings.height_reset_s"),
    _f("frame_samples", "reference samples averaged on the ground before take-off (frame zero)", lo=1,
       hi=100000, read_only=True, field="FusedSettings.frame_samples"),
    _f("initial_altitude_m", "start in the air at this altitude (0 = on the ground)", unit="m", lo=0.0,
       hi=1e4, read_only=True, field="FusedSettings.initial_altitude_m"),
    _f("max_descent_rate_mps", "trajectory descent rate", unit="m/s", lo=0.01, hi=50.0, read_only=True,
       field="TrajectoryLimits.descent_rate_mps"),
    _f("max_accel_mps2", "trajectory acceleration limit", unit="m/s^2", lo=0.01, hi=50.0, read_only=True,
       field="TrajectoryLimits.accel_mps2"),
    _f("max_jerk_mps3", "trajectory jerk limit", unit="m/s^3", lo=0.01, hi=1000.0, read_only=True,
       field="TrajectoryLimits.jerk_mps3"),
    _f("brake_fraction", "0 = the trajectory approaches a setpoint on its linear law (a slow tail); > 0 ="
       " on a braking curve at this fraction of max_accel_mps2 (a 2 m take-off within 5 cm in 2.7-3.5 s with a"
       " precise source instead of 5-6 s, at the cost of commands at the in-flight limit on the heaviest corners;"
       " docs/nodes.md)", lo=0.0, hi=1.0, read_only=True, field="TrajectoryLimits.brake_fraction"),
    _f("rate_margin", "the trajectory cruises at (1 - rate_margin) of its climb rate limit (max_climb_rate_mps,"
       " {climb_rate_mps:g} m/s when that is 0: {cruise_climb_mps:g} m/s by default) and of"
       " max_descent_rate_mps ({cruise_descent_mps:g} m/s by default; Table 1's slow motors overshoot"
       " the reference's rate by up to 20 %)", lo=0.0,
       hi=MAX_RATE_MARGIN, read_only=True, field="TrajectoryLimits.rate_margin"),
    _f("idle_thrust", "command on the ground (spool-up idle)", lo=0.0, hi=1.0, read_only=True,
       field="FlightLimits.idle_thrust"),
    _f("min_flight_thrust", "lowest command in flight (attitude authority)", lo=0.0, hi=1.0, read_only=True,
       field="FlightLimits.min_flight_thrust"),
    _f("max_flight_thrust", "highest command in flight (attitude headroom)", lo=0.0, hi=1.0, read_only=True,
       field="FlightLimits.max_flight_thrust"),
    _f("takeoff_altitude_m", "a setpoint above this takes off, at or below it lands", unit="m", lo=0.0,
       hi=100.0, read_only=True, field="FlightLimits.takeoff_altitude_m"),
    _f("spool_time_s", "spool-up ramp before the take-off climb", unit="s", lo=0.01, hi=60.0, read_only=True,
       field="FlightLimits.spool_time_s"),
    _f("landing_rate_mps", "descent rate of a landing", unit="m/s", lo=0.01, hi=10.0, read_only=True,
       field="FlightLimits.landing_rate_mps"),
    _f("touchdown_s", "time the touchdown conditions must hold", unit="s", lo=0.01, hi=10.0, read_only=True,
       field="FlightLimits.touchdown_s"),
    _f("takeoff_frame_std_m", "with GPS alone a take-off waits on the ground until the GPS home (the frame"
       " zero) is known to this std (beside frame_samples)", unit="m", lo=0.001, hi=100.0, read_only=True,
       field="FlightLimits.takeoff_frame_std_m"),
    _f("takeoff_frame_wait_s", "longest such wait (then it takes off in the frame it has)", unit="s",
       lo=0.0, hi=600.0, read_only=True, field="FlightLimits.takeoff_frame_wait_s"),
    _f("takeoff_accel_mps2", "the take-off climb's acceleration limit (at most max_accel_mps2), while the"
       " trim is learnt at lift-off", unit="m/s^2", lo=0.01, hi=50.0, read_only=True,
       field="FlightLimits.takeoff_accel_mps2"),
    _f("rolloff_hz", "corner of the command roll-off inside the loop (0 = none)", unit="Hz", lo=0.0,
       hi=500.0, read_only=True, field="FlightLimits.rolloff_hz"),
    _f("tracking_leash_m", "farthest the reference runs ahead of or behind the estimate while it moves (at"
       " least 3 sigma of the estimate)", unit="m", lo=0.001, hi=100.0, read_only=True,
       field="FlightLimits.tracking_leash_m"),
    _f("hover_leash_m", "the same with the reference at rest (in hover)", unit="m", lo=0.001, hi=100.0,
       read_only=True, field="FlightLimits.hover_leash_m"),
    _p(
        "{s}.rate_hz",
        "{s} sample rate the observer assumes (fused: pressure's and slam's only, in the variance floor of the force"
        " model when the adaptation rises in a gust)",
        unit="Hz",
        lo=0.01,
        hi=10000.0,
        field="SensorSpec.rate_hz",
        source_estimators=(("gps", LTR), ("px4", LTR)),
    ),
    _p("{s}.noise_std_m", "{s} altitude noise std; a sample whose message carries a positive variance (FluidPressure"
       " variance, NavSatFix position_covariance[8] of a known type, a pose covariance[14]) is weighed with that"
       " instead by the fused estimator (the LTR observer's gains are fixed per source: it uses this)", unit="m",
       lo=1e-6, hi=1000.0, field="SensorSpec.noise_std_m"),
    _l(
        "{s}.input_noise_scale",
        "{s} observer LTR input-noise weight (1 = full recovery)",
        lo=1e-15,
        hi=1e3,
        field="SensorSpec.input_noise_scale",
    ),
    _f("gps.velocity_noise_std_mps", "noise of the GPS vertical velocity (gps_velocity_topic; 0 = not fused)",
       unit="m/s", lo=0.0, hi=100.0, read_only=True, field="SensorSpec.velocity_noise_std_mps"),
    _p("{s}.timeout_s", "{s} timeout -> fallback", unit="s", lo=0.001, hi=600.0, field="SourceSettings.timeout_s"),
    _l(
        "{s}.offset_time_constant_s",
        "{s} offset averaging window for bumpless switching",
        unit="s",
        lo=0.001,
        hi=1e5,
        field="SourceSettings.offset_time_constant_s",
    ),
    _l(
        "{s}.integrate_estimate",
        "{s} integrator on r - z_hat instead of r - y (for a noisy source)",
        field="SourceSettings.integrate_estimate",
    ),
    _f("{s}.bias_rw_m_per_sqrt_s", "{s} bias random walk", unit="m/s^0.5", lo=0.0, hi=100.0,
       read_only=True, field="FusedSettings.bias_rw_m_per_sqrt_s"),
    _f("{s}.latency_s", "{s} latency assumed for unstamped samples", unit="s", lo=0.0, hi=1.0,
       read_only=True, field="FusedSettings.latency_s"),
    _p(
        "{s}.freeze_samples",
        "{s}: identical values in a row that mean a stuck sensor (0 = off, else >= 2)",
        lo=0,
        hi=100000,
        field="SourceSettings.freeze_samples",
    ),
)

# -- the simulator (node plant_simulator) -----------------------------------------------------

PLANT_NAMES = ("m", "tau", "zeta", "tmax")  # = model.PARAMETER_NAMES

SIMULATOR: tuple[Param, ...] = (
    _p("lockstep", "publish /clock and advance one control period per thrust_cmd", default=False, read_only=True),
    _p(
        "control_rate_hz",
        "control period = 1/control_rate_hz",
        default=1000.0,
        unit="Hz",
        lo=1.0,
        hi=10000.0,
        read_only=True,
    ),
    _p(
        "physics_rate_hz",
        "plant integration rate, a multiple of control_rate_hz, >= 1000",
        default=1000.0,
        unit="Hz",
        lo=1000.0,
        hi=100000.0,
        read_only=True,
    ),
    _p(
        "duration_s",
        "stop after this much simulated time; 0 = run until stopped",
        default=0.0,
        unit="s",
        lo=0.0,
        hi=1e7,
    ),
    _p(
        "pause_at_s",
        "lockstep: stop advancing when the simulated time reaches this (0 = never); set it later to "
        "resume, e.g. after sending a setpoint at an exact time",
        default=0.0,
        unit="s",
        lo=0.0,
        hi=1e7,
    ),
    _p(
        "lockstep_resend_s",
        "lockstep: re-send /clock if no command within this wall time",
        default=1.0,
        unit="s",
        lo=0.01,
        hi=60.0,
    ),
    _p(
        "command_timeout_s",
        "real time: no fresh thrust command for this long -> command_timeout_action",
        default=0.5,
        unit="s",
        lo=0.001,
        hi=60.0,
    ),
    _p(
        "command_timeout_action",
        "what the vehicle does when the commands stop: zero = motors off (an ESC's signal-loss cut-off), "
        "hold = keep the last command",
        default="zero",
        choices=("zero", "hold"),
    ),
    _p("plant_file", "plant parameter file ('' = packaged config/plant.yaml)", default="", read_only=True),
    _p(
        "plant_draw",
        "nominal plant or a seeded random draw inside the Table 1 box",
        default="nominal",
        choices=("nominal", "random"),
        read_only=True,
    ),
    _p("seed", "seed of the plant draw, sensor noise and turbulence", default=0, lo=0, hi=2**31 - 1, read_only=True),
    *(
        _p(k, f"explicit plant parameter {k} (0 = from plant_draw)", default=0.0, lo=0.0, hi=1e4, read_only=True)
        for k in PLANT_NAMES
    ),
    _p(
        "initial_altitude_m",
        "initial altitude; 0 = on the ground, > 0 = hovering there",
        default=0.0,
        unit="m",
        lo=0.0,
        hi=1e4,
        read_only=True,
    ),
    _p("reference_pressure_pa", "static pressure at altitude 0", default=101325.0, unit="Pa", lo=1e3, hi=2e5,
       read_only=True),
    _p(
        "home_altitude_m",
        "GPS altitude (above mean sea level) of altitude 0",
        default=350.0,
        unit="m",
        lo=-500.0,
        hi=9000.0,
        read_only=True,
    ),
    _p("home_latitude_deg", "GPS latitude reported", default=47.0707, unit="deg", lo=-90.0, hi=90.0, read_only=True),
    _p("home_longitude_deg", "GPS longitude reported", default=15.4395, unit="deg", lo=-180.0, hi=180.0,
       read_only=True),
    _p(
        "ground_truth_rate_hz",
        "ground_truth publication rate (0 = every control period)",
        default=100.0,
        unit="Hz",
        lo=0.0,
        hi=10000.0,
        read_only=True,
    ),
    _p("frame_prefix", "prepended to every frame id the node publishes (several vehicles: 'uav1/')", default="",
       read_only=True, frame="prefix"),
    _p("frame_id", "frame_id of ground_truth, slam/pose and px4/altitude", default="odom", read_only=True, frame="id"),
    _p("child_frame_id", "the vehicle's frame: child_frame_id of ground_truth (and of slam/pose as Odometry)",
       default="base_link", read_only=True, frame="id"),
    _p("pressure.frame_id", "frame_id of the barometer's FluidPressure", default="baro", read_only=True, frame="id"),
    _p("gps.frame_id", "frame_id of the GPS fixes and their velocity", default="gps", read_only=True, frame="id"),
    _p("slam_msg_type", "message type on slam_topic (odometry and pose_with_covariance carry the noise variance in"
       " pose covariance[14])", default="pose", choices=SLAM_MSG_TYPES, read_only=True),
    _p("thrust_topic", "thrust command subscription (std_msgs/Float64)", default="thrust_cmd", read_only=True),
    _p(
        "thrust_setpoint_topic",
        "stamped thrust command subscription (geometry_msgs/Vector3Stamped), preferred in real time",
        default="thrust_setpoint",
        read_only=True,
    ),
    _p("ground_truth_topic", "true state publication", default="ground_truth", read_only=True),
    _p("pressure_topic", "barometer publication", default="sensors/pressure", read_only=True),
    _p("gps_topic", "GPS publication", default="sensors/gps", read_only=True),
    _p("gps_velocity_topic", "GPS vertical velocity publication (TwistStamped, with each fix)",
       default="sensors/gps/velocity", read_only=True),
    _p("slam_topic", "SLAM pose publication", default="slam/pose", read_only=True),
    _p("px4_topic", "PX4-style altitude publication (PoseWithCovarianceStamped)", default="px4/altitude",
       read_only=True),
    _p("wind.steady_mps", "steady vertical wind, positive up", default=0.0, unit="m/s", lo=-20.0, hi=20.0,
       read_only=True),
    _p(
        "wind.gust_start_s",
        "1-cosine gust start times (empty list: [] is not typed in ROS, so gusts with amplitude 0 are none)",
        default=[0.0],
        unit="s",
        read_only=True,
    ),
    _p("wind.gust_duration_s", "gust durations", default=[1.0], unit="s", read_only=True),
    _p("wind.gust_amplitude_mps", "gust peak amplitudes", default=[0.0], unit="m/s", read_only=True),
    _p("wind.turbulence_sigma_mps", "Dryden turbulence std", default=0.0, unit="m/s", lo=0.0, hi=10.0,
       read_only=True),
    _p("wind.turbulence_length_m", "Dryden scale length L", default=10.0, unit="m", lo=0.1, hi=1000.0,
       read_only=True),
    _p(
        "wind.airspeed_mps",
        "speed carrying the turbulence past the vehicle",
        default=5.0,
        unit="m/s",
        lo=0.1,
        hi=100.0,
        read_only=True,
    ),
    # px4 off: a simulated vehicle carries the three raw sensors; px4 stands in for PX4's estimate
    _p("{s}.enabled", "publish the {s} sensor", default=True, source_defaults=(("px4", False),)),
    _p("{s}.rate_hz", "{s} sample rate", unit="Hz", lo=0.01, hi=10000.0, field="SensorSpec.rate_hz"),
    _p("{s}.noise_std_m", "{s} white altitude noise std", unit="m", lo=1e-6, hi=1000.0, field="SensorSpec.noise_std_m"),
    _p("{s}.latency_s", "{s} delay of each sample", unit="s", lo=0.0, hi=5.0, field="SensorSpec.latency_s"),
    _p("gps.velocity_noise_std_mps", "GPS vertical velocity noise (published on gps_velocity_topic; 0 = none)",
       unit="m/s", lo=0.0, hi=100.0, field="SensorSpec.velocity_noise_std_mps"),
    _p(
        "{s}.drift_std_m_per_sqrt_s",
        "{s} random-walk bias",
        unit="m/sqrt(s)",
        lo=0.0,
        hi=10.0,
        field="SensorSpec.drift_std_m_per_sqrt_s",
    ),
    _p("{s}.dropout_rate_hz", "{s} dropouts per second", unit="1/s", lo=0.0, hi=10.0,
       field="SensorSpec.dropout_rate_hz"),
    _p("{s}.dropout_s", "{s} dropout length", unit="s", lo=0.0, hi=600.0, field="SensorSpec.dropout_s"),
    _p("{s}.bias_m", "fault injection: {s} altitude offset", default=0.0, unit="m", lo=-1e4, hi=1e4),
    _p("{s}.frozen", "fault injection: {s} repeats its last value", default=False),
)

NODES = {"controller": CONTROLLER, "simulator": SIMULATOR}


# -- the one rule per value (the core's __post_init__ and the node's on-set check) ------------


def check_value(label: str, value: Any, p: Param) -> None:
    """Range / choices of ``p`` on ``value`` (a sequence: each element); raises UserError naming ``label``."""
    if p.frame:
        check_frame(label, value, prefix=p.frame == "prefix")
    if p.choices:
        items = list(value) if isinstance(value, (list, tuple)) else [value]
        for v in items:
            if v not in p.choices:
                raise UserError(f"unknown {label} {v!r} (one of: {', '.join(p.choices)})")
    if p.lo is not None and p.hi is not None:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and p.lo <= value <= p.hi
        if not ok:
            raise UserError(f"{label} must be in [{p.lo:g}, {p.hi:g}], got {value!r}")
        if p.integer and not float(value).is_integer():
            raise UserError(f"{label} must be a whole number, got {value!r}")


def check_frame(label: str, value: Any, prefix: bool = False) -> None:
    """A tf2 frame id (or a prefix of one, which may be empty): no leading '/', no whitespace, not empty."""
    if not isinstance(value, str):
        raise UserError(f"{label} must be a string, got {value!r}")
    if (not value and not prefix) or value.startswith("/") or any(c.isspace() for c in value):
        what = "a frame prefix ('' or like 'uav1/')" if prefix else "a frame id (like 'base_link'), not empty"
        raise UserError(f"{label} must be {what}, with no leading '/' and no spaces; got {value!r}")


@functools.cache
def field_rules(cls_name: str) -> dict[str, Param]:
    """attribute -> the Param whose rule applies to core field ``cls_name.attribute``.

    Several parameters may set one field (``SensorSpec.rate_hz`` in both nodes); they must agree
    (a test checks it), and the first one is the rule.
    """
    out: dict[str, Param] = {}
    for table in NODES.values():
        for p in table:
            cls, _, attr = p.field.partition(".")
            if cls == cls_name and attr not in out:
                out[attr] = p
    return out


def check_fields(obj: object, prefix: str = "") -> None:
    """Check every field of dataclass ``obj`` that a parameter sets against that parameter's rule.

    ``prefix`` makes the message name the parameter (``"gps."`` for a source's settings).
    """
    rules = field_rules(type(obj).__name__)
    for f in fields(obj):  # type: ignore[arg-type]
        p = rules.get(f.name)
        if p is not None:
            check_value(prefix + f.name, getattr(obj, f.name), p)
