"""Altitude sources: conversions from sensor messages to altitude, and simulated sensor models.

Conversions are the single definition used by the controller node, the simulator and the
identification, so that all three agree on what altitude a message means.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from altitude_lqg.params import check_fields

# International Standard Atmosphere, troposphere
ISA_P0_PA = 101325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_PER_M = 0.0065
ISA_G = 9.80665
ISA_M_KG_PER_MOL = 0.0289644
ISA_R_J_PER_MOL_K = 8.3144598
_ISA_EXP = ISA_R_J_PER_MOL_K * ISA_LAPSE_K_PER_M / (ISA_G * ISA_M_KG_PER_MOL)  # about 0.1903

SOURCES = ("pressure", "gps", "slam")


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
    scale = ISA_T0_K / ISA_LAPSE_K_PER_M
    return scale * ((reference_pa / ISA_P0_PA) ** _ISA_EXP - (np.asarray(pressure_pa) / ISA_P0_PA) ** _ISA_EXP)


@dataclass(frozen=True)
class SensorSpec:
    """A simulated altitude sensor and what the observer assumes of it.

    rate_hz: sample rate; noise_std_m: white noise on altitude; latency_s: delay of each sample;
    drift_std_m_per_sqrt_s: random-walk bias (barometer); dropout_rate_hz / dropout_s: how often
    and how long the sensor goes silent (SLAM); input_noise_scale: the observer's LTR input-noise
    weight for this source (1 = paper's recovery; less = slower observer for a poor sensor).
    """

    name: str
    rate_hz: float
    noise_std_m: float
    latency_s: float = 0.0
    drift_std_m_per_sqrt_s: float = 0.0
    dropout_rate_hz: float = 0.0
    dropout_s: float = 0.0
    input_noise_scale: float = 1.0

    def __post_init__(self) -> None:
        check_fields(self, f"{self.name}.")  # the parameter spec's ranges (altitude_lqg.params)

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
    "gps": SensorSpec("gps", rate_hz=5.0, noise_std_m=1.0, latency_s=0.1, input_noise_scale=1e-7),
    "slam": SensorSpec(
        "slam",
        rate_hz=30.0,
        noise_std_m=0.01,
        latency_s=0.03,
        dropout_rate_hz=0.02,
        dropout_s=0.5,
        input_noise_scale=1e-5,
    ),
}


class AltitudeSensorModel:
    """Samples of one simulated altitude sensor for n vehicles at once (arrays of shape (n,)).

    Call ``step(t, z_true)`` every simulation tick; it returns the altitude samples released at
    this tick (after latency) or None. Noise, drift and dropouts come from ``rng``, so a seed
    reproduces a run.
    """

    def __init__(self, spec: SensorSpec, n: int, rng: np.random.Generator, dt: float) -> None:
        self.spec = spec
        self.n = n
        self.rng = rng
        self.dt = dt
        self.bias = np.zeros(n)
        self._next_sample_t = 0.0
        self._pending: list[tuple[float, np.ndarray]] = []
        self._dropout_until = -1.0
        self.enabled = True

    def step(self, t: float, z_true: np.ndarray) -> np.ndarray | None:
        s = self.spec
        if s.drift_std_m_per_sqrt_s > 0:
            self.bias += self.rng.normal(0.0, s.drift_std_m_per_sqrt_s * math.sqrt(self.dt), self.n)
        if s.dropout_rate_hz > 0 and t >= self._dropout_until and self.rng.random() < s.dropout_rate_hz * self.dt:
            self._dropout_until = t + s.dropout_s
        if t + 1e-12 >= self._next_sample_t:
            self._next_sample_t += s.period_s
            if self.enabled and t >= self._dropout_until:
                y = z_true + self.bias + self.rng.normal(0.0, s.noise_std_m, self.n)
                self._pending.append((t + s.latency_s, y))
        if self._pending and self._pending[0][0] <= t + 1e-12:
            return self._pending.pop(0)[1]
        return None
