"""Monte Carlo with the fused estimator and the flight controller (``evaluate --estimator fused``).

Flight (:class:`FusedScenario`): on the ground and idling, a setpoint of ``hover_m`` at ``takeoff_s``
(spool-up, then the take-off trajectory), a step of ``step_m`` at ``step_s``, a setpoint of 0 (landing)
at ``land_s``; no wind, the package's default sensor models, each draw its own noise streams. The
batch is vectorised (one filter covariance for all draws: :func:`~altitude_lqg.simulation.simulate_fused`).

Metrics per draw (z the true altitude; "take-off end": when the take-off trajectory arrives, within
5 mm of the setpoint and at rest):

* stable: finite, and over the 4 s before the landing peak-to-peak z < 0.3 m and |z - setpoint| < 1 m;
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
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from altitude_lqg.command_quality import command_quality_rows
from altitude_lqg.design import DigitalGains
from altitude_lqg.flight import FLIGHT, LANDED, FlightLimits
from altitude_lqg.model import PlantBox, PlantParams
from altitude_lqg.simulation import SimResult, simulate_fused


@dataclass(frozen=True)
class FusedScenario:
    takeoff_s: float = 1.0
    hover_m: float = 2.0
    step_s: float = 22.0
    step_m: float = 1.0
    land_s: float = 34.0
    duration_s: float = 42.0
    hover_delay_s: float = 5.0
    hover_window_s: float = 10.0
    trim_band_m: float = 0.05
    record_every: int = 1

    def setpoint(self, t: float) -> float:
        if t < self.takeoff_s or t >= self.land_s:
            return 0.0
        return self.hover_m + (self.step_m if t >= self.step_s else 0.0)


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
    # the same for the step: from its trajectory's end until the landing
    target = sc.hover_m + sc.step_m
    step_end = arrival_time(t, r_traj, target, sc.step_s, sc.land_s)
    out["step_settle_s"] = settle_time(z, t, step_end, sc.land_s, target, sc.trim_band_m)
    after = (t >= sc.step_s) & (t < sc.land_s)
    out["overshoot"] = (z[:, after].max(axis=1) - target) / sc.step_m
    last = (t >= sc.land_s - 4.0) & (t < sc.land_s)
    finite = np.all(np.isfinite(z), axis=1) & np.all(np.isfinite(u), axis=1)
    out["stable"] = finite & (np.ptp(z[:, last], axis=1) < 0.3) & (np.abs(z[:, last] - target).max(axis=1) < 1.0)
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
    return out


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


def summarise(m: dict[str, np.ndarray]) -> dict[str, float | int | None]:
    n = int(m["stable"].size)
    s: dict[str, float | int | None] = {"draws": n, "stable_fraction": float(m["stable"].mean()) if n else None}
    for key in (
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
        "landing_s",
        "bounce_m",
        "limit_samples",
    ):
        s[f"{key}_max"] = _stat(m[key], np.max)
        s[f"{key}_median"] = _stat(m[key], np.median)
    s["frame_error_abs_max_m"] = _stat(np.abs(m["frame_error_m"]), np.max)
    s["not_trimmed"] = int(np.sum(~np.isfinite(m["trim_s"])))
    s["step_not_settled"] = int(np.sum(~np.isfinite(m["step_settle_s"])))
    s["not_landed"] = int(np.sum(~np.isfinite(m["landing_s"])))
    return s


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
    plants = box.corners() + box.sample(np.random.default_rng(seed), draws)
    n = len(plants)
    # the nominal rides along as the last vehicle (its noise streams those of index n): flown alone, its one
    # vehicle cost as much as a batch of a thousand (the per-tick cost is Python's, not the batch's)
    plants.append(box.nominal)
    parts = []
    for start in range(0, len(plants), batch_size):
        res = fly(plants[start : start + batch_size], gains, sources, reference, seed, sc, seed_offset=start)
        parts.append(metrics(res, sc))
    every = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    m = {k: v[:n] for k, v in every.items()}
    nominal = {k: v[n:] for k, v in every.items()}
    return {
        "sources": list(sources),
        "reference": reference,
        "scenario": asdict(sc),
        "summary": summarise(m),
        "corners": summarise({k: v[:16] for k, v in m.items()}),
        "nominal": {k: float(v[0]) for k, v in nominal.items()},
        "per_draw": m,
    }
