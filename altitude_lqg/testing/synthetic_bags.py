"""Bags of simulated flights with known plant parameters, for the identification tests and benchmark.

The closed loop of :func:`altitude_lqg.sim.closed_loop.simulate` (nonlinear plant, the digital controller
designed for the nominal plant, one altitude source in the loop) flies a climb/descent sequence with a
plant of known, typically non-nominal, parameters. The bag holds what the nodes publish, with the
same topics and types:

    thrust_cmd          std_msgs/msg/Float64            every controller tick, log time = tick time
    sensors/pressure    sensor_msgs/msg/FluidPressure   50 Hz (DEFAULT_SENSORS), ISA pressure of the noisy altitude
    sensors/gps         sensor_msgs/msg/NavSatFix       5 Hz, altitude = home altitude + noisy altitude
    slam/pose           geometry_msgs/msg/PoseStamped   30 Hz, z = noisy altitude
    ground_truth        nav_msgs/msg/Odometry           100 Hz, true z and z'
    altitude_setpoint   std_msgs/msg/Float64            10 Hz

The samples of the source in the loop are exactly the ones the controller corrected with (so thrust
and measurement noise are correlated as in a real closed-loop flight); the other sources are drawn
afterwards from the true altitude with their own noise. Header stamps are the measurement times
(release time minus the sensor latency), log times the release times. Nothing here is used by
``identify`` itself.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from altitude_lqg.estimation.digital_controller import DigitalController
from altitude_lqg.plant.model import PlantParams
from altitude_lqg.plant.sensors import (
    DEFAULT_SENSORS,
    ONBOARD_SOURCES,
    AltitudeSensorModel,
    SensorSpec,
    altitude_to_pressure_pa,
)
from altitude_lqg.sim.closed_loop import simulate
from altitude_lqg.synthesis.design import DigitalGains, ObserverGain, design

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
GROUND_PRESSURE_PA = 97_000.0  # a site about 350 m above sea level
HOME_ALTITUDE_M = 412.0  # GPS altitude of the take-off point
WALL_CLOCK_START_S = 1_765_000_000.0  # a wall-clock epoch; sim-time bags start at 0
DEFAULT_LEVELS_M = (2.0, 5.0, 3.0, 6.0, 2.5, 5.5, 3.5, 6.5, 2.0, 4.0)
STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}


def climb_descent_reference(
    duration_s: float,
    levels_m: Sequence[float] = DEFAULT_LEVELS_M,
    hold_s: float = 5.0,
    takeoff_s: float = 1.0,
    land_s: float = 5.0,
) -> Callable[[float], float]:
    """Setpoint [m]: on the ground until ``takeoff_s``, then ``levels_m`` (cycled) held ``hold_s`` each,
    and back to 0 (landing) for the last ``land_s`` seconds (0: no landing)."""
    levels = tuple(float(v) for v in levels_m)

    def reference(t: float) -> float:
        if t < takeoff_s or (land_s > 0 and t >= duration_s - land_s):
            return 0.0
        return levels[int((t - takeoff_s) // hold_s) % len(levels)]

    return reference


class _RecordingController:
    """Wraps the digital controller and keeps every measurement it is corrected with, by tick; with
    ``hold_ticks`` > 1 the plant gets the command of every hold_ticks-th tick, held (a bridge that passes
    the latest command on at a lower rate: the controller's observer still predicts with its own)."""

    def __init__(self, ctl: DigitalController, hold_ticks: int = 1) -> None:
        self.ctl = ctl
        self.tick = 0
        self.hold_ticks = max(1, int(hold_ticks))
        self.held: np.ndarray | float = 0.0
        self.samples: list[tuple[int, np.ndarray]] = []

    def correct(self, y: np.ndarray, gain: ObserverGain) -> np.ndarray:
        self.samples.append((self.tick, np.array(y, dtype=float, copy=True)))
        return self.ctl.correct(y, gain)

    def update(self, r: np.ndarray | float) -> np.ndarray:
        u = self.ctl.update(r)
        if self.tick % self.hold_ticks == 0:
            self.held = np.array(u, dtype=float, copy=True)
        self.tick += 1
        return self.held if self.hold_ticks > 1 else u

    @property
    def z(self) -> np.ndarray:
        return self.ctl.z


@dataclass
class SyntheticFlight:
    """One simulated flight. t_s (k,): controller tick times [s from start]; u (k,): command applied
    from t_s[i] to t_s[i] + dt; z, v (k,): true altitude [m] and climb rate [m/s] at t_s; r (k,):
    setpoint; samples: source -> (measurement time [s], release time [s], altitude [m]) arrays."""

    plant: PlantParams
    control_source: str
    dt: float
    t_s: np.ndarray
    u: np.ndarray
    z: np.ndarray
    v: np.ndarray
    r: np.ndarray
    samples: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)


