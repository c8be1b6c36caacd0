"""Offline closed loop: nonlinear plant + simulated sensor + the digital controller, vectorised.

The same plant (:class:`~altitude_lqg.model.NonlinearPlant`), sensor model and controller
(:class:`~altitude_lqg.controller.DigitalController`) as the ROS 2 nodes use, stepped at the
controller rate for n vehicles at once (Monte Carlo draws share the time grid, not the noise).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from altitude_lqg.controller import DigitalController
from altitude_lqg.design import DigitalGains, ObserverGain, sensor_observer_gain
from altitude_lqg.model import NonlinearPlant, PlantParams
from altitude_lqg.sensors import DEFAULT_SENSORS, AltitudeSensorModel, SensorSpec


class BatchController(Protocol):
    """What the loop needs of a controller: measurement update, then one control tick."""

    def correct(self, y: np.ndarray, gain: ObserverGain) -> np.ndarray: ...

    def update(self, r: np.ndarray | float) -> np.ndarray: ...


@dataclass
class SimResult:
    """Recorded every ``record_every`` ticks: t (k,), r (k,), and (n, k) arrays per vehicle."""

    t: np.ndarray
    r: np.ndarray
    z: np.ndarray
    v: np.ndarray
    thrust_n: np.ndarray
    u: np.ndarray
    z_hat: np.ndarray
    wind_mps: np.ndarray


def step_reference(step_time_s: float, before_m: float, after_m: float) -> Callable[[float], float]:
    return lambda t: after_m if t >= step_time_s else before_m


def simulate(
    plants: PlantParams | list[PlantParams],
    gains: DigitalGains,
    duration_s: float,
    reference: Callable[[float], float],
    sensor: SensorSpec | None = None,
    seed: int = 0,
    z0_m: float = 0.0,
    wind: Callable[[float], np.ndarray | float] | None = None,
    controller: BatchController | None = None,
    record_every: int = 1,
    process_noise_n: float = 0.0,
) -> SimResult:
    """Fly ``plants`` (one or a batch) for ``duration_s`` under ``reference(t)`` [m].

    z0_m = 0 starts on the ground with the trim command; z0_m > 0 starts in hover there.
    ``process_noise_n``: std of a white force disturbance [N] added to the thrust each tick.
    """
    plist = [plants] if isinstance(plants, PlantParams) else list(plants)
    n = len(plist)
    dt = gains.dt
    rng = np.random.default_rng(seed)
    spec = sensor or DEFAULT_SENSORS["pressure"]
    obs = sensor_observer_gain(gains, spec.period_s, spec.noise_std_m, spec.input_noise_scale)
    plant = NonlinearPlant(plist, dt)
    hover = np.array([p.m * p.g for p in plist])
    if z0_m > 0:
        plant.reset(z=z0_m, thrust_n=hover)
    else:
        plant.reset(z=0.0, thrust_n=np.zeros(n))
    if controller is None:
        ctl = DigitalController(gains, batch=n)
        ctl.reset(z=z0_m, thrust_n=gains.hover_thrust_n if z0_m > 0 else None)
        controller = ctl
    sens = AltitudeSensorModel(spec, n, rng, dt)
    steps = round(duration_s / dt)
    k_rec = (steps + record_every - 1) // record_every
    out = {key: np.empty((n, k_rec)) for key in ("z", "v", "thrust_n", "u", "z_hat", "wind_mps")}
    t_rec = np.empty(k_rec)
    r_rec = np.empty(k_rec)
    force_to_v = dt / np.array([p.m for p in plist])
    for k in range(steps):
        t = k * dt
        y = sens.step(t, plant.state[:, 0])
        if y is not None:
            controller.correct(y, obs)
        r = reference(t)
        u = controller.update(r)
        w = 0.0 if wind is None else wind(t)
        state = plant.step(u, w)
        if process_noise_n > 0:
            state[:, 1] += rng.normal(0.0, process_noise_n, n) * force_to_v
        if k % record_every == 0:
            j = k // record_every
            t_rec[j] = t + dt
            r_rec[j] = r
            out["z"][:, j] = state[:, 0]
            out["v"][:, j] = state[:, 1]
            out["thrust_n"][:, j] = state[:, 2]
            out["u"][:, j] = u
            out["z_hat"][:, j] = getattr(controller, "z", np.nan)
            out["wind_mps"][:, j] = w
    return SimResult(t=t_rec, r=r_rec, **out)
