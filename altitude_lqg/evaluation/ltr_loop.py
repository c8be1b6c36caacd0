"""Evaluation of the digital closed loop: Monte Carlo over Table 1, nominal steps, gusts, turbulence.

Every scenario flies the same code as the nodes: :func:`~altitude_lqg.sim.closed_loop.simulate` with the
nonlinear plant (1 kHz ZOH, thrust command clipped, ground contact), the simulated altitude sensor of
the chosen source (noise, rate, latency, drift) and either the LQG/LTR
:class:`~altitude_lqg.estimation.digital_controller.DigitalController` (trim, integrator, anti-windup) or the PX4-style
baseline (:mod:`altitude_lqg.evaluation.baseline`). Both controllers fly the same plants with the same noise:
each vehicle of a batch has its own noise stream (``noise_seeds``), so draw i sees the same sensor
and process noise under both controllers and when re-flown alone.

Monte Carlo (``monte_carlo``): the 16 corners of the Table 1 box plus N plants drawn uniformly in it
(``PlantBox.sample`` with ``np.random.default_rng(seed)``); draw i's noise seed is [seed, i]. Flight
(:class:`StepScenario`, defaults): start on the ground (z = 0, thrust 0) with the controller at the
paper's trim guess (the nominal u_trim, estimate z = 0); reference r = 1 m from t = 0 (take-off and
self-trim), a 1 m step to r = 2 m at t = 10 s, end at t = 20 s; white process force noise of
``PROCESS_NOISE_N`` (std per 1 kHz tick) plus the sensor noise. Recorded at 100 Hz. Metrics per draw
(e = z - r, z the true altitude):

* stable: all states finite and, over the last 4 s, peak-to-peak z < 0.3 m and max |e| < 1 m
  (converged to a hover near the setpoint, no divergence, limit cycle or crash);
* overshoot: (max z over t >= step time - r_after) / step size (a fraction; negative = the vehicle
  never reaches the new setpoint);
* trim time [s]: first recorded time t* such that |e| <= 0.1 m at every sample in [t*, step time)
  (self-trimming take-off to steady hover); NaN if |e| > 0.1 m at the end of the hover phase;
* hover RMS [m] and hover peak [m]: RMS and max of |e| over the hover window [6 s, 10 s) (after the
  paper's 6 s);
* steady error [m]: mean of e over the last 2 s (after the step);
* saturation time [s]: total time the controller clipped its command (u_cmd outside its limits,
  counted every tick: [0, 1] for the LQG controller, [0.12, 1] for the baseline).

Aggregates (:func:`aggregate`): stable fraction over all draws; overshoot max and 95th percentile,
trim time max, hover RMS mean and 95th percentile, steady error max |.|, saturation time mean and max
over the stable draws (numpy's linear-interpolation percentile). ``trim_time_max_s`` is None when a
stable draw did not trim within the hover phase (``trimmed_fraction`` < 1); then
``trim_time_max_trimmed_s`` is the max over those that did.

Nominal steps (Fig. 9 and Fig. 12): nominal plant starting in hover at 1 m, a 1 m and a 5 m step at
2 s, process and sensor noise; overshoot, 10-90 % rise time, settling time (last time outside 5 % of
the step), saturation time, hover RMS over the last 3 s.

Gusts: nominal plant and the 16 corners starting in hover at 10 m (clear of the ground) with the
nominal trim guess, 1-cosine vertical gusts (:class:`~altitude_lqg.plant.wind.Gust`) of several amplitudes
and lengths starting at 12 s (after every corner has self-trimmed); deviation d = z - z_pre, z_pre the
mean altitude over the 2 s before the gust (so an unremoved trim offset is not charged to the gust):
peak |d| and RMS of d from the gust start to 6 s after the longest gust, saturation time from the
gust start. Dryden turbulence (:class:`~altitude_lqg.plant.wind.WindModel`, L = 10 m, V = 5 m/s) of
several intensities on the nominal plant hovering at 10 m, several independent realisations each:
peak and RMS of z - r and saturation time over 30 s after a 4 s run-in.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from altitude_lqg.estimation.digital_controller import DigitalController
from altitude_lqg.evaluation.baseline import PX4AltitudeController
from altitude_lqg.plant.model import PlantBox, PlantParams
from altitude_lqg.plant.sensors import SensorSpec
from altitude_lqg.plant.wind import Gust, WindConfig, WindModel
from altitude_lqg.sim.closed_loop import SimResult, simulate
from altitude_lqg.synthesis.design import DigitalGains

CONTROLLERS = ("lqg_ltr", "baseline")
PROCESS_NOISE_N = 1.0  # std of the white force disturbance per 1 kHz tick [N]
DEFAULT_GUSTS: tuple[tuple[float, float], ...] = tuple(
    (a, d) for a in (1.0, 2.0, 4.0) for d in (0.5, 2.0, 5.0)
)  # (amplitude m/s, duration s)
DEFAULT_TURBULENCE_SIGMAS = (0.5, 1.0, 2.0)  # [m/s]


@dataclass(frozen=True)
class StepScenario:
    """Take-off from the ground to hover_m, then a step of step_m at step_time_s (Monte Carlo flight)."""

    hover_m: float = 1.0
    step_m: float = 1.0
    step_time_s: float = 10.0
    duration_s: float = 20.0
    trim_band_m: float = 0.1
    hover_window_s: tuple[float, float] = (6.0, 10.0)
    stable_window_s: float = 4.0
    stable_ptp_m: float = 0.3
    stable_error_m: float = 1.0
    steady_window_s: float = 2.0
    record_every: int = 10
    process_noise_n: float = PROCESS_NOISE_N

    def reference(self) -> Callable[[float], float]:
        before, after, ts = self.hover_m, self.hover_m + self.step_m, self.step_time_s
        return lambda t: after if t >= ts else before


@dataclass
class StepMetrics:
    """Per-draw metrics (arrays of shape (n,)); definitions in the module docstring."""

    stable: np.ndarray
    overshoot: np.ndarray
    trim_time_s: np.ndarray
    hover_rms_m: np.ndarray
    hover_peak_m: np.ndarray
    steady_error_m: np.ndarray
    saturation_s: np.ndarray


def make_controller(
    kind: str, gains: DigitalGains, n: int, z0_m: float = 0.0
) -> DigitalController | PX4AltitudeController:
    """A fresh batch controller of ``kind`` (``lqg_ltr`` or ``baseline``) with the paper's trim guess."""
    if kind == "lqg_ltr":
        ctl = DigitalController(gains, batch=n)
        ctl.reset(z=z0_m, thrust_n=gains.hover_thrust_n if z0_m > 0 else None)
        return ctl
    if kind == "baseline":
        base = PX4AltitudeController(gains.u_trim, gains.dt, n, g=gains.plant.g)
        base.reset(z=z0_m)
        return base
    raise ValueError(f"unknown controller kind {kind!r} (one of {', '.join(CONTROLLERS)})")


