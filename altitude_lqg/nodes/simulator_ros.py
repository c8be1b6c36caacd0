"""The simulator node class (rclpy): a :class:`SimulatedVehicle` on topics and parameters.

Started by :mod:`altitude_lqg.nodes.simulator_node` (the entry point; its docstring describes the
real-time and lockstep timing and the command handling).
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, NavSatFix, NavSatStatus
from std_msgs.msg import Float64

from altitude_lqg.config import params
from altitude_lqg.core.errors import UserError
from altitude_lqg.core.node_names import SIMULATOR_NODE as NODE_NAME
from altitude_lqg.nodes.common import (
    UNKNOWN_VARIANCE,
    declare_spec,
    diagonal_covariance,
    endpoint_qos,
    qos_overrides,
    reliable_qos,
    s_to_stamp,
    shutdown_safe,
    stamp_to_s,
    stream_qos,
    stream_subscription_qos,
)
from altitude_lqg.plant.model import PARAMETER_NAMES
from altitude_lqg.plant.sensors import DEFAULT_SENSORS, SOURCES, SensorSpec, pressure_altitude_scale_m_per_pa
from altitude_lqg.sim.vehicle import Sample, SensorFault, SimulatedVehicle, plant_from, wind_from

# source -> the SensorSpec fields its parameters <s>.<field> set (node_params gives each its source, a
# parameter of one source only as well: gps.velocity_noise_std_mps)
SENSOR_FIELDS: dict[str, tuple[str, ...]] = {
    s: tuple(
        p.name.split(".", 1)[1]
        for p in params.node_params("simulator")
        if p.field.startswith("SensorSpec.") and p.source == s
    )
    for s in SOURCES
}


def sensor_spec(values: dict[str, Any], name: str) -> SensorSpec:
    """The SensorSpec of source ``name`` from the simulator parameters (SensorSpec checks the ranges)."""
    return replace(DEFAULT_SENSORS[name], **{f: float(values[f"{name}.{f}"]) for f in SENSOR_FIELDS[name]})


def vehicle_from(values: dict[str, Any], rate: float, substeps: int) -> SimulatedVehicle:
    """The simulated vehicle the simulator parameters ``values`` describe."""

    def g(name: str) -> Any:
        return values[name]

    plant = plant_from(
        g("plant_file"),
        g("plant_draw"),
        int(g("seed")),
        {k: float(g(k)) for k in PARAMETER_NAMES},
    )
    wind = wind_from(
        float(g("wind.steady_mps")),
        list(g("wind.gust_start_s")),
        list(g("wind.gust_duration_s")),
        list(g("wind.gust_amplitude_mps")),
        float(g("wind.turbulence_sigma_mps")),
        float(g("wind.turbulence_length_m")),
        float(g("wind.airspeed_mps")),
    )
    wind = replace(wind, gusts=tuple(x for x in wind.gusts if x.amplitude_mps != 0.0))
    vehicle = SimulatedVehicle(
        plant,
        1.0 / rate,
        substeps,
        sensors={n: sensor_spec(values, n) for n in SOURCES},
        enabled={n: bool(g(f"{n}.enabled")) for n in SOURCES},
        wind=wind,
        seed=int(g("seed")),
        z0_m=float(g("initial_altitude_m")),
        reference_pressure_pa=float(g("reference_pressure_pa")),
        home_altitude_m=float(g("home_altitude_m")),
    )
    for n in SOURCES:
        vehicle.faults[n] = SensorFault(float(g(f"{n}.bias_m")), bool(g(f"{n}.frozen")))
    return vehicle


class CommandHold:
    """The thrust command the vehicle flies in real time: the latest fresh one, held for a bounded time.

    Stamped commands (thrust_setpoint) are preferred: while they arrive, thrust_cmd is ignored. A
    stamped command older than ``timeout_s`` or not newer than the last one is dropped (counted).
    With no fresh command for ``timeout_s`` (after the first one) ``action`` applies: 'zero' (motors
    off) or 'hold' (keep the last command); each such entry is counted.
    """

    def __init__(self, u0: float, timeout_s: float, action: str) -> None:
        self.u = u0
        self.timeout_s = timeout_s
        self.action = action
        self.last_wall: float | None = None
        self.last_stamped_wall = -float("inf")
        self.last_stamp = -float("inf")
        self.stamped = 0
        self.unstamped = 0
        self.stale = 0
        self.timeouts = 0
        self.timed_out = False

    def stamped_command(self, u: float, stamp_s: float, clock_s: float, wall: float) -> None:
        if stamp_s <= self.last_stamp or clock_s - stamp_s > self.timeout_s:
            self.stale += 1
            return
        self.last_stamp = stamp_s
        self.last_stamped_wall = wall
        self.stamped += 1
        self._fresh(u, wall)

    def plain_command(self, u: float, wall: float) -> None:
        self.unstamped += 1
        if wall - self.last_stamped_wall <= self.timeout_s:
            return  # the stamped stream is flowing: it is the one flown
        self._fresh(u, wall)

    def _fresh(self, u: float, wall: float) -> None:
        self.u = u
        self.last_wall = wall
        self.timed_out = False

    def command(self, wall: float) -> tuple[float, bool]:
        """(command to fly, True if a timeout began now)."""
        if self.last_wall is None or wall - self.last_wall <= self.timeout_s:
            return self.u, False
        began = not self.timed_out
        if began:
            self.timeouts += 1
            self.timed_out = True
        return (0.0 if self.action == "zero" else self.u), began


class PlantSimulatorNode(Node):
    """Node ``plant_simulator``."""

    def __init__(self, **node_kwargs: Any) -> None:
        """``node_kwargs``: rclpy Node keywords (a test's own ``context``)."""
        super().__init__(NODE_NAME, **node_kwargs)
        self._values: dict[str, Any] = params.defaults("simulator")
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        declare_spec(self, params.node_params("simulator"))
        self._values = {n: self.get_parameter(n).value for n in self._values}
        g = self.get_parameter
        self.lockstep = bool(g("lockstep").value)
        rate = float(g("control_rate_hz").value)
        substeps = max(1, round(float(g("physics_rate_hz").value) / rate))
        self.vehicle = vehicle_from(self._values, rate, substeps)
        plant = self.vehicle.params
        self.u = plant.u_trim if self.vehicle.z > 0 else 0.0
        self.hold = CommandHold(self.u, float(g("command_timeout_s").value), g("command_timeout_action").value)
        prefix = g("frame_prefix").value
        self.frame_id = prefix + g("frame_id").value
        self.child_frame_id = prefix + g("child_frame_id").value
        self.sensor_frames = {s: prefix + g(f"{s}.frame_id").value for s in ("pressure", "gps")}
        self.lat = float(g("home_latitude_deg").value)
        self.lon = float(g("home_longitude_deg").value)
        gt_rate = float(g("ground_truth_rate_hz").value)
        self.gt_every = 1 if gt_rate <= 0 else max(1, round(rate / gt_rate))
        self.duration_s = float(g("duration_s").value)
        self.pause_at_s = float(g("pause_at_s").value)
        self.paused = False
        self._make_topics()
        self.commands = 0
        self.resends = 0
        self._finished = False
        self._wall_start = time.monotonic()
        self._wall_at_clock = time.monotonic()
        self._waiting_since = time.monotonic()
        self._started = False
        self._last_wait_log = 0.0
        self._rt_t0: float | None = None
        self._rt_t0_wall = 0.0
        if self.lockstep:
            self.clock_pub = self.create_publisher(
                Clock, "/clock", reliable_qos(10), qos_overriding_options=qos_overrides()
            )
            self._watchdog = self.create_timer(0.05, shutdown_safe(self._lockstep_watchdog))
        else:
            self._rt_timer = self.create_timer(1.0 / rate, shutdown_safe(self._realtime_step))
        self._diag_timer = self.create_timer(1.0, shutdown_safe(self._publish_diagnostics))
        self.get_logger().info(
            f"plant m={plant.m:.4g} kg tau={plant.tau:.4g} s zeta={plant.zeta:.4g} kg/s tmax={plant.tmax:.4g} N "
            f"({g('plant_draw').value}), z0={self.vehicle.z:.2f} m, {'lockstep' if self.lockstep else 'real time'}"
            f" at {rate:g} Hz x{substeps}"
        )

    def _make_topics(self) -> None:
        g = self.get_parameter
        qos = reliable_qos()
        over = qos_overrides()  # qos_overrides.<topic>.publisher.* for every publisher, .subscription.* below

        def pub(msg_type: Any, topic: str, profile: Any = qos) -> Any:
            return self.create_publisher(msg_type, topic, endpoint_qos(profile), qos_overriding_options=over)

        self.slam_msg_type = g("slam_msg_type").value
        slam_type = {"pose": PoseStamped, "odometry": Odometry, "pose_with_covariance": PoseWithCovarianceStamped}[
            self.slam_msg_type
        ]
        self.pubs = {
            "pressure": pub(FluidPressure, g("pressure_topic").value),
            "gps": pub(NavSatFix, g("gps_topic").value),
            "slam": pub(slam_type, g("slam_topic").value),
            "px4": pub(PoseWithCovarianceStamped, g("px4_topic").value),
        }
        self.gps_velocity_pub = pub(TwistStamped, g("gps_velocity_topic").value)
        self.gt_pub = pub(Odometry, g("ground_truth_topic").value, stream_qos(self.lockstep))
        self.diag_pub = pub(DiagnosticArray, "/diagnostics", 10)
        cmd_qos = stream_subscription_qos(self.lockstep)
        self.thrust_sub = self.create_subscription(
            Float64,
            g("thrust_topic").value,
            shutdown_safe(self._on_thrust),
            endpoint_qos(cmd_qos),
            qos_overriding_options=over,
        )
        if not self.lockstep:  # lockstep steps once per thrust_cmd; the stamped companion is for real time
            self.create_subscription(
                Vector3Stamped,
                g("thrust_setpoint_topic").value,
                shutdown_safe(self._on_thrust_stamped),
                endpoint_qos(cmd_qos),
                qos_overriding_options=over,
            )

    # -- parameters --------------------------------------------------------------------------

    def _spec(self, name: str, overrides: dict[str, Any] | None = None) -> SensorSpec:
        return sensor_spec({**self._values, **(overrides or {})}, name)

    def _validate(self, new: list[Parameter]) -> SetParametersResult:
        given = {p.name: p.value for p in new if p.name in self._values}
        merged = {**self._values, **given}
        try:
            params.check_node_only("simulator", given)
            for name in SOURCES:
                if any(k.startswith(name + ".") for k in given):
                    self._spec(name, given)  # SensorSpec checks the spec's ranges
            rate, phys = float(merged["control_rate_hz"]), float(merged["physics_rate_hz"])
            if abs(phys / rate - round(phys / rate)) > 1e-9 or phys < rate:
                raise UserError(f"physics_rate_hz {phys} must be a multiple of control_rate_hz {rate}")
        except UserError as err:
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def _apply(self, new: list[Parameter]) -> None:
        self._values.update({p.name: p.value for p in new if p.name in self._values})
        if not hasattr(self, "vehicle"):
            return  # declaration: the constructor reads the values
        names = {p.name for p in new}
        g = self.get_parameter
        for name in SOURCES:
            if any(k.startswith(name + ".") for k in names):
                self.vehicle.configure_sensor(name, self._spec(name), bool(g(f"{name}.enabled").value))
                fault = SensorFault(float(g(f"{name}.bias_m").value), bool(g(f"{name}.frozen").value))
                self.vehicle.faults[name] = fault
        self.hold.timeout_s = float(g("command_timeout_s").value)
        self.hold.action = g("command_timeout_action").value
        if "duration_s" in names:
            self.duration_s = float(g("duration_s").value)
        if "pause_at_s" in names:
            self.pause_at_s = float(g("pause_at_s").value)
            if self.paused and not self._pause_due():
                self.paused = False
                self._publish_samples(self.vehicle.t)
                self._publish_clock()

    def _pause_due(self) -> bool:
        return self.pause_at_s > 0 and self.vehicle.t >= self.pause_at_s - 1e-9

    # -- publishing --------------------------------------------------------------------------

    def _publish_samples(self, stamp_base: float) -> None:
        v = self.vehicle
        for s in v.samples():
            # lockstep: simulated time; real time: the wall clock at publication minus the sensor latency
            stamp = stamp_base + s.stamp_s - v.t if not self.lockstep else s.stamp_s
            self.pubs[s.source].publish(sample_message(s, stamp, self))
            if s.velocity_mps is not None:  # the GPS fix's Doppler velocity, stamped alike
                vel = TwistStamped()
                vel.header.frame_id = self.sensor_frames["gps"]
                vel.twist.linear.z = s.velocity_mps
                s_to_stamp(stamp, vel.header.stamp)
                self.gps_velocity_pub.publish(vel)
        if v.k % self.gt_every == 0:
            m = Odometry()
            s_to_stamp(stamp_base, m.header.stamp)
            m.header.frame_id = self.frame_id
            m.child_frame_id = self.child_frame_id
            m.pose.pose.position.z = v.z
            m.pose.pose.orientation.w = 1.0
            m.twist.twist.linear.z = v.v
            self.gt_pub.publish(m)

    def _publish_clock(self) -> None:
        m = Clock()
        s_to_stamp(self.vehicle.t, m.clock)
        self.clock_pub.publish(m)
        self._wall_at_clock = time.monotonic()

    def _publish_diagnostics(self) -> None:
        v = self.vehicle
        h = self.hold
        wall = time.monotonic() - self._wall_start
        st = DiagnosticStatus(
            level=DiagnosticStatus.WARN if h.timed_out else DiagnosticStatus.OK,
            name=f"{self.get_fully_qualified_name()}: plant",
            hardware_id="plant_simulator",
            message=("command timeout: " + h.action if h.timed_out else "")
            or ("lockstep" if self.lockstep else "real time"),
        )
        values = {
            "sim_time_s": f"{v.t:.3f}",
            "sim_to_wall_ratio": f"{v.t / wall:.3f}" if wall > 0 else "nan",
            "z_m": f"{v.z:.4f}",
            "v_mps": f"{v.v:.4f}",
            "thrust_n": f"{v.thrust_n:.4f}",
            "wind_mps": f"{v.wind_mps:.4f}",
            "paused": str(self.paused),
            "commands": str(self.commands),
            "stamped_commands": str(h.stamped),
            "stale_commands": str(h.stale),
            "command_timeouts": str(h.timeouts),
            "clock_resends": str(self.resends),
            "nonfinite_commands": str(v.nonfinite_commands),
            "clipped_commands": str(v.clipped_commands),
        }
        st.values = [KeyValue(key=k, value=val) for k, val in values.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(arr)

    # -- stepping ----------------------------------------------------------------------------

    def _finish_if_done(self) -> None:
        if self.duration_s > 0 and self.vehicle.t >= self.duration_s - 1e-9 and not self._finished:
            self._finished = True
            wall = time.monotonic() - self._wall_start
            self.get_logger().info(f"duration {self.duration_s:g} s reached (sim/wall {self.vehicle.t / wall:.2f})")

    def _on_thrust_stamped(self, msg: Vector3Stamped) -> None:
        self.commands += 1
        now = self.get_clock().now().nanoseconds * 1e-9
        self.hold.stamped_command(float(msg.vector.z), stamp_to_s(msg.header.stamp), now, time.monotonic())

    def _on_thrust(self, msg: Float64) -> None:
        if not self.lockstep:
            self.commands += 1
            self.hold.plain_command(float(msg.data), time.monotonic())
            return
        self.commands += 1
        self.u = float(msg.data)
        if not self._started or self._finished:
            return
        self.vehicle.step(self.u)
        self._finish_if_done()
        if self._finished:
            return
        if self._pause_due():
            self.paused = True  # the samples and clock of this time go out on resume
            self._publish_diagnostics()  # a client that does not follow /clock sees the pause at once
            return
        self._publish_samples(self.vehicle.t)
        self._publish_clock()

    def _ready(self) -> bool:
        if self.thrust_sub.get_publisher_count() < 1 or self.clock_pub.get_subscription_count() < 1:
            return False
        gps = self.vehicle.sensors["gps"]
        if gps.enabled and gps.reports_velocity and self.gps_velocity_pub.get_subscription_count() < 1:
            return False
        return all(self.pubs[n].get_subscription_count() >= 1 for n in SOURCES if self.vehicle.sensors[n].enabled)

    def _lockstep_watchdog(self) -> None:
        now = time.monotonic()
        if not self._started:
            if not self._ready():
                if now - self._last_wait_log > 5.0:
                    self._last_wait_log = now
                    self.get_logger().info("lockstep: waiting for the controller (thrust_cmd, /clock, sensors)")
                self._waiting_since = now
                return
            if now - self._waiting_since < 0.3:
                return  # let the other side finish matching our endpoints too
            self._started = True
            self._wall_start = now
            self.get_logger().info("lockstep: controller found, starting the clock")
            self._publish_samples(0.0)
            self._publish_clock()
            return
        if (
            not self._finished
            and not self.paused
            and now - self._wall_at_clock > float(self.get_parameter("lockstep_resend_s").value)
        ):
            self.resends += 1
            self._publish_clock()

    def _realtime_step(self) -> None:
        if self._finished or not rclpy.ok():
            return  # not ok: SIGINT is shutting the node down (a log line now could not reach rosout)
        if self._rt_t0 is None:
            self._rt_t0 = time.monotonic()
            self._rt_t0_wall = self.get_clock().now().nanoseconds * 1e-9
            self._wall_start = self._rt_t0
            self._publish_samples(self._rt_t0_wall)
        wall = time.monotonic()
        u, began = self.hold.command(wall)
        if began:
            self.get_logger().warning(
                f"no thrust command for {self.hold.timeout_s:g} s: "
                + ("motors off" if self.hold.action == "zero" else "holding the last command")
            )
        target = round((wall - self._rt_t0) / self.vehicle.dt)
        n = min(max(target - self.vehicle.k, 0), 100)  # catch up after a late timer call, boundedly
        for _ in range(n):
            self.vehicle.step(u)
            self._publish_samples(self.get_clock().now().nanoseconds * 1e-9)
        self.u = u
        self._finish_if_done()

    def done(self) -> bool:
        return self._finished


def sample_message(s: Sample, stamp: float, node: PlantSimulatorNode) -> Any:
    """The ROS message of sensor sample ``s`` as ``node`` publishes it (frames, GPS position, SLAM type), each
    with the variance of its own simulated noise (the white noise: drift and dropouts are not in it)."""
    sd = node.vehicle.sensors[s.source].spec.noise_std_m
    if s.source == "pressure":
        m = FluidPressure()
        m.header.frame_id = node.sensor_frames["pressure"]
        m.fluid_pressure = s.value
        # the altitude noise as a pressure noise at this pressure (linear over the noise: dp/dz)
        m.variance = (sd / pressure_altitude_scale_m_per_pa(s.value, node.vehicle.reference_pressure_pa)) ** 2
    elif s.source == "gps":
        m = NavSatFix()
        m.header.frame_id = node.sensor_frames["gps"]
        m.status.status = NavSatStatus.STATUS_FIX
        m.status.service = NavSatStatus.SERVICE_GPS
        m.latitude = node.lat
        m.longitude = node.lon
        m.altitude = s.value
        # ENU; the horizontal position is not simulated (the fix stays at home): a large variance for it
        m.position_covariance = [UNKNOWN_VARIANCE, 0.0, 0.0, 0.0, UNKNOWN_VARIANCE, 0.0, 0.0, 0.0, sd * sd]
        m.position_covariance_type = NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
    elif s.source == "px4" or node.slam_msg_type == "pose_with_covariance":
        m = PoseWithCovarianceStamped()  # px4: as the px4_bridge publishes PX4's altitude (covariance[14] = epv^2)
        m.header.frame_id = node.frame_id
        m.pose.pose.position.z = s.value
        m.pose.pose.orientation.w = 1.0
        m.pose.covariance = diagonal_covariance(z_var=sd * sd)
    elif node.slam_msg_type == "odometry":
        m = Odometry()
        m.header.frame_id = node.frame_id
        m.child_frame_id = node.child_frame_id
        m.pose.pose.position.z = s.value
        m.pose.pose.orientation.w = 1.0
        m.pose.covariance = diagonal_covariance(z_var=sd * sd)
        m.twist.covariance = diagonal_covariance()
    else:
        m = PoseStamped()
        m.header.frame_id = node.frame_id
        m.pose.position.z = s.value
        m.pose.orientation.w = 1.0
    s_to_stamp(stamp, m.header.stamp)
    return m
