"""Altitude sources: conversions from sensor messages to altitude, and simulated sensor models.

Conversions are the single definition used by the controller node, the simulator and the
identification, so that all three agree on what altitude a message means. Each source has

- validity rules (``pressure_reason``/``gps_reason``/``slam_reason`` for one message, the
  ``*_valid`` functions for arrays of them): a rejection reason, or None for a usable value;
- a frame origin, chosen separately from the conversion (the first valid pressure, the mean of the
  first ``home_samples`` GPS fixes, the first valid pose: ``*_origin``), since a fusing estimator
  treats the frame zero as a bias of its own;
- the conversion relative to that origin (``pressure_altitude_m``/``_array``, ``altitude - home``,
  ``z - origin``).

The stateful ``*Converter`` classes put the three together for the node, one message at a time;
:func:`altitude_series` does the same for a recorded array (identification).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from altitude_lqg.core.errors import UserError
from altitude_lqg.core.parameters import check_fields

# International Standard Atmosphere, troposphere
ISA_P0_PA = 101325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_PER_M = 0.0065
ISA_G = 9.80665
ISA_M_KG_PER_MOL = 0.0289644
ISA_R_J_PER_MOL_K = 8.3144598
_ISA_EXP = ISA_R_J_PER_MOL_K * ISA_LAPSE_K_PER_M / (ISA_G * ISA_M_KG_PER_MOL)  # about 0.1903

SOURCES = ("pressure", "gps", "slam", "px4")
# The sensors a vehicle carries, fused together. px4 is PX4's own fused estimate (the px4_bridge's
# px4/altitude): flying through PX4 it is the only source, never fused again with the raw sensors it
# already contains, so "every source present" means these three.
ONBOARD_SOURCES = ("pressure", "gps", "slam")

# Validation limits for "absurd" values
MIN_PRESSURE_PA = 1.0e3  # far above any multicopter's ceiling
MAX_PRESSURE_PA = 2.0e5
MAX_ABS_ALTITUDE_M = 1.0e4  # altitude relative to the source's origin (raw pose z; GPS: twice this)
GPS_HOME_SAMPLES = 10  # GPS home altitude: mean of this many first fixes


def pressure_altitude_m(pressure_pa: float, reference_pa: float = ISA_P0_PA) -> float:
    """Altitude above the point where the pressure is ``reference_pa`` (ISA hypsometric formula)."""
    scale = ISA_T0_K / ISA_LAPSE_K_PER_M
    return scale * ((reference_pa / ISA_P0_PA) ** _ISA_EXP - (pressure_pa / ISA_P0_PA) ** _ISA_EXP)


def altitude_to_pressure_pa(altitude_m: float | np.ndarray, reference_pa: float = ISA_P0_PA) -> float | np.ndarray:
    """Inverse of :func:`pressure_altitude_m`."""
    scale = ISA_T0_K / ISA_LAPSE_K_PER_M
    ratio = (reference_pa / ISA_P0_PA) ** _ISA_EXP - np.asarray(altitude_m) / scale
    return ISA_P0_PA * ratio ** (1.0 / _ISA_EXP)


def pressure_altitude_array(pressure_pa: np.ndarray, reference_pa: float = ISA_P0_PA) -> np.ndarray:
    """Vectorised :func:`pressure_altitude_m`."""
    scale = ISA_T0_K / ISA_LAPSE_K_PER_M
    return scale * ((reference_pa / ISA_P0_PA) ** _ISA_EXP - (np.asarray(pressure_pa) / ISA_P0_PA) ** _ISA_EXP)


# ----------------------------------------------------------------------------------------------
# Validity rules: one message (a reason or None) and arrays of messages (True where usable)


def pressure_reason(pressure_pa: float) -> str | None:
    if not math.isfinite(pressure_pa):
        return "non_finite"
    if not MIN_PRESSURE_PA <= pressure_pa <= MAX_PRESSURE_PA:
        return "out_of_range"
    return None


def gps_reason(status: int, altitude_m: float) -> str | None:
    """``status`` < 0 is NavSatStatus.STATUS_NO_FIX: the altitude of such a fix means nothing."""
    if status < 0:
        return "no_fix"
    if not math.isfinite(altitude_m):
        return "non_finite"
    if abs(altitude_m) > 2 * MAX_ABS_ALTITUDE_M:
        return "out_of_range"
    return None


def slam_reason(z_m: float) -> str | None:
    if not math.isfinite(z_m):
        return "non_finite"
    if abs(z_m) > MAX_ABS_ALTITUDE_M:
        return "out_of_range"
    return None


def pressure_valid(pressure_pa: np.ndarray) -> np.ndarray:
    p = np.asarray(pressure_pa, dtype=float)
    with np.errstate(invalid="ignore"):
        return np.isfinite(p) & (p >= MIN_PRESSURE_PA) & (p <= MAX_PRESSURE_PA)


def gps_valid(altitude_m: np.ndarray, status: np.ndarray | None = None) -> np.ndarray:
    """``status`` None: no-fix samples already carry a NaN altitude (as :mod:`altitude_lqg.identification.bags`
    reads them)."""
    a = np.asarray(altitude_m, dtype=float)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(a) & (np.abs(a) <= 2 * MAX_ABS_ALTITUDE_M)
    return ok if status is None else ok & (np.asarray(status) >= 0)


def slam_valid(z_m: np.ndarray) -> np.ndarray:
    z = np.asarray(z_m, dtype=float)
    with np.errstate(invalid="ignore"):
        return np.isfinite(z) & (np.abs(z) <= MAX_ABS_ALTITUDE_M)


def source_valid(source: str, values: np.ndarray) -> np.ndarray:
    """The validity rule of ``source`` on an array of its raw values (Pa, GPS altitude or pose z)."""
    # px4: an altitude up [m] in PX4's local frame, checked as a pose z is
    return {"pressure": pressure_valid, "gps": gps_valid, "slam": slam_valid, "px4": slam_valid}[source](values)


# ----------------------------------------------------------------------------------------------
# Frame origins (what altitude 0 is), kept apart from the conversion


def pressure_origin(valid_pa: np.ndarray) -> float:
    """Reference pressure [Pa]: the first valid sample."""
    return float(valid_pa[0])


def gps_home(valid_altitude_m: np.ndarray, home_samples: int = GPS_HOME_SAMPLES) -> float:
    """Home altitude [m]: the mean of the first ``home_samples`` valid fixes (all of them if fewer)."""
    fixes = [float(a) for a in valid_altitude_m[:home_samples]]
    total = 0.0
    for a in fixes:  # summed in arrival order, as the node accumulates them
        total += a
    return total / len(fixes)


def slam_origin(valid_z_m: np.ndarray) -> float:
    """Origin [m]: the first valid pose z."""
    return float(valid_z_m[0])


def source_origin(source: str, valid_values: np.ndarray, gps_home_samples: int = GPS_HOME_SAMPLES) -> float:
    """The frame origin of ``source`` from its valid raw values in arrival order (at least one)."""
    if source == "pressure":
        return pressure_origin(valid_values)
    if source == "gps":
        return gps_home(valid_values, gps_home_samples)
    return slam_origin(valid_values)


def altitude_from_origin(source: str, values: np.ndarray, origin: float) -> np.ndarray:
    """Altitude [m] of raw values relative to ``origin`` (the pure conversion, no validity)."""
    if source == "pressure":
        return pressure_altitude_array(values, origin)
    return np.asarray(values, dtype=float) - origin


def altitude_series(
    source: str, values: np.ndarray, gps_home_samples: int = GPS_HOME_SAMPLES
) -> tuple[np.ndarray, np.ndarray, float]:
    """A recorded array of raw values as the controller converts it, vectorised.

    Returns (altitude [m] relative to the source's origin, NaN where the value is rejected; the
    validity mask; the origin). UserError when no value is valid.
    """
    if source not in SOURCES:
        raise UserError(f"unknown altitude source {source!r} (one of: {', '.join(SOURCES)})")
    v = np.asarray(values, dtype=float)
    valid = source_valid(source, v)
    if not valid.any():
        raise UserError(f"no valid {source} sample")
    origin = source_origin(source, v[valid], gps_home_samples)
    z = np.full(v.shape, np.nan)
    z[valid] = altitude_from_origin(source, v[valid], origin)
    return z, valid, origin


# ----------------------------------------------------------------------------------------------
# Scalar converters for the node: message fields -> altitude [m] relative to the source's origin,
# or a rejection reason


class PressureConverter:
    """Static pressure [Pa] -> ISA altitude [m] above the reference pressure.

    ``reference_pa`` 0 takes the first valid sample as the reference (altitude 0 at start).
    """

    def __init__(self, reference_pa: float = 0.0) -> None:
        ok = reference_pa == 0 or MIN_PRESSURE_PA <= reference_pa <= MAX_PRESSURE_PA
        if not (math.isfinite(reference_pa) and ok):
            raise UserError(f"reference pressure must be 0 (first sample) or in [1e3, 2e5] Pa, got {reference_pa!r}")
        self.reference_pa = float(reference_pa)

    def __call__(self, pressure_pa: float) -> float | str:
        reason = pressure_reason(pressure_pa)
        if reason is not None:
            return reason
        if self.reference_pa == 0.0:
            self.reference_pa = float(pressure_pa)
        return pressure_altitude_m(pressure_pa, self.reference_pa)


class GpsConverter:
    """NavSatFix altitude [m] -> altitude above home; home = mean of the first ``home_samples`` fixes.

    ``status`` < 0 (NavSatStatus.STATUS_NO_FIX) and NaN altitude are rejected. Until home is
    established the converter returns the reason 'initialising' (not a rejection).
    """

    def __init__(self, home_altitude_m: float = math.nan, home_samples: int = GPS_HOME_SAMPLES) -> None:
        if home_samples < 1:
            raise UserError(f"gps home_samples must be >= 1, got {home_samples}")
        self.home_samples = int(home_samples)
        self._fixes: list[float] = []
        self.home_m = float(home_altitude_m) if math.isfinite(home_altitude_m) else math.nan

    def __call__(self, status: int, altitude_m: float) -> float | str:
        reason = gps_reason(status, altitude_m)
        if reason is not None:
            return reason
        if math.isnan(self.home_m):
            self._fixes.append(altitude_m)
            if len(self._fixes) < self.home_samples:
                return "initialising"
            self.home_m = gps_home(np.array(self._fixes), self.home_samples)
        return altitude_m - self.home_m


def px4_std_reason(variance_m2: float) -> str | None:
    """PX4's altitude variance (epv^2, covariance[14] of px4/altitude): NaN/Inf or negative is malformed."""
    if not math.isfinite(variance_m2):
        return "non_finite"
    if variance_m2 < 0.0 or variance_m2 > MAX_ABS_ALTITUDE_M**2:
        return "out_of_range"
    return None


