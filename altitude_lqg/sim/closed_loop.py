"""Offline closed loop: nonlinear plant + simulated sensor + the digital controller, vectorised.

The same plant (:class:`~altitude_lqg.plant.model.NonlinearPlant`), sensor model and controller
(:class:`~altitude_lqg.estimation.digital_controller.DigitalController`) as the ROS 2 nodes use, stepped at the
controller rate for n vehicles at once (Monte Carlo draws share the time grid, not the noise).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from altitude_lqg.estimation.digital_controller import DigitalController
from altitude_lqg.estimation.fusion_filter import DEFAULT_BIAS_RW, FusionNoise, SourceNoise
from altitude_lqg.estimators.fused import FusedCore, FusedSettings
from altitude_lqg.estimators.ltr import EstimatorConfig
from altitude_lqg.flight.controller import FlightLimits
from altitude_lqg.flight.trajectory import TrajectoryLimits
from altitude_lqg.plant.model import NonlinearPlant, PlantParams
from altitude_lqg.plant.sensors import DEFAULT_SENSORS, AltitudeSensorModel, SensorSpec
from altitude_lqg.synthesis.design import DigitalGains, ObserverGain, sensor_observer_gain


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
    saturated_s: np.ndarray | None = None  # (n,) time [s] the command was clipped (u_cmd != u), every tick
    extra: dict[str, np.ndarray] | None = None  # fused runs: r_traj, phase, d_hat (n, k); frame_std_m (n,)


class PerDrawNoise:
    """A stand-in for ``np.random.Generator`` that gives each vehicle of a batch its own noise stream.

    ``normal(loc, scale, n)`` returns one standard normal per vehicle from that vehicle's generator
    (``np.random.default_rng(seeds[i])``), so vehicle i sees the same noise sequence whether it flies
    alone or in a batch of any size: a Monte Carlo draw can be re-flown alone. Normals are generated
    per vehicle in chunks (one generator call per vehicle per ``chunk`` calls), so the per-tick cost
    stays one array read. ``random()`` (a scalar, e.g. the sensor's dropout schedule, which is shared
    by the batch) comes from a separate generator seeded with ``shared_seed``.
    """

    def __init__(self, seeds: Sequence[int | Sequence[int]], shared_seed: int = 0, chunk: int = 2048) -> None:
        self.n = len(seeds)
        self._gens = [np.random.default_rng(s) for s in seeds]
        self._shared = np.random.default_rng(shared_seed)
        self._chunk = int(chunk)
        self._buf = np.empty((self._chunk, self.n))
        self._k = self._chunk

    def _refill(self) -> None:
        for i, g in enumerate(self._gens):
            self._buf[:, i] = g.standard_normal(self._chunk)
        self._k = 0

    def normal(self, loc: float = 0.0, scale: float = 1.0, size: int | None = None) -> np.ndarray:
        if size not in (None, self.n):
            raise ValueError(f"PerDrawNoise gives one normal per vehicle ({self.n}), not size={size}")
        if self._k == self._chunk:
            self._refill()
        z = self._buf[self._k]
        self._k += 1
        return loc + scale * z

    def random(self) -> float:
        return float(self._shared.random())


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
    *,
    noise_seeds: Sequence[int | Sequence[int]] | None = None,
    saturation_from_s: float = 0.0,
) -> SimResult:
    """Fly ``plants`` (one or a batch) for ``duration_s`` under ``reference(t)`` [m].

    z0_m = 0 starts on the ground with the trim command; z0_m > 0 starts in hover there.
    ``process_noise_n``: std of a white force disturbance [N] added to the thrust each tick.
    ``controller``: anything with ``correct``/``update`` (default: the LQG/LTR DigitalController);
    a given controller is used as it is (the caller resets it).
    ``noise_seeds``: one seed per vehicle; then each vehicle's sensor and process noise come from
    its own stream (:class:`PerDrawNoise`) and do not depend on the batch; ``seed`` then only seeds
    what the batch shares (sensor dropouts). Default (None): one generator seeded with ``seed``.
    The result's ``saturated_s`` counts, every tick from ``saturation_from_s`` on, the time the
    controller clipped its command (u_cmd != u).
    """
    plist = [plants] if isinstance(plants, PlantParams) else list(plants)
    n = len(plist)
    dt = gains.dt
    if noise_seeds is not None:
        if len(noise_seeds) != n:
            raise ValueError(f"noise_seeds has {len(noise_seeds)} entries for {n} plants")
        rng = PerDrawNoise(noise_seeds, shared_seed=seed)
    else:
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
    saturated_ticks = np.zeros(n)
    for k in range(steps):
        t = k * dt
        y = sens.step(t, plant.state[:, 0])
        if y is not None:
            controller.correct(y, obs)
        r = reference(t)
        u = controller.update(r)
        u_cmd = getattr(controller, "u_cmd", u)
        if t >= saturation_from_s:
            saturated_ticks += u_cmd != u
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
    return SimResult(t=t_rec, r=r_rec, **out, saturated_s=saturated_ticks * dt)


SampleHook = Callable[[str, float, np.ndarray], "np.ndarray | None"]


def _fused_core(
    gains: DigitalGains,
    config: EstimatorConfig | None,
    fused: FusedSettings | None,
    specs: dict[str, SensorSpec],
    reference: str,
    trajectory: TrajectoryLimits | None,
    flight: FlightLimits | None,
    z0_m: float,
    n: int,
) -> FusedCore:
    """The fused estimator of n vehicles with the node's settings: the reference source, each source's measurement
    model the simulated sensor's spec, the trajectory and flight limits if given, started at ``z0_m``."""
    cfg = config or EstimatorConfig()
    cfg = cfg.with_(
        sensor_source=reference,
        sources={s: dataclasses.replace(cfg.sources[s], spec=specs[s]) for s in cfg.sources},
    )
    fs = fused or FusedSettings()
    fs = dataclasses.replace(
        fs,
        trajectory=trajectory or fs.trajectory,
        flight=flight or fs.flight,
        initial_altitude_m=max(z0_m, 0.0),
    )
    return FusedCore(gains, cfg, fs, n)