def draw_seeds(seed: int, n: int, offset: int = 0) -> list[list[int]]:
    """Noise seed of draw i: the entropy list [seed, offset + i] (independent streams, reproducible)."""
    return [[int(seed), offset + i] for i in range(n)]


def monte_carlo_plants(box: PlantBox, draws: int, seed: int) -> list[PlantParams]:
    """The 16 corners of the box followed by ``draws`` uniform random plants (rng seeded with seed)."""
    return box.corners() + box.sample(np.random.default_rng(seed), draws)


def fly_steps(
    plants: Sequence[PlantParams],
    gains: DigitalGains,
    kind: str,
    sensor: SensorSpec,
    seed: int,
    scenario: StepScenario | None = None,
    seed_offset: int = 0,
) -> SimResult:
    """Fly the Monte Carlo step scenario for a batch of plants with controller ``kind``.

    Plant j of the batch gets the noise of draw ``seed_offset + j`` (see :func:`draw_seeds`), so
    a draw re-flown alone (``[plants[i]]``, ``seed_offset=i``) sees exactly its Monte Carlo noise.
    """
    sc = scenario or StepScenario()
    n = len(plants)
    return simulate(
        list(plants),
        gains,
        sc.duration_s,
        sc.reference(),
        sensor=sensor,
        seed=seed,
        z0_m=0.0,
        controller=make_controller(kind, gains, n),
        record_every=sc.record_every,
        process_noise_n=sc.process_noise_n,
        noise_seeds=draw_seeds(seed, n, offset=seed_offset),
    )