def sample_std_m(variance_m2: float) -> float | str | None:
    """A message's altitude variance [m^2] as that sample's noise std [m]: positive -> its root; 0 (a
    publisher that leaves it empty) -> None (the source's ``noise_std_m``); NaN/Inf, negative or absurd -> the
    rejection reason (the sample is malformed)."""
    reason = px4_std_reason(variance_m2)
    if reason is not None:
        return reason
    return math.sqrt(variance_m2) if variance_m2 > 0.0 else None


# sensor_msgs/NavSatFix position_covariance_type values whose covariance is measured, not made up
NAVSAT_COVARIANCE_KNOWN = (2, 3)  # COVARIANCE_TYPE_DIAGONAL_KNOWN, COVARIANCE_TYPE_KNOWN


def navsat_altitude_variance_m2(covariance_type: int, position_covariance: Sequence[float]) -> float:
    """The altitude (up) variance [m^2] of a NavSatFix: ``position_covariance[8]`` (ENU) when its type says it
    is known, else 0 (unknown or approximated: the source's ``noise_std_m`` applies)."""
    if covariance_type not in NAVSAT_COVARIANCE_KNOWN or len(position_covariance) != 9:
        return 0.0
    return float(position_covariance[8])


def pressure_altitude_scale_m_per_pa(pressure_pa: float, reference_pa: float = ISA_P0_PA) -> float:
    """|dz/dp| of the ISA conversion at ``pressure_pa`` [m/Pa] (about 0.083 m/Pa at sea level): a pressure
    std [Pa] times this is the altitude std [m] (the conversion is linear over a sample's noise)."""
    scale = ISA_T0_K / ISA_LAPSE_K_PER_M
    return scale * _ISA_EXP / ISA_P0_PA * (pressure_pa / ISA_P0_PA) ** (_ISA_EXP - 1.0)


