"""Sensor fault injection: a schedule of faults applied to a simulated vehicle's sensors; no ROS.

Fault kinds (``magnitude`` in metres of altitude, or metres per second for ``drift``):
    step     the sensor's altitude is offset by ``magnitude`` from ``start_s`` (barometer: weather
             front, ventilation or ground effect; a bias that stays)
    jump     the same mechanics for GPS / SLAM (multipath, re-localisation): a discontinuity
    drift    the offset grows at ``magnitude`` m/s from ``start_s`` (barometer temperature drift)
    freeze   the sensor repeats its last value with fresh stamps (a stuck driver)
    dropout  the sensor publishes nothing (SLAM tracking lost, cable)
Each fault lasts ``duration_s`` (inf = until the end); when it ends, the sensor is healthy again
(an offset goes back to 0).

:class:`FaultInjector` acts on :class:`~altitude_lqg.sim.vehicle.SimulatedVehicle` through its fault
hooks (``faults[name].bias_m``, ``faults[name].frozen``, ``sensors[name].enabled``):
``injector.apply(vehicle)`` once per control period before ``vehicle.samples()``. The offline tests
(``test/test_faults.py``) drive it so. The simulator node does not run a schedule; a live run injects
the same faults by setting its parameters ``<s>.bias_m``, ``<s>.frozen`` and ``<s>.enabled``, which
set the same hooks.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol

from altitude_lqg.core.errors import UserError
from altitude_lqg.plant.sensors import SOURCES

KINDS = ("step", "jump", "drift", "freeze", "dropout")


@dataclass(frozen=True)
class Fault:
    """One fault on one source (see the module docstring for the kinds)."""

    source: str
    kind: str
    start_s: float
    duration_s: float = math.inf
    magnitude: float = 0.0

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise UserError(f"fault: unknown source {self.source!r} (one of: {', '.join(SOURCES)})")
        if self.kind not in KINDS:
            raise UserError(f"fault: unknown kind {self.kind!r} (one of: {', '.join(KINDS)})")
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            raise UserError(f"fault: start_s must be >= 0, got {self.start_s!r}")
        if not (self.duration_s > 0 and not math.isnan(self.duration_s)):
            raise UserError(f"fault: duration_s must be > 0, got {self.duration_s!r}")
        if not math.isfinite(self.magnitude):
            raise UserError(f"fault: magnitude must be finite, got {self.magnitude!r}")

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.start_s + self.duration_s

    def offset_m(self, t: float) -> float:
        """Altitude offset this fault adds at time t [m]."""
        if not self.active(t):
            return 0.0
        if self.kind in ("step", "jump"):
            return self.magnitude
        if self.kind == "drift":
            return self.magnitude * (t - self.start_s)
        return 0.0


class _FaultHook(Protocol):
    bias_m: float
    frozen: bool


class _SensorModel(Protocol):
    enabled: bool


class Vehicle(Protocol):
    """What the injector needs of a simulated vehicle (SimulatedVehicle has it)."""

    t: float
    faults: dict[str, _FaultHook]
    sensors: dict[str, _SensorModel]


class FaultInjector:
    """Applies a fault schedule to a vehicle's sensor hooks; counts how often each fault acted."""

    def __init__(self, faults: Iterable[Fault]) -> None:
        self.faults = tuple(faults)
        self._base_enabled: dict[str, bool] | None = None
        self.active_ticks = dict.fromkeys(range(len(self.faults)), 0)

    def apply(self, vehicle: Vehicle, t: float | None = None) -> None:
        """Set the vehicle's fault hooks for time t (default: vehicle.t); call once per control period."""
        now = vehicle.t if t is None else t
        if self._base_enabled is None:  # what the configuration enabled, restored when a dropout ends
            self._base_enabled = {n: bool(vehicle.sensors[n].enabled) for n in SOURCES}
        bias = dict.fromkeys(SOURCES, 0.0)
        frozen = dict.fromkeys(SOURCES, False)
        dropped = dict.fromkeys(SOURCES, False)
        for i, f in enumerate(self.faults):
            if not f.active(now):
                continue
            self.active_ticks[i] += 1
            bias[f.source] += f.offset_m(now)
            frozen[f.source] |= f.kind == "freeze"
            dropped[f.source] |= f.kind == "dropout"
        for n in SOURCES:
            hook = vehicle.faults[n]
            hook.bias_m = bias[n]
            hook.frozen = frozen[n]
            vehicle.sensors[n].enabled = self._base_enabled[n] and not dropped[n]
