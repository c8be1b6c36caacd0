"""Monte Carlo with the fused estimator and the flight controller (``evaluate --estimator fused``).

Flight (:class:`FusedScenario`): on the ground and idling, a setpoint of ``hover_m`` at ``takeoff_s``
(spool-up, then the take-off trajectory), a step of ``step_m`` at ``step_s``, a setpoint of 0 (landing)
at ``land_s``; no wind, the package's default sensor models, each draw its own noise streams. The
batch is vectorised (one filter covariance for all draws: :func:`~altitude_lqg.sim.closed_loop.simulate_fused`).

Metrics per draw (z the true altitude; "take-off end": when the take-off trajectory arrives, within
5 mm of the setpoint and at rest):

* stable: finite, and over the 4 s before the landing peak-to-peak z < 0.3 m and |z - setpoint| < 1 m;
* the step down (``step_down_s``, optional): its undershoot below the hover [fraction of the step] and its
  settling time; the largest climb and descent rates in flight before the landing (take-off and steps);
* hover window: 10 s from 5 s after the take-off end (cut at the step): RMS of z about the setpoint
  (the frame error included), RMS of z about its own mean, the frame error (mean z - setpoint);
* command quality in that window: std of the thrust command, largest sample-to-sample step, the
  fraction of its variance above 10 Hz;
* overshoot of the step [fraction of the step]; trim time: from the take-off end until z stays within
  ``trim_band_m`` of the setpoint (until the step); the step's settling time likewise from the end of its
  trajectory (until the landing); the take-off's duration (setpoint to take-off end: the
  trajectory waits for a vehicle that lags it) and its overshoot [fraction of the hover altitude];
* commands at a limit while airborne (flight phase): samples at or below the in-flight minimum or at
  the maximum;
* landing: time from the landing setpoint until the phase is ``landed``; the highest z after the
  first touchdown (a bounce).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from altitude_lqg.analysis.command_quality import command_quality_rows
from altitude_lqg.flight.controller import FLIGHT, LANDED, FlightLimits
from altitude_lqg.plant.model import PlantBox, PlantParams
from altitude_lqg.sim.closed_loop import SimResult, simulate_fused
from altitude_lqg.synthesis.design import DigitalGains


@dataclass(frozen=True)
class FusedScenario:
    takeoff_s: float = 1.0
    hover_m: float = 2.0
    # the 10 s hover window from 5 s after the take-off trajectory ends before the step: the slowest
    # take-off of the 1016 draws (barometer alone, GPS with the barometer) ends 13.3 s in
    step_s: float = 30.0
    step_m: float = 1.0
    step_down_s: float = math.inf  # back to hover_m (a step down as large as the step up)
    land_s: float = 42.0
    duration_s: float = 50.0
    hover_delay_s: float = 5.0
    hover_window_s: float = 10.0
    trim_band_m: float = 0.05
    record_every: int = 1

    def setpoint(self, t: float) -> float:
        if t < self.takeoff_s or t >= self.land_s:
            return 0.0
        return self.hover_m + (self.step_m if self.step_s <= t < self.step_down_s else 0.0)

    def describe(self) -> str:
        """The flight in words, for the tables that publish it."""
        parts = [f"take-off to {self.hover_m:g} m at {self.takeoff_s:g} s"]
        if math.isfinite(self.step_s):
            parts.append(f"up to {self.hover_m + self.step_m:g} m at {self.step_s:g} s")
        if math.isfinite(self.step_down_s):
            parts.append(f"down to {self.hover_m:g} m at {self.step_down_s:g} s")
        if math.isfinite(self.land_s):
            parts.append(f"landing at {self.land_s:g} s")
        parts.append(f"{self.duration_s:g} s in all")
        window = f"hover window {self.hover_window_s:g} s from {self.hover_delay_s:g} s after the take-off trajectory"
        return ", ".join(parts) + "; " + window

    @property
    def step_end_s(self) -> float:
        """When the step up's hold ends (the step down, or the landing)."""
        return min(self.step_down_s, self.land_s)


def fly(
    plants: Sequence[PlantParams],
    gains: DigitalGains,
    sources: Sequence[str],
    reference: str,
    seed: int,
    scenario: FusedScenario,
    seed_offset: int = 0,
    flight: FlightLimits | None = None,
) -> SimResult:
    seeds = [[int(seed), seed_offset + i] for i in range(len(plants))]
    return simulate_fused(
        list(plants),
        gains,
        scenario.duration_s,
        scenario.setpoint,
        sources=sources,
        reference=reference,
        seed=seed,
        noise_seeds=seeds,
        record_every=scenario.record_every,
        flight=flight,
    )