def pressure_sample_std_m(pressure_pa: float, variance_pa2: float) -> float | str | None:
    """FluidPressure's ``variance`` [Pa^2] as the sample's altitude noise std [m] (see :func:`sample_std_m`)."""
    if not math.isfinite(variance_pa2) or variance_pa2 < 0.0:
        return "non_finite" if not math.isfinite(variance_pa2) else "out_of_range"
    if variance_pa2 == 0.0 or pressure_reason(pressure_pa) is not None:
        return None  # no variance given; a bad pressure is rejected by its own rule
    return sample_std_m(variance_pa2 * pressure_altitude_scale_m_per_pa(pressure_pa) ** 2)


class SlamConverter:
    """SLAM pose z [m] -> altitude above the first valid pose (``origin_z_m`` if given); the same for
    PX4's altitude (px4 source: PX4's local position, -z, resets already undone by the px4_bridge)."""

    def __init__(self, origin_z_m: float = math.nan) -> None:
        self.origin_m = float(origin_z_m)

    def __call__(self, z_m: float) -> float | str:
        reason = slam_reason(z_m)
        if reason is not None:
            return reason
        if math.isnan(self.origin_m):
            self.origin_m = float(z_m)
        return z_m - self.origin_m


@dataclass(frozen=True)
class SensorSpec:
    """A simulated altitude sensor and what the observer assumes of it.

    rate_hz: sample rate; noise_std_m: white noise on altitude; latency_s: delay of each sample;
    drift_std_m_per_sqrt_s: random-walk bias (barometer); dropout_rate_hz / dropout_s: how often
    and how long the sensor goes silent (SLAM); input_noise_scale: the observer's LTR input-noise
    weight for this source (1 = paper's recovery; less = slower observer for a poor sensor);
    velocity_noise_std_mps: white noise on the vertical velocity the sensor reports with each sample
    (a GNSS receiver's Doppler velocity; 0 = it reports none).
    """

    name: str
    rate_hz: float
    noise_std_m: float
    latency_s: float = 0.0
    drift_std_m_per_sqrt_s: float = 0.0
    dropout_rate_hz: float = 0.0
    dropout_s: float = 0.0
    input_noise_scale: float = 1.0
    velocity_noise_std_mps: float = 0.0

    def __post_init__(self) -> None:
        check_fields(self, f"{self.name}.")  # the parameter spec's ranges (altitude_lqg.config.params)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def with_(self, **changes: float) -> SensorSpec:
        return replace(self, **changes)