def simulate_flights(
    plants: Sequence[PlantParams],
    duration_s: float,
    source: str = "pressure",
    seed: int = 0,
    reference: Callable[[float], float] | None = None,
    gains: DigitalGains | None = None,
    process_noise_n: float = 0.0,
    z0_m: float = 0.0,
    sensor: SensorSpec | None = None,
    command_hold_ticks: int = 1,
) -> list[SyntheticFlight]:
    """Fly each plant of ``plants`` (one batch, one time grid, independent noise) with the controller
    designed for the nominal plant, ``source`` in the loop, all sensors at their default noise.
    ``z0_m`` > 0 starts in hover at that altitude (a recording started in flight). ``sensor``
    replaces the default spec of the source in the loop (recorded under ``source``).
    ``command_hold_ticks``: the plant flies every n-th command, held (the px4_bridge's setpoint rate)."""
    if source not in ONBOARD_SOURCES:
        raise ValueError(f"source must be one of {ONBOARD_SOURCES}, got {source!r}")
    plist = list(plants)
    n = len(plist)
    gains = gains or design(PlantParams())
    reference = reference or climb_descent_reference(duration_s)
    ctl = DigitalController(gains, batch=n)
    ctl.reset(z=z0_m, thrust_n=gains.hover_thrust_n if z0_m > 0 else None)
    rec = _RecordingController(ctl, command_hold_ticks)
    res = simulate(
        plist,
        gains,
        duration_s,
        reference,
        sensor=sensor or DEFAULT_SENSORS[source],
        seed=seed,
        controller=rec,
        process_noise_n=process_noise_n,
        z0_m=z0_m,
    )
    dt = gains.dt
    k = res.t.shape[0]
    t = np.arange(k) * dt
    # simulate records the state after each tick; the state at tick i is the one recorded at i - 1
    z = np.hstack([np.full((n, 1), max(z0_m, 0.0)), res.z[:, :-1]])
    v = np.hstack([np.zeros((n, 1)), res.v[:, :-1]])
    samples: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for s in ONBOARD_SOURCES:
        spec = (sensor or DEFAULT_SENSORS[s]) if s == source else DEFAULT_SENSORS[s]
        if s == source:
            ticks = np.array([i for i, _ in rec.samples], dtype=float)
            ys = np.array([y for _, y in rec.samples]).reshape(len(rec.samples), n)
        else:
            model = AltitudeSensorModel(spec, n, np.random.default_rng([seed, ONBOARD_SOURCES.index(s) + 1]), dt)
            tick_list, y_list = [], []
            for i in range(k):
                y = model.step(i * dt, z[:, i])
                if y is not None:
                    tick_list.append(i)
                    y_list.append(y)
            ticks = np.array(tick_list, dtype=float)
            ys = np.array(y_list).reshape(len(y_list), n)
        release = ticks * dt
        samples[s] = (release - spec.latency_s, release, ys)
    flights = []
    for j, p in enumerate(plist):
        per = {s: (tm, tr, ys[:, j]) for s, (tm, tr, ys) in samples.items()}
        flights.append(SyntheticFlight(p, source, dt, t, res.u[j].copy(), z[j], v[j], res.r.copy(), per))
    return flights