def step_metrics(res: SimResult, scenario: StepScenario | None = None) -> StepMetrics:
    """Per-draw metrics of a Monte Carlo flight (definitions in the module docstring)."""
    sc = scenario or StepScenario()
    t, z, r = res.t, res.z, res.r[None, :]
    e = z - r
    finite = np.all(np.isfinite(z), axis=1) & np.all(np.isfinite(res.u), axis=1)
    last = t >= t[-1] - sc.stable_window_s + 1e-9
    ez = np.where(np.isfinite(e), e, np.inf)
    stable = (
        finite
        & (np.ptp(np.where(np.isfinite(z), z, np.inf)[:, last], axis=1) < sc.stable_ptp_m)
        & (np.max(np.abs(ez[:, last]), axis=1) < sc.stable_error_m)
    )
    after = t >= sc.step_time_s
    r_after = sc.hover_m + sc.step_m
    overshoot = (np.max(z[:, after], axis=1) - r_after) / sc.step_m
    hover_phase = t < sc.step_time_s
    outside = np.abs(ez[:, hover_phase]) > sc.trim_band_m
    th = t[hover_phase]
    trim = np.full(z.shape[0], np.nan)
    for i in range(z.shape[0]):
        idx = np.flatnonzero(outside[i])
        if idx.size == 0:
            trim[i] = th[0]
        elif idx[-1] + 1 < th.size:
            trim[i] = th[idx[-1] + 1]
    h0, h1 = sc.hover_window_s
    win = (t >= h0) & (t < h1)
    n = z.shape[0]
    hover_rms = np.sqrt(np.mean(e[:, win] ** 2, axis=1)) if win.any() else np.full(n, np.nan)
    hover_peak = np.max(np.abs(e[:, win]), axis=1) if win.any() else np.full(n, np.nan)
    steady_sel = t >= t[-1] - sc.steady_window_s + 1e-9
    steady = np.mean(e[:, steady_sel], axis=1)
    sat = res.saturated_s if res.saturated_s is not None else np.full(z.shape[0], np.nan)
    return StepMetrics(
        stable=stable,
        overshoot=overshoot,
        trim_time_s=trim,
        hover_rms_m=hover_rms,
        hover_peak_m=hover_peak,
        steady_error_m=steady,
        saturation_s=np.asarray(sat, dtype=float),
    )


def _f(x: float) -> float | None:
    """JSON-safe float: NaN/inf -> None."""
    x = float(x)
    return x if math.isfinite(x) else None


def aggregate(m: StepMetrics, corners: int = 16) -> dict[str, float | int | None]:
    """Aggregate statistics of per-draw metrics (keys as in the evaluate JSON; see module docstring)."""
    n = int(m.stable.size)
    s = m.stable
    ns = int(s.sum())

    def stat(values: np.ndarray, fn: Callable[[np.ndarray], float]) -> float | None:
        v = values[s]
        v = v[np.isfinite(v)]
        return _f(fn(v)) if v.size else None

    trimmed = s & np.isfinite(m.trim_time_s)
    out: dict[str, float | int | None] = {
        "draws": n,
        "corners": min(corners, n),
        "random_draws": max(n - corners, 0),
        "stable_fraction": ns / n if n else None,
        "stable_count": ns,
        "overshoot_max": stat(m.overshoot, np.max),
        "overshoot_p95": stat(m.overshoot, lambda v: np.percentile(v, 95)),
        "overshoot_mean": stat(m.overshoot, np.mean),
        "trimmed_fraction": int(trimmed.sum()) / ns if ns else None,
        "trim_time_max_s": (stat(m.trim_time_s, np.max) if ns and trimmed.sum() == ns else None),
        "trim_time_max_trimmed_s": stat(m.trim_time_s, np.max),
        "trim_time_p95_s": stat(m.trim_time_s, lambda v: np.percentile(v, 95)),
        "hover_rms_m": stat(m.hover_rms_m, np.mean),
        "hover_rms_p95_m": stat(m.hover_rms_m, lambda v: np.percentile(v, 95)),
        "hover_rms_max_m": stat(m.hover_rms_m, np.max),
        "hover_peak_p95_m": stat(m.hover_peak_m, lambda v: np.percentile(v, 95)),
        "hover_peak_max_m": stat(m.hover_peak_m, np.max),
        "steady_error_max_m": stat(np.abs(m.steady_error_m), np.max),
        "saturation_time_mean_s": stat(m.saturation_s, np.mean),
        "saturation_time_max_s": stat(m.saturation_s, np.max),
    }
    return out