def _sensor_models(
    specs: dict[str, SensorSpec], sources: Sequence[str], seeds: Sequence[Sequence[int]], seed: int, dt: float
) -> dict[str, AltitudeSensorModel]:
    """Each source's simulated sensor for the vehicles of ``seeds``: its own noise stream per vehicle
    (``seeds[i] + [100 + source index]``, the velocity's ``+ [200 + index]``)."""
    n = len(seeds)
    return {
        s: AltitudeSensorModel(
            specs[s],
            n,
            PerDrawNoise([[*map(int, sd), 100 + k] for sd in seeds], seed + k),
            dt,
            velocity_rng=PerDrawNoise([[*map(int, sd), 200 + k] for sd in seeds], seed + 200 + k)
            if specs[s].velocity_noise_std_mps > 0
            else None,
        )
        for k, s in enumerate(sources)
    }


def _checked_switches(switches: Sequence[tuple[float, str]], sources: Sequence[str]) -> list[tuple[float, str]]:
    """The reference switches in time order, each to one of ``sources``."""
    for _, source in switches:
        if source not in sources:
            raise ValueError(f"reference switch to {source!r}: not among the sources {list(sources)}")
    return sorted(switches)


def _deliver_samples(
    core: FusedCore,
    sensors: dict[str, AltitudeSensorModel],
    t: float,
    state: np.ndarray,
    sample_hook: SampleHook | None,
    age: dict[str, int],
    with_velocity: Sequence[str],
) -> None:
    """The samples each source's sensor delivers at t (changed or dropped by ``sample_hook``), fused with their
    latency ``age`` [ticks]."""
    for s, sensor in sensors.items():
        y = sensor.step(t, state[:, 0], state[:, 1])
        if y is None:
            continue
        if sample_hook is not None:
            y = sample_hook(s, t, y)
            if y is None:
                continue
        core.arrived(s, t)
        core.apply(s, y, age[s], t)
        if s in with_velocity:
            core.apply_velocity(s, sensor.velocity, age[s], t)