def _header(t_ns: int, frame: str) -> object:
    sec, nanosec = divmod(t_ns, 1_000_000_000)
    stamp = TYPESTORE.types["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=int(nanosec))
    return TYPESTORE.types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def write_flight_bag(
    path: str | Path,
    flight: SyntheticFlight,
    storage: str = "sqlite3",
    start_time_s: float = WALL_CLOCK_START_S,
    truth_rate_hz: float = 100.0,
    stamp_offset_s: float = 0.0,
    stamped_commands: bool = False,
    command_batch: int = 1,
) -> Path:
    """Write ``flight`` as a rosbag2 bag at ``path`` (must not exist); times offset by ``start_time_s``
    (0 for a sim-time recording, a wall-clock epoch otherwise). ``stamp_offset_s`` moves the header
    stamps of the sensors against the log times (a sensor on another clock). ``stamped_commands`` adds
    thrust_setpoint (Vector3Stamped, stamped with the tick's time) as the controller publishes it;
    ``command_batch`` > 1 logs the commands in batches of that many with the first one's time, as a
    recorder that drains its queue in batches does. Returns the path."""
    path = Path(path)
    ts = TYPESTORE
    t = ts.types
    float64, fluid, navsat, navstat = (
        t["std_msgs/msg/Float64"],
        t["sensor_msgs/msg/FluidPressure"],
        t["sensor_msgs/msg/NavSatFix"],
        t["sensor_msgs/msg/NavSatStatus"],
    )
    pose_st, pose, point, quat = (
        t["geometry_msgs/msg/PoseStamped"],
        t["geometry_msgs/msg/Pose"],
        t["geometry_msgs/msg/Point"],
        t["geometry_msgs/msg/Quaternion"],
    )
    odom, pwc, twc, twist, vec, vec_st = (
        t["nav_msgs/msg/Odometry"],
        t["geometry_msgs/msg/PoseWithCovariance"],
        t["geometry_msgs/msg/TwistWithCovariance"],
        t["geometry_msgs/msg/Twist"],
        t["geometry_msgs/msg/Vector3"],
        t["geometry_msgs/msg/Vector3Stamped"],
    )
    identity = quat(x=0.0, y=0.0, z=0.0, w=1.0)
    cov36 = np.zeros(36)
    cov9 = np.zeros(9)

    start_ns = round(start_time_s * 1e9)

    def ns(x: float) -> int:
        # integer nanoseconds: a float of 1.7e9 s cannot hold the microseconds
        return start_ns + round(float(x) * 1e9)

    messages: list[tuple[int, str, object]] = []
    logged = flight.t_s[(np.arange(flight.t_s.shape[0]) // command_batch) * command_batch]
    for ti, tl, ui in zip(flight.t_s, logged, flight.u, strict=True):
        messages.append((ns(tl), "thrust_cmd", float64(data=float(ui))))
        if stamped_commands:
            cmd = vec_st(header=_header(ns(ti), "base_link"), vector=vec(x=0.0, y=0.0, z=float(ui)))
            messages.append((ns(tl), "thrust_setpoint", cmd))
    tm, tr, ys = flight.samples["pressure"]
    pa = altitude_to_pressure_pa(ys, GROUND_PRESSURE_PA)
    for a, b, p in zip(tm, tr, pa, strict=True):
        msg = fluid(header=_header(ns(stamp_offset_s + a), "baro"), fluid_pressure=float(p), variance=0.0)
        messages.append((ns(b), "sensors/pressure", msg))
    tm, tr, ys = flight.samples["gps"]
    status = navstat(status=0, service=1)
    for a, b, y in zip(tm, tr, ys, strict=True):
        msg = navsat(
            header=_header(ns(stamp_offset_s + a), "gps"),
            status=status,
            latitude=47.07,
            longitude=15.44,
            altitude=float(HOME_ALTITUDE_M + y),
            position_covariance=cov9,
            position_covariance_type=0,
        )
        messages.append((ns(b), "sensors/gps", msg))
    tm, tr, ys = flight.samples["slam"]
    for a, b, y in zip(tm, tr, ys, strict=True):
        p = pose(position=point(x=0.0, y=0.0, z=float(y)), orientation=identity)
        messages.append((ns(b), "slam/pose", pose_st(header=_header(ns(stamp_offset_s + a), "map"), pose=p)))
    every = max(1, round(1.0 / (truth_rate_hz * flight.dt)))
    for i in range(0, flight.t_s.shape[0], every):
        ti = float(flight.t_s[i])
        p = pose(position=point(x=0.0, y=0.0, z=float(flight.z[i])), orientation=identity)
        tw = twist(linear=vec(x=0.0, y=0.0, z=float(flight.v[i])), angular=vec(x=0.0, y=0.0, z=0.0))
        msg = odom(
            header=_header(ns(ti), "odom"),
            child_frame_id="base_link",
            pose=pwc(pose=p, covariance=cov36),
            twist=twc(twist=tw, covariance=cov36),
        )
        messages.append((ns(ti), "ground_truth", msg))
    every = max(1, round(0.1 / flight.dt))
    for i in range(0, flight.t_s.shape[0], every):
        messages.append((ns(float(flight.t_s[i])), "altitude_setpoint", float64(data=float(flight.r[i]))))
    messages.sort(key=lambda m: m[0])
    with Writer(path, version=9, storage_plugin=STORAGES[storage]) as writer:
        conns = {}
        for topic, typ in (
            ("thrust_cmd", float64),
            ("sensors/pressure", fluid),
            ("sensors/gps", navsat),
            ("slam/pose", pose_st),
            ("ground_truth", odom),
            ("altitude_setpoint", float64),
            *((("thrust_setpoint", vec_st),) if stamped_commands else ()),
        ):
            conns[topic] = (writer.add_connection("/" + topic, typ.__msgtype__, typestore=ts), typ.__msgtype__)
        for stamp, topic, msg in messages:
            conn, msgtype = conns[topic]
            writer.write(conn, stamp, ts.serialize_cdr(msg, msgtype))
    return path


def flight_data(flight: SyntheticFlight, source: str):  # -> identification.FlightData
    """What ``identification.load_flight`` reads from the bag of ``flight`` for ``source``, without
    writing the bag: raw values as the messages carry them, through the same conversion."""
    from altitude_lqg.identification.identify import FlightData
    from altitude_lqg.plant.sensors import altitude_series

    tm, _, ys = flight.samples[source]
    if source == "pressure":
        raw = np.asarray(altitude_to_pressure_pa(ys, GROUND_PRESSURE_PA), dtype=float)
    elif source == "gps":
        raw = HOME_ALTITUDE_M + ys
    else:
        raw = np.asarray(ys, dtype=float)
    z, valid, _ = altitude_series(source, raw)
    t0 = flight.t_s[0]
    u = np.clip(flight.u, 0.0, 1.0)
    return FlightData("synthetic", source, flight.t_s - t0, u, tm[valid] - t0, z[valid], "header")


def interval_coverage(
    plants: Sequence[PlantParams],
    source: str,
    duration_s: float = 60.0,
    seed: int = 0,
    batch: int = 50,
    **fit_kwargs: object,
) -> list[dict]:
    """Closed-loop flights on ``source``, identified from ``source``: per plant, whether each 95 %
    interval holds the truth, the relative errors and the flags (the identification benchmark)."""
    from altitude_lqg.core.errors import UserError
    from altitude_lqg.identification.identify import fit_flight

    rows = []
    for start in range(0, len(plants), batch):
        chunk = list(plants[start : start + batch])
        for p, fl in zip(chunk, simulate_flights(chunk, duration_s, source, seed=seed + start), strict=True):
            try:
                fit = fit_flight(flight_data(fl, source), p.m, **fit_kwargs)  # type: ignore[arg-type]
            except UserError as exc:  # e.g. a GPS-flown flight whose take-off the noise hides
                rows.append({"plant": p, "fit": None, "error": str(exc)})
                continue
            row: dict = {"plant": p, "fit": fit}
            for name, true in (("tau", p.tau), ("tmax_over_m", p.tmax / p.m), ("zeta_over_m", p.zeta / p.m)):
                e = getattr(fit, name)
                row[name] = {"covered": e.ci95[0] <= true <= e.ci95[1], "error": e.value / true - 1}
            row["tau_flagged"], row["zeta_flagged"] = fit.tau_poorly_determined, fit.zeta_poorly_determined
            rows.append(row)
    return rows
