"""`plant_simulator`: the nonlinear plant, vertical wind and the three altitude sensors as a ROS 2 node.

The physics and the sensors live in :class:`SimulatedVehicle` (no rclpy, unit-testable, with
fault-injection hooks); :class:`PlantSimulatorNode` only translates it to topics and parameters.

Real time (``lockstep: false``): a wall timer at the control rate advances the plant to the wall
clock (catching up on late timer calls) under the latest ``thrust_cmd`` (zero-order hold).

Lockstep (``lockstep: true``, as PX4 SITL): the simulator owns the time and publishes ``/clock``.
Per control period k:  publish the sensor samples released at t_k, ``ground_truth`` (when due) and
then ``/clock`` = t_k; wait for one ``thrust_cmd``; integrate one control period under it; k += 1.
Start-up handshake: the first /clock is sent once the thrust command has a publisher and /clock and
every enabled sensor topic have a subscriber; the current clock is re-sent if no command arrives
within ``lockstep_resend_s`` of wall time.

    altitude-lqg plant_simulator [--ros-args -p lockstep:=true -p plant_draw:=random -p seed:=3 ...]
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from altitude_lqg.errors import UserError
from altitude_lqg.model import PARAMETER_NAMES, NonlinearPlant, PlantParams, load_plant
from altitude_lqg.sensors import DEFAULT_SENSORS, SOURCES, AltitudeSensorModel, SensorSpec, altitude_to_pressure_pa
from altitude_lqg.wind import Gust, WindConfig, WindModel

NODE_NAME = "plant_simulator"
SENSOR_FIELDS = ("rate_hz", "noise_std_m", "latency_s", "drift_std_m_per_sqrt_s", "dropout_rate_hz", "dropout_s")


@dataclass
class SensorFault:
    """Fault injection on one sensor (the reliability tests extend this).

    bias_m: added to every sample (a step when changed in flight); frozen: repeat the last sample's
    value (a stuck sensor) with fresh stamps.
    """

    bias_m: float = 0.0
    frozen: bool = False


@dataclass(frozen=True)
class Sample:
    """One sensor output: source name, stamp [s] (time of measurement = release time - latency), value.

    value: pressure [Pa] for 'pressure', altitude above mean sea level [m] for 'gps', map z [m] for 'slam'.
    """

    source: str
    stamp_s: float
    value: float


class SimulatedVehicle:
    """Plant (eqs 7-8, ground contact), wind and sensors, stepped per control period; no ROS.

    ``dt_control``: one :meth:`step`; the plant is integrated with ``substeps`` exact-ZOH steps of
    dt_control / substeps. Sensors are evaluated once per control period (their timing granularity).
    Each sensor has its own random stream (spawned from ``seed``), so switching one off or degrading
    it does not change the others' noise.
    """

    def __init__(
        self,
        params: PlantParams,
        dt_control: float,
        substeps: int = 1,
        sensors: dict[str, SensorSpec] | None = None,
        enabled: dict[str, bool] | None = None,
        wind: WindConfig | None = None,
        seed: int = 0,
        z0_m: float = 0.0,
        reference_pressure_pa: float = 101325.0,
        home_altitude_m: float = 0.0,
    ) -> None:
        if substeps < 1:
            raise UserError(f"substeps must be >= 1, got {substeps}")
        self.params = params
        self.dt = float(dt_control)
        self.substeps = int(substeps)
        self.plant = NonlinearPlant(params, self.dt / self.substeps)
        if z0_m > 0:
            self.plant.reset(z=z0_m, thrust_n=params.hover_thrust_n)
        else:
            self.plant.reset(z=0.0, thrust_n=0.0)
        self.reference_pressure_pa = float(reference_pressure_pa)
        self.home_altitude_m = float(home_altitude_m)
        seeds = np.random.SeedSequence(seed).spawn(len(SOURCES) + 1)
        self._rngs = {name: np.random.default_rng(s) for name, s in zip(SOURCES, seeds, strict=False)}
        specs = dict(DEFAULT_SENSORS)
        specs.update(sensors or {})
        self.sensors = {name: AltitudeSensorModel(specs[name], 1, self._rngs[name], self.dt) for name in SOURCES}
        for name, on in (enabled or {}).items():
            self.sensors[name].enabled = bool(on)
        self.faults = {name: SensorFault() for name in SOURCES}
        self._last_value: dict[str, float] = {}
        cfg = wind or WindConfig()
        self.wind_model = (
            None
            if cfg.is_calm
            else WindModel(cfg, self.dt / self.substeps, 1, seed=int(seeds[-1].generate_state(1)[0]))
        )
        self.wind_mps = 0.0
        self.t = 0.0
        self.k = 0
        self.u = 0.0
        self.nonfinite_commands = 0
        self.clipped_commands = 0

    @property
    def z(self) -> float:
        return float(self.plant.state[0, 0])

    @property
    def v(self) -> float:
        return float(self.plant.state[0, 1])

    @property
    def thrust_n(self) -> float:
        return float(self.plant.state[0, 2])

    def configure_sensor(self, name: str, spec: SensorSpec, enabled: bool) -> None:
        """Change a sensor in flight (rate, noise, latency, drift, dropouts, on/off); keeps its bias state."""
        model = self.sensors[name]
        model.spec = spec
        model.enabled = bool(enabled)

    def command(self, tc: float) -> float:
        """Validate a thrust command: NaN/Inf -> 0 (motors off, counted), outside [0, 1] clipped (counted)."""
        if not math.isfinite(tc):
            self.nonfinite_commands += 1
            return 0.0
        if tc < 0.0 or tc > 1.0:
            self.clipped_commands += 1
            return min(max(tc, 0.0), 1.0)
        return float(tc)

    def step(self, tc: float) -> None:
        """Advance one control period under thrust command tc (held)."""
        u = self.command(tc)
        self.u = u
        h = self.dt / self.substeps
        for i in range(self.substeps):
            w = 0.0 if self.wind_model is None else float(self.wind_model.step(self.t + i * h)[0])
            self.plant.step(u, w)
            self.wind_mps = w
        self.k += 1
        self.t = self.k * self.dt

    def samples(self) -> list[Sample]:
        """The sensor samples released at the current time t (after their latency); call once per period."""
        out = []
        z = self.plant.state[:, 0]
        for name, model in self.sensors.items():
            y = model.step(self.t, z)
            if y is None:
                continue
            fault = self.faults[name]
            alt = float(y[0]) + fault.bias_m
            if fault.frozen and name in self._last_value:
                value = self._last_value[name]
            elif name == "pressure":
                value = float(altitude_to_pressure_pa(alt, self.reference_pressure_pa))
            elif name == "gps":
                value = self.home_altitude_m + alt
            else:
                value = alt
            self._last_value[name] = value
            out.append(Sample(name, max(0.0, self.t - model.spec.latency_s), value))
        return out


def plant_from(plant_file: str, draw: str, seed: int, overrides: dict[str, float]) -> PlantParams:
    """The simulated plant: nominal or a seeded uniform draw in the Table 1 box, then explicit overrides (> 0)."""
    box = load_plant(plant_file or None)
    if draw == "nominal":
        p = box.nominal
    elif draw == "random":
        p = box.sample(np.random.default_rng(seed), 1)[0]
    else:
        raise UserError(f"plant_draw must be 'nominal' or 'random', got {draw!r}")
    changes = {k: float(v) for k, v in overrides.items() if v > 0}
    return replace(p, **changes) if changes else p


def wind_from(
    steady: float,
    starts: list[float],
    durations: list[float],
    amps: list[float],
    sigma: float,
    length: float,
    va: float,
) -> WindConfig:
    if not len(starts) == len(durations) == len(amps):
        raise UserError(
            f"wind.gust_start_s, wind.gust_duration_s, wind.gust_amplitude_mps need equal lengths, "
            f"got {len(starts)}, {len(durations)}, {len(amps)}"
        )
    gusts = tuple(Gust(float(s), float(d), float(a)) for s, d, a in zip(starts, durations, amps, strict=True))
    return WindConfig(steady, gusts, sigma, length, va)


USAGE = (
    __doc__.split("\n\n")[0]
    + """