# Defaults: a fused barometer as on the Pelican's autopilot board, consumer GNSS, visual SLAM.
# input_noise_scale: with the paper's full recovery (1) the observer turns 5 cm of barometer noise
# into thrust commands that saturate most of the time (u std 0.46, 84 % saturated in a 1 m step
# test); 1e-5 keeps u std near 0.07 and the step overshoot near 4 %, at the cost of recovery.
DEFAULT_SENSORS: dict[str, SensorSpec] = {
    "pressure": SensorSpec(
        "pressure", rate_hz=50.0, noise_std_m=0.05, drift_std_m_per_sqrt_s=0.002, input_noise_scale=1e-5
    ),
    # GPS: 1 m of altitude noise; its Doppler vertical velocity (a consumer receiver's 0.1 m/s) comes with
    # each fix, stamped alike
    "gps": SensorSpec(
        "gps", rate_hz=5.0, noise_std_m=1.0, latency_s=0.1, input_noise_scale=1e-7, velocity_noise_std_mps=0.1
    ),
    "slam": SensorSpec(
        "slam",
        rate_hz=30.0,
        noise_std_m=0.01,
        latency_s=0.03,
        dropout_rate_hz=0.02,
        dropout_s=0.5,
        input_noise_scale=1e-5,
    ),
    # PX4's fused estimate as the px4_bridge publishes it (50 Hz: PX4 sends vehicle_local_position at
    # 50 Hz over uXRCE-DDS, dds_topics.yaml; the sample time as stamp); the noise
    # is what a sample without a variance is assumed to carry (the node takes epv^2 from each message)
    "px4": SensorSpec("px4", rate_hz=50.0, noise_std_m=0.01, input_noise_scale=1e-5),
}