def first_time(mask: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Per row: the first t where mask holds, NaN if never."""
    idx = np.argmax(mask, axis=1)
    return np.where(mask.any(axis=1), t[idx], np.nan)


def arrival_time(
    t: np.ndarray, r_traj: np.ndarray, target: float, since_s: float, until_s: float = math.inf
) -> np.ndarray:
    """Per vehicle: when its trajectory arrives, the first t in [since_s, until_s) with the reference within
    5 mm of ``target``; NaN if never."""
    return first_time((t[None, :] >= since_s) & (np.abs(r_traj - target) < 0.005) & (t[None, :] < until_s), t)


def metrics(res: SimResult, sc: FusedScenario, flight: FlightLimits | None = None) -> dict[str, np.ndarray]:
    """Per-draw metrics (see the module docstring), arrays of shape (n,)."""
    lim = flight or FlightLimits()
    t, z, u = res.t, res.z, res.u
    extra = res.extra or {}
    phase, r_traj = extra["phase"], extra["r_traj"]
    n = z.shape[0]
    dt = float(t[1] - t[0])
    takeoff_end = arrival_time(t, r_traj, sc.hover_m, sc.takeoff_s, sc.step_s)
    out: dict[str, np.ndarray] = {"takeoff_end_s": takeoff_end}
    # the trajectory waits for a vehicle that lags (the leash): how long the take-off took, and its peak
    out["takeoff_s"] = takeoff_end - sc.takeoff_s
    before_step = t < sc.step_s
    out["takeoff_overshoot"] = (z[:, before_step].max(axis=1) - sc.hover_m) / sc.hover_m
    keys = ("hover_rms_m", "hover_own_rms_m", "frame_error_m", "u_std", "u_step_max", "u_hf_fraction", "trim_s")
    for key in keys:
        out[key] = np.full(n, np.nan)
    # vectorised over the draws (a Python loop over 1000 draws cost a fifth of the Monte Carlo): each
    # draw's hover window [t0, min(t0 + window, step)) as indices, gathered by window length
    took_off = np.isfinite(takeoff_end)
    t0 = np.where(took_off, takeoff_end + sc.hover_delay_s, np.inf)
    start = np.searchsorted(t, t0)
    length = np.searchsorted(t, np.minimum(t0 + sc.hover_window_s, sc.step_s)) - start
    valid = took_off & (length >= 10)
    for size in np.unique(length[valid]):
        rows = np.flatnonzero(valid & (length == size))
        idx = start[rows, None] + np.arange(size)
        zi, ui = z[rows[:, None], idx], u[rows[:, None], idx]
        out["hover_rms_m"][rows] = np.sqrt(np.mean((zi - sc.hover_m) ** 2, axis=1))
        out["hover_own_rms_m"][rows] = zi.std(axis=1)
        out["frame_error_m"][rows] = zi.mean(axis=1) - sc.hover_m
        for key, value in command_quality_rows(ui, dt).items():
            out[key][rows] = value
    # trim: from the take-off end until z stays within the band (until the step); never: NaN
    out["trim_s"] = np.where(valid, settle_time(z, t, takeoff_end, sc.step_s, sc.hover_m, sc.trim_band_m), np.nan)
    # the same for the step: from its trajectory's end until the step down or the landing
    target = sc.hover_m + sc.step_m
    step_end = arrival_time(t, r_traj, target, sc.step_s, sc.step_end_s)
    out["step_settle_s"] = settle_time(z, t, step_end, sc.step_end_s, target, sc.trim_band_m)
    after = (t >= sc.step_s) & (t < sc.step_end_s)
    out["overshoot"] = (z[:, after].max(axis=1) - target) / sc.step_m
    if sc.step_down_s < sc.land_s:  # the step down: its undershoot below hover_m and settling
        down_end = arrival_time(t, r_traj, sc.hover_m, sc.step_down_s, sc.land_s)
        out["step_down_settle_s"] = settle_time(z, t, down_end, sc.land_s, sc.hover_m, sc.trim_band_m)
        down = (t >= sc.step_down_s) & (t < sc.land_s)
        out["step_down_overshoot"] = (sc.hover_m - z[:, down].min(axis=1)) / sc.step_m
    # vertical speed in flight before the landing (the take-off's climb and the steps'): the trajectory's
    # limits are TrajectoryLimits' climb and descent rates
    flight_window = (t >= sc.takeoff_s) & (t < sc.land_s)
    out["climb_rate_mps"] = res.v[:, flight_window].max(axis=1)
    out["descent_rate_mps"] = -res.v[:, flight_window].min(axis=1)
    last = (t >= sc.land_s - 4.0) & (t < sc.land_s)
    finite = np.all(np.isfinite(z), axis=1) & np.all(np.isfinite(u), axis=1)
    held = sc.setpoint(sc.land_s - 1e-9)  # the setpoint held before the landing (after a step down: hover_m)
    out["stable"] = finite & (np.ptp(z[:, last], axis=1) < 0.3) & (np.abs(z[:, last] - held).max(axis=1) < 1.0)
    flying = phase == FLIGHT
    lo = lim.min_flight_thrust
    hi = lim.max_flight_thrust
    out["limit_samples"] = ((flying & (u <= lo + 1e-9)) | (flying & (u >= hi - 1e-9))).sum(axis=1).astype(float)
    landed_after = (phase == LANDED) & (t[None, :] >= sc.land_s)
    out["landing_s"] = first_time(landed_after, t) - sc.land_s
    touch = (z <= 0.0) & (t[None, :] >= sc.land_s)
    first_touch = first_time(touch, t)
    out["bounce_m"] = np.array(
        [z[i, t >= first_touch[i]].max() if math.isfinite(first_touch[i]) else np.nan for i in range(n)]
    )
    for key in COUNT_KEYS:  # the estimator's own counts over the flight (FusedCore.counts)
        out[key] = res.extra[f"count_{key}"].astype(float)
    return out


# the estimator's counts per draw (gated samples, faults, model and frame resets, fallbacks, adaptation rises),
# summarised by their maximum and total
COUNT_KEYS = ("gated", "faults", "model_resets", "frame_resets", "fallbacks", "adaptation_rises")


def settle_time(z: np.ndarray, t: np.ndarray, since: np.ndarray, until_s: float, target: float, band: float):
    """Per row: from ``since`` (NaN: never) until z stays within ``band`` of ``target`` (up to ``until_s``);
    0 if it never leaves, NaN if it has not settled by then."""
    end = int(np.searchsorted(t, until_s))
    col = np.arange(end)
    first = np.searchsorted(t, np.where(np.isfinite(since), since, np.inf))
    outside = (np.abs(z[:, :end] - target) > band) & (col[None, :] >= first[:, None])
    any_out = outside.any(axis=1)
    last = end - 1 - np.argmax(outside[:, ::-1], axis=1)
    after_last = np.minimum(last + 1, end - 1)
    settle = np.where(any_out, np.where(last + 1 < end, t[after_last] - since, np.nan), 0.0)
    return np.where(np.isfinite(since), settle, np.nan)


def _stat(values: np.ndarray, fn) -> float | None:
    v = values[np.isfinite(values)]
    return float(fn(v)) if v.size else None


# 99.9 % two-sided: a smaller run's median interval covers the larger run's median (report's CI check)
MEDIAN_INTERVAL_Z = 3.29


def median_interval(values: np.ndarray, z: float = MEDIAN_INTERVAL_Z) -> list[float] | None:
    """Distribution-free confidence interval of the median: the order statistics n/2 -+ z sqrt(n)/2 of the
    finite values (binomial(n, 1/2) ranks), clipped to the sample."""
    v = np.sort(values[np.isfinite(values)])
    n = v.size
    if not n:
        return None
    half = z * math.sqrt(n) / 2
    lo, hi = max(0, math.floor(n / 2 - half)), min(n - 1, math.ceil(n / 2 + half))
    return [float(v[lo]), float(v[hi])]


# per-draw metrics summarised by their maximum and median
SUMMARY_KEYS = (
    "hover_rms_m",
    "hover_own_rms_m",
    "u_std",
    "u_step_max",
    "u_hf_fraction",
    "overshoot",
    "takeoff_s",
    "takeoff_overshoot",
    "trim_s",
    "step_settle_s",
    "step_down_settle_s",
    "step_down_overshoot",
    "climb_rate_mps",
    "descent_rate_mps",
    "landing_s",
    "bounce_m",
    "limit_samples",
)


def summarise(m: dict[str, np.ndarray]) -> dict[str, float | int | None]:
    n = int(m["stable"].size)
    s: dict[str, float | int | None] = {"draws": n, "stable_fraction": float(m["stable"].mean()) if n else None}
    for key in (k for k in SUMMARY_KEYS if k in m):  # the step down's only when flown
        s[f"{key}_max"] = _stat(m[key], np.max)
        s[f"{key}_median"] = _stat(m[key], np.median)
        s[f"{key}_median_interval"] = median_interval(m[key])
    s["frame_error_abs_max_m"] = _stat(np.abs(m["frame_error_m"]), np.max)
    s["not_trimmed"] = int(np.sum(~np.isfinite(m["trim_s"])))
    s["step_not_settled"] = int(np.sum(~np.isfinite(m["step_settle_s"])))
    s["step_settle_over_1s"] = int(np.sum(m["step_settle_s"] > 1.0))  # issue 10's target: within 1 s
    if "step_down_settle_s" in m:
        s["step_down_not_settled"] = int(np.sum(~np.isfinite(m["step_down_settle_s"])))
        s["step_down_settle_over_1s"] = int(np.sum(m["step_down_settle_s"] > 1.0))
    s["not_landed"] = int(np.sum(~np.isfinite(m["landing_s"])))
    for key in (k for k in COUNT_KEYS if k in m):
        s[f"{key}_max"] = int(m[key].max()) if n else 0
        s[f"{key}_total"] = int(m[key].sum())
    return s


def _plants(box: PlantBox, draws: int, seed: int) -> list[PlantParams]:
    """The 16 corners, ``draws`` random plants, and the nominal as the last vehicle (its noise streams
    those of index 16 + draws): flown alone, its one vehicle cost as much as a batch of a thousand (the
    per-tick cost is Python's, not the batch's)."""
    return [*box.corners(), *box.sample(np.random.default_rng(seed), draws), box.nominal]


PerDraw = Callable[[SimResult, FusedScenario], dict[str, np.ndarray]]


def _monte_carlo(
    box: PlantBox,
    gains: DigitalGains,
    sources: Sequence[str],
    reference: str,
    draws: int,
    seed: int,
    sc: FusedScenario,
    batch_size: int,
    per_draw: PerDraw,
    summary: Callable[[dict[str, np.ndarray]], dict],
) -> dict:
    """Fly the corners, the draws and the nominal (last) in batches; ``per_draw`` metrics, ``summary`` of them
    over all and over the corners, and the nominal's."""
    plants = _plants(box, draws, seed)
    n = len(plants) - 1
    parts = []
    for start in range(0, len(plants), batch_size):
        res = fly(plants[start : start + batch_size], gains, sources, reference, seed, sc, seed_offset=start)
        parts.append(per_draw(res, sc))
    every = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    m = {k: v[:n] for k, v in every.items()}
    return {
        "sources": list(sources),
        "reference": reference,
        "scenario": asdict(sc),
        "summary": summary(m),
        "corners": summary({k: v[:16] for k, v in m.items()}),
        "nominal": {k: float(v[n]) for k, v in every.items()},
        "per_draw": m,
    }


def monte_carlo(
    box: PlantBox,
    gains: DigitalGains,
    sources: Sequence[str],
    reference: str,
    draws: int,
    seed: int,
    scenario: FusedScenario | None = None,
    batch_size: int = 1024,
) -> dict:
    """The 16 corners and ``draws`` random plants; returns the summary, the nominal's and per-draw metrics.

    A batch shares the filter's covariance (fusion.py), and the trim's uncertainty held while the ground
    may still hold a vehicle (``FlightController``) is held for the batch while any of its vehicles is
    still on the ground: a vehicle's take-off depends a little on its batch, so the corners flown with
    draws differ slightly from the corners alone (``draws=0``: what the report's corner table flies). The
    nominal plant is flown in the last batch."""
    sc = scenario or FusedScenario()
    return _monte_carlo(box, gains, sources, reference, draws, seed, sc, batch_size, metrics, summarise)


# issue 10's 5 m steps: up at 22 s, down at 34 s (5 m at 1.5 m/s up, 1 m/s down take 4-6 s with the
# acceleration), landing from the 2 m hover at 46 s
STEPS_5M = FusedScenario(step_s=22.0, step_m=5.0, step_down_s=34.0, land_s=46.0, duration_s=54.0)


def hover_scenario(window_s: float = 60.0) -> FusedScenario:
    """Take-off to 2 m, then only the hover: a window of ``window_s`` from 5 s after the take-off trajectory
    (GPS alone's slowest take-off of the 1016 draws ends at 18 s; 25 s leave room). Recorded every 10 ms."""
    return FusedScenario(
        step_s=math.inf, land_s=math.inf, duration_s=25.0 + window_s, hover_window_s=window_s, record_every=10
    )


# a hover wandering this far from its setpoint has lost the altitude (GPS alone's worst draw: 1.5 m)
LOST_ALTITUDE_M = 3.0


def hover_metrics(res: SimResult, sc: FusedScenario) -> dict[str, np.ndarray]:
    """Per draw, over the hover window of ``sc`` (the whole window, or NaN where the run ends first): RMS of
    z about its own mean, the frame error (mean z - setpoint), the largest |z - setpoint|, the drift (mean
    of the window's last 10 s minus its first 10 s), the frame zero's uncertainty the filter reported at
    lift-off, the take-off's duration, and stable (finite, the window complete, never ``LOST_ALTITUDE_M``
    from the setpoint)."""
    t, z = res.t, res.z
    extra = res.extra or {}
    n = z.shape[0]
    end = arrival_time(t, extra["r_traj"], sc.hover_m, sc.takeoff_s)
    dt = float(t[1] - t[0])
    size = round(sc.hover_window_s / dt)
    ten_s = max(1, round(min(10.0, sc.hover_window_s / 2) / dt))  # the drift's end pieces
    start = np.searchsorted(t, np.where(np.isfinite(end), end + sc.hover_delay_s, np.inf))
    rows = np.flatnonzero(start + size <= t.size)
    out = {k: np.full(n, np.nan) for k in ("own_rms_m", "frame_error_m", "error_abs_max_m", "drift_m")}
    zi = z[rows[:, None], start[rows, None] + np.arange(size)]
    out["own_rms_m"][rows] = zi.std(axis=1)
    out["frame_error_m"][rows] = zi.mean(axis=1) - sc.hover_m
    out["error_abs_max_m"][rows] = np.abs(zi - sc.hover_m).max(axis=1)
    out["drift_m"][rows] = zi[:, -ten_s:].mean(axis=1) - zi[:, :ten_s].mean(axis=1)
    finite = np.all(np.isfinite(z), axis=1)
    out["stable"] = finite & (out["error_abs_max_m"] < LOST_ALTITUDE_M)
    out["frame_std_m"] = np.asarray(extra["frame_std_m"], dtype=float)
    out["takeoff_s"] = end - sc.takeoff_s
    return out


def summarise_hover(m: dict[str, np.ndarray], error_bound_m: float = 1.0) -> dict[str, float | int | None]:
    """Issue 9's GPS-alone criteria: RMS about its own mean; |z - setpoint| <= ``error_bound_m`` plus the
    reported frame-zero uncertainty; the frame error within 2 sigma of that uncertainty; drift."""
    n = int(m["stable"].size)
    own = m["own_rms_m"]
    bound = error_bound_m + m["frame_std_m"]
    return {
        "draws": n,
        "stable_fraction": float(m["stable"].mean()) if n else None,
        "incomplete": int(np.sum(~np.isfinite(own))),
        "own_rms_m_max": _stat(own, np.max),
        "own_rms_m_p99": _stat(own, lambda v: np.percentile(v, 99)),
        "own_rms_m_median": _stat(own, np.median),
        "own_rms_m_median_interval": median_interval(own),
        "error_abs_max_m": _stat(m["error_abs_max_m"], np.max),
        "error_bound_m": error_bound_m,
        "within_error_bound_fraction": float(np.mean(m["error_abs_max_m"] <= bound)) if n else None,
        "frame_std_m_max": _stat(m["frame_std_m"], np.max),
        "frame_std_m_min": _stat(m["frame_std_m"], np.min),
        "frame_error_abs_max_m": _stat(np.abs(m["frame_error_m"]), np.max),
        "frame_within_2sigma_fraction": float(np.mean(np.abs(m["frame_error_m"]) <= 2 * m["frame_std_m"]))
        if n
        else None,
        "drift_abs_max_m": _stat(np.abs(m["drift_m"]), np.max),
        "takeoff_s_max": _stat(m["takeoff_s"], np.max),
    }


def hover_monte_carlo(
    box: PlantBox,
    gains: DigitalGains,
    sources: Sequence[str],
    reference: str,
    draws: int,
    seed: int,
    window_s: float = 60.0,
    batch_size: int = 512,
) -> dict:
    """A long hover (:func:`hover_scenario`) on the 16 corners and ``draws`` random plants (the nominal in
    the last batch): the summary of :func:`hover_metrics` over all, over the corners, and the nominal's."""
    sc = hover_scenario(window_s)
    return _monte_carlo(box, gains, sources, reference, draws, seed, sc, batch_size, hover_metrics, summarise_hover)