usage: plant_simulator [--ros-args -p NAME:=VALUE ... | --params-file FILE]

Parameters (all documented in docs/nodes.md; `config/simulator.yaml` lists the defaults):
  lockstep (false), control_rate_hz (1000), physics_rate_hz (1000), duration_s (0 = forever),
  plant_file, plant_draw (nominal|random), seed, m/tau/zeta/tmax (0 = from the draw),
  initial_altitude_m (0 = on the ground), reference_pressure_pa, home_altitude_m,
  pressure|gps|slam.{enabled,rate_hz,noise_std_m,latency_s,drift_std_m_per_sqrt_s,dropout_rate_hz,
  dropout_s,bias_m,frozen}, wind.{steady_mps,gust_start_s,gust_duration_s,gust_amplitude_mps,
  turbulence_sigma_mps,turbulence_length_m,airspeed_mps}, slam_msg_type (pose|odometry), topics.
Topics: sub thrust_cmd (std_msgs/Float64); pub sensors/pressure (sensor_msgs/FluidPressure),
  sensors/gps (sensor_msgs/NavSatFix), slam/pose (geometry_msgs/PoseStamped), ground_truth
  (nav_msgs/Odometry), /clock (rosgraph_msgs/Clock, lockstep only).
"""
)


def parameter_table(d: Any = None) -> list[tuple[str, Any, Any]]:
    """(name, default, descriptor) of every simulator parameter; ``d`` builds the descriptor."""
    if d is None:

        def d(*args: Any, **kwargs: Any) -> None:
            return None

    params: list[tuple[str, Any, Any]] = [
        ("lockstep", False, d("publish /clock and advance one control period per thrust_cmd", read_only=True)),
        ("control_rate_hz", 1000.0, d("control period = 1/control_rate_hz [Hz]", read_only=True, lo=1.0, hi=10000.0)),
        (
            "physics_rate_hz",
            1000.0,
            d(
                "plant integration rate, a multiple of control_rate_hz, >= 1000 [Hz]",
                read_only=True,
                lo=1000.0,
                hi=100000.0,
            ),
        ),
        ("duration_s", 0.0, d("stop after this much simulated time [s]; 0 = run until stopped", lo=0.0, hi=1e7)),
        (
            "pause_at_s",
            0.0,
            d(
                "lockstep: stop advancing when the simulated time reaches this [s] (0 = never); set it later to "
                "resume, e.g. after sending a setpoint at an exact time",
                lo=0.0,
                hi=1e7,
            ),
        ),
        (
            "lockstep_resend_s",
            1.0,
            d("lockstep: re-send /clock if no command within this wall time [s]", lo=0.01, hi=60.0),
        ),
        ("plant_file", "", d("plant parameter file ('' = packaged config/plant.yaml)", read_only=True)),
        (
            "plant_draw",
            "nominal",
            d(
                "nominal plant or a seeded random draw inside the Table 1 box",
                read_only=True,
                choices=("nominal", "random"),
            ),
        ),
        (
            "seed",
            0,
            d("seed of the plant draw, sensor noise and turbulence", read_only=True, integer=True, lo=0, hi=2**31 - 1),
        ),
        *[
            (k, 0.0, d(f"explicit plant parameter {k} (0 = from plant_draw)", read_only=True, lo=0.0, hi=1e4))
            for k in PARAMETER_NAMES
        ],
        (
            "initial_altitude_m",
            0.0,
            d("initial altitude [m]; 0 = on the ground, > 0 = hovering there", read_only=True, lo=0.0, hi=1e4),
        ),
        ("reference_pressure_pa", 101325.0, d("static pressure at altitude 0 [Pa]", read_only=True, lo=1e3, hi=2e5)),
        (
            "home_altitude_m",
            350.0,
            d("GPS altitude (above mean sea level) of altitude 0 [m]", read_only=True, lo=-500.0, hi=9000.0),
        ),
        ("home_latitude_deg", 47.0707, d("GPS latitude reported [deg]", read_only=True, lo=-90.0, hi=90.0)),
        ("home_longitude_deg", 15.4395, d("GPS longitude reported [deg]", read_only=True, lo=-180.0, hi=180.0)),
        (
            "ground_truth_rate_hz",
            100.0,
            d("ground_truth publication rate [Hz] (0 = every control period)", read_only=True, lo=0.0, hi=10000.0),
        ),
        ("frame_id", "odom", d("frame_id of ground_truth and slam/pose", read_only=True)),
        ("slam_msg_type", "pose", d("message type on slam_topic", read_only=True, choices=("pose", "odometry"))),
        ("thrust_topic", "thrust_cmd", d("thrust command subscription", read_only=True)),
        ("ground_truth_topic", "ground_truth", d("true state publication", read_only=True)),
        ("pressure_topic", "sensors/pressure", d("barometer publication", read_only=True)),
        ("gps_topic", "sensors/gps", d("GPS publication", read_only=True)),
        ("slam_topic", "slam/pose", d("SLAM pose publication", read_only=True)),
        ("wind.steady_mps", 0.0, d("steady vertical wind, positive up [m/s]", read_only=True, lo=-20.0, hi=20.0)),
        (
            "wind.gust_start_s",
            [0.0],
            d(
                "1-cosine gust start times [s] (empty list: [] is not typed in ROS, "
                "so gusts with amplitude 0 are none)",
                read_only=True,
            ),
        ),
        ("wind.gust_duration_s", [1.0], d("gust durations [s]", read_only=True)),
        ("wind.gust_amplitude_mps", [0.0], d("gust peak amplitudes [m/s]", read_only=True)),
        ("wind.turbulence_sigma_mps", 0.0, d("Dryden turbulence std [m/s]", read_only=True, lo=0.0, hi=10.0)),
        ("wind.turbulence_length_m", 10.0, d("Dryden scale length L [m]", read_only=True, lo=0.1, hi=1000.0)),
        (
            "wind.airspeed_mps",
            5.0,
            d("speed carrying the turbulence past the vehicle [m/s]", read_only=True, lo=0.1, hi=100.0),
        ),
    ]
    for name in SOURCES:
        spec = DEFAULT_SENSORS[name]
        params += [
            (f"{name}.enabled", True, d(f"publish the {name} sensor")),
            (f"{name}.rate_hz", spec.rate_hz, d(f"{name} sample rate [Hz]", lo=0.1, hi=1000.0)),
            (f"{name}.noise_std_m", spec.noise_std_m, d(f"{name} white altitude noise std [m]", lo=1e-6, hi=100.0)),
            (f"{name}.latency_s", spec.latency_s, d(f"{name} delay of each sample [s]", lo=0.0, hi=5.0)),
            (
                f"{name}.drift_std_m_per_sqrt_s",
                spec.drift_std_m_per_sqrt_s,
                d(f"{name} random-walk bias [m/sqrt(s)]", lo=0.0, hi=10.0),
            ),
            (f"{name}.dropout_rate_hz", spec.dropout_rate_hz, d(f"{name} dropouts per second", lo=0.0, hi=10.0)),
            (f"{name}.dropout_s", spec.dropout_s, d(f"{name} dropout length [s]", lo=0.0, hi=600.0)),
            (f"{name}.bias_m", 0.0, d(f"fault injection: {name} altitude offset [m]", lo=-1e4, hi=1e4)),
            (f"{name}.frozen", False, d(f"fault injection: {name} repeats its last value")),
        ]
    return params


def _make_node_class() -> type:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from rcl_interfaces.msg import SetParametersResult
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import FluidPressure, NavSatFix, NavSatStatus
    from std_msgs.msg import Float64

    from altitude_lqg.nodes.common import descriptor, reliable_qos, s_to_stamp, shutdown_safe, stream_qos

    params = parameter_table(descriptor)

    class PlantSimulatorNode(Node):
        def __init__(self) -> None:
            super().__init__(NODE_NAME)
            self.add_on_set_parameters_callback(self._validate)
            self.add_post_set_parameters_callback(self._apply)
            self.declare_parameters("", params)
            g = self.get_parameter
            self.lockstep = bool(g("lockstep").value)
            rate = float(g("control_rate_hz").value)
            phys = float(g("physics_rate_hz").value)
            substeps = max(1, round(phys / rate))
            plant = plant_from(
                g("plant_file").value,
                g("plant_draw").value,
                int(g("seed").value),
                {k: float(g(k).value) for k in PARAMETER_NAMES},
            )
            wind = wind_from(
                float(g("wind.steady_mps").value),
                list(g("wind.gust_start_s").value),
                list(g("wind.gust_duration_s").value),
                list(g("wind.gust_amplitude_mps").value),
                float(g("wind.turbulence_sigma_mps").value),
                float(g("wind.turbulence_length_m").value),
                float(g("wind.airspeed_mps").value),
            )
            wind = replace(wind, gusts=tuple(x for x in wind.gusts if x.amplitude_mps != 0.0))
            self.vehicle = SimulatedVehicle(
                plant,
                1.0 / rate,
                substeps,
                sensors={n: self._spec(n) for n in SOURCES},
                enabled={n: bool(g(f"{n}.enabled").value) for n in SOURCES},
                wind=wind,
                seed=int(g("seed").value),
                z0_m=float(g("initial_altitude_m").value),
                reference_pressure_pa=float(g("reference_pressure_pa").value),
                home_altitude_m=float(g("home_altitude_m").value),
            )
            for n in SOURCES:
                self.vehicle.faults[n] = SensorFault(float(g(f"{n}.bias_m").value), bool(g(f"{n}.frozen").value))
            self.u = plant.u_trim if self.vehicle.z > 0 else 0.0
            self.frame_id = g("frame_id").value
            self.lat = float(g("home_latitude_deg").value)
            self.lon = float(g("home_longitude_deg").value)
            gt_rate = float(g("ground_truth_rate_hz").value)
            self.gt_every = 1 if gt_rate <= 0 else max(1, round(rate / gt_rate))
            self.duration_s = float(g("duration_s").value)
            self.pause_at_s = float(g("pause_at_s").value)
            self.paused = False
            qos = reliable_qos()
            self.slam_odometry = g("slam_msg_type").value == "odometry"
            self.pubs = {
                "pressure": self.create_publisher(FluidPressure, g("pressure_topic").value, qos),
                "gps": self.create_publisher(NavSatFix, g("gps_topic").value, qos),
                "slam": self.create_publisher(
                    Odometry if self.slam_odometry else PoseStamped, g("slam_topic").value, qos
                ),
            }
            self.gt_pub = self.create_publisher(Odometry, g("ground_truth_topic").value, stream_qos(self.lockstep))
            self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
            self.thrust_sub = self.create_subscription(
                Float64, g("thrust_topic").value, shutdown_safe(self._on_thrust), qos
            )
            self.commands = 0
            self.resends = 0
            self._finished = False
            self._wall_start = time.monotonic()
            self._wall_at_clock = time.monotonic()
            self._waiting_since = time.monotonic()
            self._started = False
            self._last_wait_log = 0.0
            if self.lockstep:
                self.clock_pub = self.create_publisher(Clock, "/clock", reliable_qos(10))
                self._watchdog = self.create_timer(0.05, shutdown_safe(self._lockstep_watchdog))
            else:
                self._rt_timer = self.create_timer(1.0 / rate, shutdown_safe(self._realtime_step))
                self._rt_t0 = time.monotonic()
            self._diag_timer = self.create_timer(1.0, shutdown_safe(self._publish_diagnostics))
            self.get_logger().info(
                f"plant m={plant.m:.4g} kg tau={plant.tau:.4g} s zeta={plant.zeta:.4g} kg/s tmax={plant.tmax:.4g} N "
                f"({g('plant_draw').value}), z0={self.vehicle.z:.2f} m, {'lockstep' if self.lockstep else 'real time'}"
                f" at {rate:g} Hz x{substeps}"
            )

        # -- parameters --------------------------------------------------------------------------

        def _spec(self, name: str, overrides: dict[str, Any] | None = None) -> SensorSpec:
            o = overrides or {}

            def val(f: str) -> float:
                key = f"{name}.{f}"
                return float(o[key] if key in o else self.get_parameter(key).value)

            return replace(DEFAULT_SENSORS[name], **{f: val(f) for f in SENSOR_FIELDS})

        def _validate(self, new: list[Parameter]) -> SetParametersResult:
            given = {p.name: p.value for p in new}
            try:
                for name in SOURCES:
                    if any(k.startswith(name + ".") for k in given) and all(
                        self.has_parameter(f"{name}.{f}") or f"{name}.{f}" in given for f in SENSOR_FIELDS
                    ):
                        self._spec(name, given)  # SensorSpec validates
                if "plant_draw" in given and given["plant_draw"] not in ("nominal", "random"):
                    raise UserError(f"plant_draw must be 'nominal' or 'random', got {given['plant_draw']!r}")
                if "slam_msg_type" in given and given["slam_msg_type"] not in ("pose", "odometry"):
                    raise UserError(f"slam_msg_type must be 'pose' or 'odometry', got {given['slam_msg_type']!r}")
                if "control_rate_hz" in given or "physics_rate_hz" in given:
                    rate = float(given.get("control_rate_hz", 1000.0))
                    phys = float(given.get("physics_rate_hz", 1000.0))
                    if abs(phys / rate - round(phys / rate)) > 1e-9 or phys < rate:
                        raise UserError(f"physics_rate_hz {phys} must be a multiple of control_rate_hz {rate}")
            except UserError as err:
                return SetParametersResult(successful=False, reason=str(err))
            return SetParametersResult(successful=True)

        def _apply(self, new: list[Parameter]) -> None:
            if not hasattr(self, "vehicle"):
                return  # declaration: the constructor reads the values
            names = {p.name for p in new}
            for name in SOURCES:
                if any(k.startswith(name + ".") for k in names):
                    self.vehicle.configure_sensor(
                        name, self._spec(name), bool(self.get_parameter(f"{name}.enabled").value)
                    )
                    self.vehicle.faults[name] = SensorFault(
                        float(self.get_parameter(f"{name}.bias_m").value),
                        bool(self.get_parameter(f"{name}.frozen").value),
                    )
            if "duration_s" in names:
                self.duration_s = float(self.get_parameter("duration_s").value)
            if "pause_at_s" in names:
                self.pause_at_s = float(self.get_parameter("pause_at_s").value)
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
                if s.source == "pressure":
                    m = FluidPressure()
                    s_to_stamp(stamp, m.header.stamp)
                    m.header.frame_id = "baro"
                    m.fluid_pressure = s.value
                    m.variance = 0.0
                elif s.source == "gps":
                    m = NavSatFix()
                    s_to_stamp(stamp, m.header.stamp)
                    m.header.frame_id = "gps"
                    m.status.status = NavSatStatus.STATUS_FIX
                    m.status.service = NavSatStatus.SERVICE_GPS
                    m.latitude = self.lat
                    m.longitude = self.lon
                    m.altitude = s.value
                    sd = v.sensors["gps"].spec.noise_std_m
                    m.position_covariance = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, sd * sd]
                    m.position_covariance_type = NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
                elif self.slam_odometry:
                    m = Odometry()
                    s_to_stamp(stamp, m.header.stamp)
                    m.header.frame_id = self.frame_id
                    m.child_frame_id = "base_link"
                    m.pose.pose.position.z = s.value
                    m.pose.pose.orientation.w = 1.0
                else:
                    m = PoseStamped()
                    s_to_stamp(stamp, m.header.stamp)
                    m.header.frame_id = self.frame_id
                    m.pose.position.z = s.value
                    m.pose.orientation.w = 1.0
                self.pubs[s.source].publish(m)
            if v.k % self.gt_every == 0:
                m = Odometry()
                s_to_stamp(stamp_base, m.header.stamp)
                m.header.frame_id = self.frame_id
                m.child_frame_id = "base_link"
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
            wall = time.monotonic() - self._wall_start
            st = DiagnosticStatus(
                level=DiagnosticStatus.OK,
                name=f"{self.get_fully_qualified_name()}: plant",
                hardware_id="plant_simulator",
                message="lockstep" if self.lockstep else "real time",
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

        def _on_thrust(self, msg: Float64) -> None:
            self.commands += 1
            self.u = float(msg.data)
            if not self.lockstep:
                return
            if not self._started or self._finished:
                return
            self.vehicle.step(self.u)
            self._finish_if_done()
            if self._finished:
                return
            if self._pause_due():
                self.paused = True  # the samples and clock of this time go out on resume
                return
            self._publish_samples(self.vehicle.t)
            self._publish_clock()

        def _ready(self) -> bool:
            if self.thrust_sub.get_publisher_count() < 1 or self.clock_pub.get_subscription_count() < 1:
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
            if self._finished:
                return
            if not hasattr(self, "_rt_t0_wall"):
                self._rt_t0 = time.monotonic()
                self._rt_t0_wall = self.get_clock().now().nanoseconds * 1e-9
                self._wall_start = self._rt_t0
                self._publish_samples(self._rt_t0_wall)
            target = round((time.monotonic() - self._rt_t0) / self.vehicle.dt)
            n = min(max(target - self.vehicle.k, 0), 100)  # catch up after a late timer call, boundedly
            for _ in range(n):
                self.vehicle.step(self.u)
                self._publish_samples(self.get_clock().now().nanoseconds * 1e-9)
            self._finish_if_done()

        def done(self) -> bool:
            return self._finished

    return PlantSimulatorNode


def make_node() -> Any:
    return _make_node_class()()


def main(argv: list[str] | None = None) -> int:
    from altitude_lqg.nodes.common import run_node

    return run_node("plant_simulator", argv, USAGE, make_node)


if __name__ == "__main__":
    sys.exit(main())