def simulate_fused(
    plants: PlantParams | list[PlantParams],
    gains: DigitalGains,
    duration_s: float,
    setpoint: Callable[[float], float],
    *,
    sources: Sequence[str] = ("pressure", "gps", "slam"),
    reference: str = "pressure",
    sensors: dict[str, SensorSpec] | None = None,
    fused: FusedSettings | None = None,
    config: EstimatorConfig | None = None,
    seed: int = 0,
    noise_seeds: Sequence[Sequence[int]] | None = None,
    wind: Callable[[float], np.ndarray | float] | None = None,
    record_every: int = 1,
    process_noise_n: float = 0.0,
    trajectory: TrajectoryLimits | None = None,
    flight: FlightLimits | None = None,
    z0_m: float = 0.0,
    reference_switches: Sequence[tuple[float, str]] = (),
    sample_hook: SampleHook | None = None,
    plant_changes: Sequence[tuple[float, list[PlantParams]]] = (),
    counts_at_s: Sequence[float] = (),
) -> SimResult:
    """Fly ``plants`` with the controller node's fused estimator (:class:`~altitude_lqg.estimators.fused.FusedCore`,
    every vehicle its own covariance, gating, faults, fallback and adaptation), every listed source present.

    ``reference_switches``: (time [s], source) at which the height reference moves to that source (the
    node's ``sensor_source`` set in flight). ``fused`` / ``config``: the estimator's settings (default: the
    node's defaults, with ``trajectory`` and ``flight`` if given); the sources' measurement models are
    ``sensors`` (the simulated sensors' specs), as the node's parameters would state them.
    ``sample_hook(source, t, y)``: the sample every vehicle's sensor delivers at t, changed (a fault: an
    offset, an outlier) or None (dropped). ``plant_changes``: (time [s], plants) from which the vehicles
    are those plants (a payload picked up: the state is kept). ``counts_at_s``: times at which the estimator's
    counts are also kept, as a flight of that duration ends with them (``extra["count_<key>@<t>"]``).

    The vehicles start on the ground (landed, idle) unless ``z0_m`` > 0 (in hover there, airborne).
    Each source's samples come from its own noise stream per vehicle (``noise_seeds[i] + [source
    index]``), released after the source's latency and fused with it. ``extra`` holds per vehicle the
    trajectory (r_traj), the phase, d_hat and the adaptation level w (n, k), and the frame zero's std at
    lift-off and the estimator's counts (gated samples, faults, model and frame resets, fallbacks) (n,).
    """
    plist = [plants] if isinstance(plants, PlantParams) else list(plants)
    n = len(plist)
    dt = gains.dt
    specs = {**DEFAULT_SENSORS, **(sensors or {})}
    unknown = [s for s in sources if s not in specs]
    if unknown or reference not in sources:
        raise ValueError(f"sources {list(sources)} must be known and include the reference {reference!r}")
    seeds = noise_seeds or [[seed, i] for i in range(n)]
    if len(seeds) != n:
        raise ValueError(f"noise_seeds has {len(seeds)} entries for {n} plants")
    core = _fused_core(gains, config, fused, specs, reference, trajectory, flight, z0_m, n)
    sens = _sensor_models(specs, sources, seeds, seed, dt)
    with_velocity = [s for s in sources if specs[s].velocity_noise_std_mps > 0 and core.model.r_velocity[s] > 0]
    age = {s: round(specs[s].latency_s / dt) for s in sources}
    force_rng = PerDrawNoise([[*map(int, sd), 99] for sd in seeds], seed)
    plant = NonlinearPlant(plist, dt)
    hover = np.array([p.m * p.g for p in plist])
    if z0_m > 0:
        plant.reset(z=z0_m, thrust_n=hover)
    else:
        plant.reset(z=0.0, thrust_n=np.zeros(n))
    steps = round(duration_s / dt)
    k_rec = (steps + record_every - 1) // record_every
    keys = ("z", "v", "thrust_n", "u", "z_hat", "wind_mps", "r", "phase", "d_hat", "w")
    out = {key: np.empty((k_rec, n)) for key in keys}  # rows per record (contiguous writes), (n, k) at the end
    t_rec = np.empty(k_rec)
    sp_rec = np.empty(k_rec)
    force_to_v = dt / np.array([p.m for p in plist])
    switches = _checked_switches(reference_switches, sources)
    changes = sorted(plant_changes, key=lambda c: c[0])
    count_steps = {round(t_s / dt): t_s for t_s in counts_at_s}
    counts_at: dict[str, np.ndarray] = {}
    ctl, filt = core.flight, core.filter
    for k in range(steps):
        t = k * dt
        while switches and t >= switches[0][0]:
            core.request(switches.pop(0)[1])
        while changes and t >= changes[0][0]:
            state = plant.state.copy()
            plant = NonlinearPlant(list(changes.pop(0)[1]), dt)
            plant.state = state
            force_to_v = dt / np.array([p.m for p in plant.params])
        _deliver_samples(core, sens, t, plant.state, sample_hook, age, with_velocity)
        sp = setpoint(t)
        u = core.step(t, sp)
        w = 0.0 if wind is None else wind(t)
        state = plant.step(u, w)
        if process_noise_n > 0:
            state[:, 1] += force_rng.normal(0.0, process_noise_n, n) * force_to_v
        if k + 1 in count_steps:
            counts_at |= {f"count_{key}@{count_steps[k + 1]:g}": v.astype(float) for key, v in core.counts().items()}
        if k % record_every == 0:
            j = k // record_every
            t_rec[j] = t + dt
            sp_rec[j] = sp
            row = (state[:, 0], state[:, 1], state[:, 2], u, filt.z, w, ctl.reference_m, ctl.phase,
                   filt.disturbance_n, core.adaptation.w)
            for key, value in zip(keys, row, strict=True):
                out[key][j] = value
    for key in keys:
        out[key] = np.ascontiguousarray(out[key].T)
    extra = {"r_traj": out["r"], "phase": out["phase"], "d_hat": out["d_hat"], "w": out["w"],
             "frame_std_m": core.frame_std.copy()}
    extra.update({f"count_{key}": v.astype(float) for key, v in core.counts().items()})
    extra.update(counts_at)
    return SimResult(
        t=t_rec,
        r=sp_rec,
        **{k: out[k] for k in ("z", "v", "thrust_n", "u", "z_hat", "wind_mps")},
        extra=extra,
    )


def default_fusion_noise(sensors: dict[str, SensorSpec] | None = None) -> FusionNoise:
    """The fused filter's noise model matched to the sensor specs (noise, rate) with the default bias walks."""
    specs = {**DEFAULT_SENSORS, **(sensors or {})}
    return FusionNoise(
        sources={
            s: SourceNoise(specs[s].noise_std_m, specs[s].rate_hz, DEFAULT_BIAS_RW[s], specs[s].velocity_noise_std_mps)
            for s in DEFAULT_BIAS_RW
        }
    )