@dataclass
class MonteCarloResult:
    """One controller's Monte Carlo: the plants, per-draw metrics, aggregates and a few trajectories."""

    kind: str
    plants: list[PlantParams]
    metrics: StepMetrics
    summary: dict
    t: np.ndarray
    z: np.ndarray  # (n_keep, k) trajectories kept for the figure
    r: np.ndarray


def monte_carlo(
    box: PlantBox,
    gains: DigitalGains,
    kind: str,
    sensor: SensorSpec,
    draws: int,
    seed: int,
    scenario: StepScenario | None = None,
    keep_trajectories: int = 200,
    batch_size: int = 1024,
) -> MonteCarloResult:
    """Monte Carlo step flights of corners + ``draws`` random plants; batches keep memory bounded."""
    sc = scenario or StepScenario()
    plants = monte_carlo_plants(box, draws, seed)
    parts: list[StepMetrics] = []
    keep_z: list[np.ndarray] = []
    t = r = np.empty(0)
    n_kept = 0
    for start in range(0, len(plants), batch_size):
        chunk = plants[start : start + batch_size]
        res = fly_steps(chunk, gains, kind, sensor, seed, sc, seed_offset=start)
        parts.append(step_metrics(res, sc))
        take = max(0, min(keep_trajectories - n_kept, len(chunk)))
        if take:
            keep_z.append(res.z[:take].copy())
            n_kept += take
        t, r = res.t, res.r
    metrics = StepMetrics(
        **{f: np.concatenate([getattr(p, f) for p in parts]) for f in StepMetrics.__dataclass_fields__}
    )
    return MonteCarloResult(
        kind=kind,
        plants=plants,
        metrics=metrics,
        summary=aggregate(metrics, corners=16),
        t=t,
        z=np.vstack(keep_z) if keep_z else np.empty((0, t.size)),
        r=r,
    )


# --- nominal steps (Fig. 9, Fig. 12) ------------------------------------------------------------


@dataclass(frozen=True)
class NominalStep:
    name: str
    hover_m: float = 1.0
    step_m: float = 1.0
    step_time_s: float = 2.0
    duration_s: float = 10.0


NOMINAL_STEPS = (
    NominalStep("step_1m", step_m=1.0, duration_s=10.0),
    NominalStep("step_5m", step_m=5.0, duration_s=15.0),
)


@dataclass
class Trace:
    """One recorded flight for the figures: t (k,), r (k,), z (k,), u (k,)."""

    t: np.ndarray
    r: np.ndarray
    z: np.ndarray
    u: np.ndarray
    wind_mps: np.ndarray = field(default_factory=lambda: np.empty(0))


def step_response_metrics(t: np.ndarray, z: np.ndarray, u_sat_s: float, st: NominalStep) -> dict:
    """Overshoot, 10-90 % rise time, settling time (5 % band), saturation time, final hover RMS."""
    after = t >= st.step_time_s
    z0, z1 = st.hover_m, st.hover_m + st.step_m
    frac = (z - z0) / st.step_m
    ta, fa = t[after], frac[after]
    i10 = np.flatnonzero(fa >= 0.1)
    i90 = np.flatnonzero(fa >= 0.9)
    rise = float(ta[i90[0]] - ta[i10[0]]) if i10.size and i90.size else math.nan
    out_band = np.flatnonzero(np.abs(fa - 1.0) > 0.05)
    if out_band.size == 0:
        settle = 0.0
    elif out_band[-1] + 1 < ta.size:
        settle = float(ta[out_band[-1] + 1] - st.step_time_s)
    else:
        settle = math.nan
    tail = t >= t[-1] - 3.0
    return {
        "overshoot": _f((np.max(z[after]) - z1) / st.step_m),
        "rise_time_s": _f(rise),
        "settling_time_s": _f(settle),
        "saturation_time_s": _f(u_sat_s),
        "hover_rms_m": _f(np.sqrt(np.mean((z[tail] - z1) ** 2))),
    }