class AltitudeSensorModel:
    """Samples of one simulated altitude sensor for n vehicles at once (arrays of shape (n,)).

    Call ``step(t, z_true)`` every simulation tick; it returns the altitude samples released at
    this tick (after latency) or None. Noise, drift and dropouts come from ``rng``, so a seed
    reproduces a run. With ``velocity_rng`` (and a spec with ``velocity_noise_std_mps`` > 0), pass
    ``v_true`` too: each sample then carries the vertical velocity at the same instant, with its noise
    from ``velocity_rng`` (a stream of its own, so the altitude samples stay as they were), in
    ``velocity`` after the ``step`` that releases it (None otherwise).
    """

    def __init__(
        self,
        spec: SensorSpec,
        n: int,
        rng: np.random.Generator,
        dt: float,
        velocity_rng: np.random.Generator | None = None,
    ) -> None:
        self.spec = spec
        self.n = n
        self.rng = rng
        self.velocity_rng = velocity_rng
        self.velocity: np.ndarray | None = None
        self.dt = dt
        self.bias = np.zeros(n)
        self._next_sample_t = 0.0
        self._pending: list[tuple[float, np.ndarray, np.ndarray | None]] = []
        self._dropout_until = -1.0
        self.enabled = True

    @property
    def reports_velocity(self) -> bool:
        """Whether its samples carry a vertical velocity (a velocity stream and a velocity noise)."""
        return self.velocity_rng is not None and self.spec.velocity_noise_std_mps > 0

    def step(self, t: float, z_true: np.ndarray, v_true: np.ndarray | None = None) -> np.ndarray | None:
        s = self.spec
        self.velocity = None
        if s.drift_std_m_per_sqrt_s > 0:
            self.bias += self.rng.normal(0.0, s.drift_std_m_per_sqrt_s * math.sqrt(self.dt), self.n)
        if s.dropout_rate_hz > 0 and t >= self._dropout_until and self.rng.random() < s.dropout_rate_hz * self.dt:
            self._dropout_until = t + s.dropout_s
        if t + 1e-12 >= self._next_sample_t:
            self._next_sample_t += s.period_s
            if self.enabled and t >= self._dropout_until:
                y = z_true + self.bias + self.rng.normal(0.0, s.noise_std_m, self.n)
                yv = None
                if self.reports_velocity and v_true is not None:
                    yv = v_true + self.velocity_rng.normal(0.0, s.velocity_noise_std_mps, self.n)
                self._pending.append((t + s.latency_s, y, yv))
        if self._pending and self._pending[0][0] <= t + 1e-12:
            _, y, self.velocity = self._pending.pop(0)
            return y
        return None
