"""The simulated vehicle: nonlinear plant (eqs 7-8, ground contact), vertical wind, three altitude sensors; no ROS.

Stepped once per control period by the ``plant_simulator`` node (real time or lockstep) and by the
offline tests of the estimator (``test/test_estimator.py``, ``test/test_faults.py``), which drive it
with no ROS graph. ``faults[name]`` (:class:`SensorFault`) and ``sensors[name].enabled`` are the
fault hooks that the simulator's ``<s>.bias_m`` / ``<s>.frozen`` / ``<s>.enabled`` parameters and
:class:`altitude_lqg.testing.faults.FaultInjector` set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from altitude_lqg.core.errors import UserError
from altitude_lqg.plant.model import NonlinearPlant, PlantParams, load_plant
from altitude_lqg.plant.sensors import (
    DEFAULT_SENSORS,
    ONBOARD_SOURCES,
    SOURCES,
    AltitudeSensorModel,
    SensorSpec,
    altitude_to_pressure_pa,
)
from altitude_lqg.plant.wind import Gust, WindConfig, WindModel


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

    value: pressure [Pa] for 'pressure', altitude above mean sea level [m] for 'gps', map z [m] for 'slam';
    velocity_mps: the vertical velocity (up) the sensor reports with it (GPS), else None.
    """

    source: str
    stamp_s: float
    value: float
    velocity_mps: float | None = None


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
        # streams: pressure, gps, slam, wind, px4, GPS velocity (each added last, so that it changed no other)
        seeds = np.random.SeedSequence(seed).spawn(6)
        order = ("pressure", "gps", "slam", "wind", "px4", "gps_velocity")
        self._rngs = {name: np.random.default_rng(seeds[order.index(name)]) for name in SOURCES}
        specs = dict(DEFAULT_SENSORS)
        specs.update(sensors or {})
        gps_v = np.random.default_rng(seeds[order.index("gps_velocity")])
        self.sensors = {
            name: AltitudeSensorModel(
                specs[name], 1, self._rngs[name], self.dt, velocity_rng=gps_v if name == "gps" else None
            )
            for name in SOURCES
        }
        for name, on in {**{n: n in ONBOARD_SOURCES for n in SOURCES}, **(enabled or {})}.items():
            self.sensors[name].enabled = bool(on)
        self.faults = {name: SensorFault() for name in SOURCES}
        self._last_value: dict[str, float] = {}
        self._last_velocity: dict[str, float] = {}
        cfg = wind or WindConfig()
        self.wind_model = (
            None
            if cfg.is_calm
            else WindModel(cfg, self.dt / self.substeps, 1, seed=int(seeds[order.index("wind")].generate_state(1)[0]))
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
        z, v = self.plant.state[:, 0], self.plant.state[:, 1]
        for name, model in self.sensors.items():
            y = model.step(self.t, z, v)
            if y is None:
                continue
            velocity = None if model.velocity is None else float(model.velocity[0])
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
            if fault.frozen and velocity is not None:
                velocity = self._last_velocity.get(name, velocity)
            self._last_value[name] = value
            if velocity is not None:
                self._last_velocity[name] = velocity
            out.append(Sample(name, max(0.0, self.t - model.spec.latency_s), value, velocity))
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