def nominal_steps(
    plant: PlantParams, gains: DigitalGains, sensor: SensorSpec, seed: int
) -> tuple[dict, dict[str, dict[str, Trace]]]:
    """Fig. 9 / Fig. 12 steps on the nominal plant for both controllers, same noise."""
    table: dict[str, dict] = {}
    traces: dict[str, dict[str, Trace]] = {}
    for st in NOMINAL_STEPS:
        table[st.name] = {"step_m": st.step_m}
        traces[st.name] = {}
        ref = lambda t, st=st: st.hover_m + st.step_m if t >= st.step_time_s else st.hover_m  # noqa: E731
        for kind in CONTROLLERS:
            res = simulate(
                plant,
                gains,
                st.duration_s,
                ref,
                sensor=sensor,
                seed=seed,
                z0_m=st.hover_m,
                controller=make_controller(kind, gains, 1, z0_m=st.hover_m),
                record_every=1,
                process_noise_n=PROCESS_NOISE_N,
                noise_seeds=draw_seeds(seed, 1, offset=10_000),
            )
            table[st.name][kind] = step_response_metrics(res.t, res.z[0], float(res.saturated_s[0]), st)
            traces[st.name][kind] = Trace(t=res.t, r=res.r, z=res.z[0], u=res.u[0])
    return table, traces


# --- gusts and turbulence -------------------------------------------------------------------------


class GustBatch:
    """Per-vehicle 1-cosine gusts: vehicle i gets gust i (arrays (n,)); ``step(t)`` like WindModel."""

    def __init__(self, gusts: Sequence[Gust]) -> None:
        self.start = np.array([g.start_s for g in gusts])
        self.duration = np.array([g.duration_s for g in gusts])
        self.amplitude = np.array([g.amplitude_mps for g in gusts])

    def step(self, t: float) -> np.ndarray:
        phase = (t - self.start) / self.duration
        inside = (phase >= 0.0) & (phase <= 1.0)
        return np.where(inside, 0.5 * self.amplitude * (1.0 - np.cos(2.0 * math.pi * phase)), 0.0)


GUST_HOVER_M = 10.0
GUST_START_S = 12.0  # after the self-trim of every corner (the controllers start from the nominal trim)
PRE_WINDOW_S = 2.0
TURBULENCE_RUN_IN_S = 4.0  # calm-free start: the turbulence acts from t = 0, statistics from here on


def _deviation_stats(res: SimResult, t_from: float, from_pre_hover: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Peak and RMS of the altitude deviation over t >= t_from, per vehicle.

    ``from_pre_hover``: deviation z - z_pre, z_pre the mean altitude over the PRE_WINDOW_S before
    t_from, so a steady hover offset (a trim error the controller has not removed) is not counted
    as the disturbance's effect; else z - r.
    """
    if from_pre_hover:
        pre = (res.t >= t_from - PRE_WINDOW_S) & (res.t < t_from)
        e = res.z - np.mean(res.z[:, pre], axis=1, keepdims=True)
    else:
        e = res.z - res.r[None, :]
    sel = res.t >= t_from
    return np.max(np.abs(e[:, sel]), axis=1), np.sqrt(np.mean(e[:, sel] ** 2, axis=1))


def gust_rejection(
    box: PlantBox,
    gains: DigitalGains,
    sensor: SensorSpec,
    seed: int,
    cases: Sequence[tuple[float, float]] = DEFAULT_GUSTS,
    settle_s: float = 6.0,
    start_s: float = GUST_START_S,
) -> tuple[list[dict], dict[str, Trace]]:
    """1-cosine gusts on the nominal plant and the 16 corners; one batch per controller, same noise.

    Returns one row per (amplitude, duration) with, per controller, the nominal plant's peak and
    RMS deviation and saturation time and the worst over the corners; plus nominal traces of the
    gust with the largest air displacement (A d / 2) for the figure.
    """
    plants = [box.nominal, *box.corners()]
    per = len(plants)
    all_plants = plants * len(cases)
    gusts = [Gust(start_s, d, a) for (a, d) in cases for _ in plants]
    duration = start_s + max(d for _, d in cases) + settle_s
    rows = [{"amplitude_mps": a, "duration_s": d} for a, d in cases]
    traces: dict[str, Trace] = {}
    strongest = int(np.argmax([abs(a) * d for a, d in cases]))  # the largest air displacement A d / 2
    for kind in CONTROLLERS:
        wind = GustBatch(gusts)
        res = simulate(
            all_plants,
            gains,
            duration,
            lambda t: GUST_HOVER_M,
            sensor=sensor,
            seed=seed,
            z0_m=GUST_HOVER_M,
            wind=wind.step,
            controller=make_controller(kind, gains, len(all_plants), z0_m=GUST_HOVER_M),
            record_every=5,
            process_noise_n=PROCESS_NOISE_N,
            noise_seeds=draw_seeds(seed, len(all_plants), offset=20_000),
            saturation_from_s=start_s,
        )
        peak, rms = _deviation_stats(res, start_s)
        sat = res.saturated_s
        for c, row in enumerate(rows):
            sl = slice(c * per, (c + 1) * per)
            row[kind] = {
                "peak_m": _f(peak[sl][0]),
                "rms_m": _f(rms[sl][0]),
                "saturation_s": _f(sat[sl][0]),
                "corners_peak_max_m": _f(np.max(peak[sl][1:])),
                "corners_saturation_max_s": _f(np.max(sat[sl][1:])),
            }
        i = strongest * per
        traces[kind] = Trace(t=res.t, r=res.r, z=res.z[i], u=res.u[i], wind_mps=res.wind_mps[i])
    return rows, traces


def turbulence_rejection(
    plant: PlantParams,
    gains: DigitalGains,
    sensor: SensorSpec,
    seed: int,
    sigmas: Sequence[float] = DEFAULT_TURBULENCE_SIGMAS,
    realisations: int = 20,
    duration_s: float = 34.0,
    length_m: float = 10.0,
    airspeed_mps: float = 5.0,
) -> list[dict]:
    """Dryden vertical turbulence on the nominal plant: mean/max over realisations of peak and RMS |e|.

    One batch of len(sigmas) x realisations vehicles per controller; a unit-sigma Dryden process
    scaled by each vehicle's sigma (the filter is linear, so this is the Dryden process of that
    sigma), identical realisations for both controllers.
    """
    n = len(sigmas) * realisations
    scale = np.repeat(np.asarray(sigmas, dtype=float), realisations)
    rows = [{"sigma_mps": float(s), "length_m": length_m, "airspeed_mps": airspeed_mps} for s in sigmas]
    for kind in CONTROLLERS:
        wm = WindModel(
            WindConfig(turbulence_sigma_mps=1.0, turbulence_length_m=length_m, airspeed_mps=airspeed_mps),
            gains.dt,
            n=n,
            seed=seed,
        )
        res = simulate(
            [plant] * n,
            gains,
            duration_s,
            lambda t: GUST_HOVER_M,
            sensor=sensor,
            seed=seed,
            z0_m=GUST_HOVER_M,
            wind=lambda t, wm=wm: scale * wm.step(t),
            controller=make_controller(kind, gains, n, z0_m=GUST_HOVER_M),
            record_every=5,
            process_noise_n=PROCESS_NOISE_N,
            noise_seeds=draw_seeds(seed, n, offset=30_000),
            saturation_from_s=TURBULENCE_RUN_IN_S,
        )
        peak, rms = _deviation_stats(res, TURBULENCE_RUN_IN_S, from_pre_hover=False)
        sat = res.saturated_s
        for c, row in enumerate(rows):
            sl = slice(c * realisations, (c + 1) * realisations)
            row[kind] = {
                "peak_max_m": _f(np.max(peak[sl])),
                "peak_mean_m": _f(np.mean(peak[sl])),
                "rms_mean_m": _f(np.mean(rms[sl])),
                # the spread over the realisations: a run with fewer realisations is compared within it
                "peak_std_m": _f(np.std(peak[sl], ddof=1)) if realisations > 1 else None,
                "rms_std_m": _f(np.std(rms[sl], ddof=1)) if realisations > 1 else None,
                "saturation_mean_s": _f(np.mean(sat[sl])),
            }
    return rows


# --- everything -------------------------------------------------------------------------------------


@dataclass
class EvaluationReport:
    """All results; ``to_json()`` is the object ``evaluate --json`` prints."""

    config: dict
    mc: dict[str, MonteCarloResult]
    steps: dict
    step_traces: dict
    gusts: list[dict]
    gust_traces: dict
    turbulence: list[dict]

    def to_json(self) -> dict:
        return {
            "monte_carlo": self.mc["lqg_ltr"].summary,
            "baseline": self.mc["baseline"].summary,
            "steps": self.steps,
            "gusts": self.gusts,
            "turbulence": self.turbulence,
            "config": self.config,
        }


def evaluate(
    box: PlantBox,
    gains: DigitalGains,
    sensor: SensorSpec,
    draws: int = 1000,
    seed: int = 0,
    scenario: StepScenario | None = None,
    gust_cases: Sequence[tuple[float, float]] = DEFAULT_GUSTS,
    turbulence_sigmas: Sequence[float] = DEFAULT_TURBULENCE_SIGMAS,
    turbulence_realisations: int = 20,
) -> EvaluationReport:
    """Run every scenario for both controllers (see the module docstring)."""
    sc = scenario or StepScenario()
    mc = {kind: monte_carlo(box, gains, kind, sensor, draws, seed, sc) for kind in CONTROLLERS}
    steps, step_traces = nominal_steps(box.nominal, gains, sensor, seed)
    gusts, gust_traces = gust_rejection(box, gains, sensor, seed, gust_cases) if gust_cases else ([], {})
    turb = (
        turbulence_rejection(box.nominal, gains, sensor, seed, turbulence_sigmas, turbulence_realisations)
        if turbulence_sigmas
        else []
    )
    config = {
        "sensor": asdict(sensor),
        "seed": seed,
        "random_draws": draws,
        "rate_hz": gains.rate_hz,
        "process_noise_n": sc.process_noise_n,
        "scenario": asdict(sc),
        "gains_plant": gains.plant.as_dict(),
        "box": {"nominal": box.nominal.as_dict(), "min": box.low.as_dict(), "max": box.high.as_dict()},
    }
    return EvaluationReport(
        config=config,
        mc=mc,
        steps=steps,
        step_traces=step_traces,
        gusts=gusts,
        gust_traces=gust_traces,
        turbulence=turb,
    )


# --- Markdown ---------------------------------------------------------------------------------------


def _num(x: float | int | None, unit: str = "", scale: float = 1.0, digits: int = 3) -> str:
    if x is None:
        return "n/a"
    return f"{x * scale:.{digits}g}{unit}"


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.1f} %"


def to_markdown(report: EvaluationReport, figures: Sequence[str] = ()) -> str:
    """The evaluation as a Markdown report: Monte Carlo, steps, gusts, turbulence; paper vs LQG/LTR vs baseline."""
    lq, bl = report.mc["lqg_ltr"].summary, report.mc["baseline"].summary
    cfg = report.config
    sens = cfg["sensor"]
    lines = [
        "# Evaluation: LQG/LTR vs PX4-style baseline",
        "",
        f"Sensor: {sens['name']} ({sens['rate_hz']:g} Hz, noise {sens['noise_std_m']:g} m, latency "
        f"{sens['latency_s']:g} s); process force noise {cfg['process_noise_n']:g} N per tick; "
        f"{cfg['rate_hz']:g} Hz digital loop; seed {cfg['seed']}. Metric definitions:"
        " `altitude_lqg/evaluation/ltr_loop.py`.",
        "",
        f"## Monte Carlo over Table 1 ({lq['corners']} corners + {lq['random_draws']} random draws)",
        "",
        "Take-off from the ground to 1 m with the paper's trim guess, 1 m step at 10 s, 20 s.",
        "",
        "| metric | paper | LQG/LTR | baseline |",
        "|---|---|---|---|",
        f"| stable fraction | all | {_pct(lq['stable_fraction'])} | {_pct(bl['stable_fraction'])} |",
        f"| overshoot max | <= 20 % | {_pct(lq['overshoot_max'])} | {_pct(bl['overshoot_max'])} |",
        f"| overshoot p95 | | {_pct(lq['overshoot_p95'])} | {_pct(bl['overshoot_p95'])} |",
        f"| trimmed (within 0.1 m before the step) | all | {_pct(lq['trimmed_fraction'])} "
        f"| {_pct(bl['trimmed_fraction'])} |",
        f"| trim time max [s] | <= 6 | {_num(lq['trim_time_max_s'])} | {_num(bl['trim_time_max_s'])} |",
        f"| trim time max of trimmed draws [s] | | {_num(lq['trim_time_max_trimmed_s'])} "
        f"| {_num(bl['trim_time_max_trimmed_s'])} |",
        f"| trim time p95 [s] | | {_num(lq['trim_time_p95_s'])} | {_num(bl['trim_time_p95_s'])} |",
        f"| hover error RMS mean [m] (6-10 s) | about 0.2 (flight) | {_num(lq['hover_rms_m'])} "
        f"| {_num(bl['hover_rms_m'])} |",
        f"| hover error RMS p95 [m] | | {_num(lq['hover_rms_p95_m'])} | {_num(bl['hover_rms_p95_m'])} |",
        f"| hover peak error p95 / max [m] | +-0.2 (flight) | {_num(lq['hover_peak_p95_m'])} / "
        f"{_num(lq['hover_peak_max_m'])} | {_num(bl['hover_peak_p95_m'])} / {_num(bl['hover_peak_max_m'])} |",
        f"| steady error max [m] (last 2 s) | 0 | {_num(lq['steady_error_max_m'])} "
        f"| {_num(bl['steady_error_max_m'])} |",
        f"| saturation time mean / max [s] | | {_num(lq['saturation_time_mean_s'])} / "
        f"{_num(lq['saturation_time_max_s'])} | {_num(bl['saturation_time_mean_s'])} / "
        f"{_num(bl['saturation_time_max_s'])} |",
        "",
        "## Nominal steps (Fig. 9: 1 m, Fig. 12: 5 m), from hover at 1 m, process + sensor noise",
        "",
        "| step | controller | overshoot | rise 10-90 % [s] | settling 5 % [s] | saturation [s] | hover RMS [m] |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in report.steps.values():
        for kind in CONTROLLERS:
            m = row[kind]
            lines.append(
                f"| {row['step_m']:g} m | {kind} | {_pct(m['overshoot'])} | {_num(m['rise_time_s'])} "
                f"| {_num(m['settling_time_s'])} | {_num(m['saturation_time_s'])} | {_num(m['hover_rms_m'])} |"
            )
    lines.append("")
    lines.append("Paper: about 5 % overshoot for the nominal 1 m step; the 5 m flight step matched simulation.")
    if report.gusts:
        lines += [
            "",
            "## 1-cosine vertical gusts (hover at 10 m; deviation from the pre-gust hover)",
            "",
            "| amplitude [m/s] | length [s] | LQG peak / RMS [m] | baseline peak / RMS [m] "
            "| LQG corners peak max [m] | baseline corners peak max [m] | saturation LQG / baseline [s] |",
            "|---|---|---|---|---|---|---|",
        ]
        for g in report.gusts:
            a, b = g["lqg_ltr"], g["baseline"]
            lines.append(
                f"| {g['amplitude_mps']:g} | {g['duration_s']:g} | {_num(a['peak_m'])} / {_num(a['rms_m'])} "
                f"| {_num(b['peak_m'])} / {_num(b['rms_m'])} | {_num(a['corners_peak_max_m'])} "
                f"| {_num(b['corners_peak_max_m'])} | {_num(a['corners_saturation_max_s'])} / "
                f"{_num(b['corners_saturation_max_s'])} |"
            )
    if report.turbulence:
        lines += [
            "",
            "## Dryden vertical turbulence (nominal plant, hover at 10 m, 30 s per realisation)",
            "",
            "Peak: the largest |z - r| of one 30 s realisation; mean and max over the realisations.",
            "",
            "| sigma [m/s] | L [m] | V [m/s] | LQG RMS mean / peak mean / peak max [m] "
            "| baseline RMS mean / peak mean / peak max [m] | saturation mean LQG / baseline [s] |",
            "|---|---|---|---|---|---|",
        ]
        for row in report.turbulence:
            a, b = row["lqg_ltr"], row["baseline"]
            lines.append(
                f"| {row['sigma_mps']:g} | {row['length_m']:g} | {row['airspeed_mps']:g} "
                f"| {_num(a['rms_mean_m'])} / {_num(a['peak_mean_m'])} / {_num(a['peak_max_m'])} "
                f"| {_num(b['rms_mean_m'])} / {_num(b['peak_mean_m'])} / {_num(b['peak_max_m'])} "
                f"| {_num(a['saturation_mean_s'])} / {_num(b['saturation_mean_s'])} |"
            )
    if figures:
        lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figures]
    return "\n".join(lines) + "\n"
