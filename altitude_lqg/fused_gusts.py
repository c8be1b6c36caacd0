"""Disturbance rejection of the shipped default (``estimator: fused``) per source set, beside the PX4-style
cascade: 1-cosine gusts on the nominal plant and the 16 corners, and the calm-hover command noise.

Conditions as the LTR loop's gust runs (:func:`~altitude_lqg.evaluation.gust_rejection`): hover at
``GUST_HOVER_M``, a white force disturbance of ``PROCESS_NOISE_N`` per tick, the gust at ``GUST_START_S``,
the peak and RMS of z about its mean over the ``PRE_WINDOW_S`` before the gust. The fused loop flies
:func:`~altitude_lqg.simulation.simulate_fused` (the node's estimator logic, each vehicle its own
covariance); its noise streams are not the baseline's, so figures are means over ``seeds``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from altitude_lqg.design import DigitalGains
from altitude_lqg.evaluation import (
    DEFAULT_GUSTS,
    GUST_HOVER_M,
    GUST_START_S,
    PROCESS_NOISE_N,
    GustBatch,
    _deviation_stats,
    draw_seeds,
    make_controller,
)
from altitude_lqg.fused_estimator import FusedSettings
from altitude_lqg.model import PlantBox, PlantParams
from altitude_lqg.sensors import DEFAULT_SENSORS
from altitude_lqg.simulation import simulate, simulate_fused
from altitude_lqg.wind import Gust

# name: (sources fused, height reference)
SOURCE_SETS: dict[str, tuple[tuple[str, ...], str]] = {
    "all": (("pressure", "gps", "slam"), "pressure"),
    "barometer": (("pressure",), "pressure"),
    "slam": (("slam",), "slam"),
    "gps+barometer": (("gps", "pressure"), "gps"),
    "gps": (("gps",), "gps"),
    "px4": (("px4",), "px4"),
}
BASELINE_SOURCES = ("pressure", "slam")  # the PX4-style cascade flies one altitude sensor
SETTLE_S = 6.0
CALM_WINDOW_S = 10.0  # calm hover before the gust: the command std over its last CALM_WINDOW_S


@dataclass(frozen=True)
class GustFigures:
    """Per gust case (rows of ``cases``), per seed: nominal and worst-corner peak / RMS [m]; calm-hover
    command std (nominal, worst corner) per seed; commands at an in-flight limit during the gusts."""

    cases: tuple[tuple[float, float], ...]
    peak: np.ndarray  # (seeds, cases, plants): plants = nominal first, then the 16 corners
    rms: np.ndarray
    command_std: np.ndarray  # (seeds, plants)
    at_limit: np.ndarray  # (seeds, cases, plants): samples at or beyond the in-flight limits after the gust start

    def summary(self) -> list[dict[str, float]]:
        """Per case: the mean over seeds of the nominal and the worst-corner peak and RMS, and the spread
        (max - min over seeds) of the worst-corner peak."""
        rows = []
        corner_peak = self.peak[:, :, 1:].max(axis=2)
        for c, (a, d) in enumerate(self.cases):
            rows.append({
                "amplitude_mps": a,
                "duration_s": d,
                "peak_m": float(self.peak[:, c, 0].mean()),
                "rms_m": float(self.rms[:, c, 0].mean()),
                "corners_peak_max_m": float(corner_peak[:, c].mean()),
                "corners_rms_max_m": float(self.rms[:, c, 1:].max(axis=1).mean()),
                "corners_peak_spread_m": float(np.ptp(corner_peak[:, c])),
                "at_limit_max": float(self.at_limit[:, c].max()),
            })
        return rows

    def calm_command_std(self) -> tuple[float, float]:
        """(nominal, worst corner) calm-hover command std, means over seeds."""
        return float(self.command_std[:, 0].mean()), float(self.command_std[:, 1:].max(axis=1).mean())


def _plants(box: PlantBox) -> list[PlantParams]:
    return [box.nominal, *box.corners()]


def _figures(res, per: int, cases, start_s: float, lo: float, hi: float) -> tuple[np.ndarray, ...]:
    peak, rms = _deviation_stats(res, start_s)
    calm = (res.t >= start_s - CALM_WINDOW_S) & (res.t < start_s)
    std = res.u[:, calm].std(axis=1)
    after = res.t >= start_s
    lim = ((res.u[:, after] <= lo + 1e-9) | (res.u[:, after] >= hi - 1e-9)).sum(axis=1)
    shape = (len(cases), per)
    return peak.reshape(shape), rms.reshape(shape), std[:per], lim.reshape(shape)


def fused_gusts(
    box: PlantBox,
    gains: DigitalGains,
    source_set: str = "all",
    seeds: Sequence[int] = (0,),
    cases: Sequence[tuple[float, float]] = DEFAULT_GUSTS,
    fused: FusedSettings | None = None,
    start_s: float = GUST_START_S,
) -> GustFigures:
    """The fused default flown through every gust of ``cases`` on the nominal plant and the 16 corners."""
    sources, reference = SOURCE_SETS[source_set]
    plants = _plants(box)
    per = len(plants)
    gusts = [Gust(start_s, d, a) for (a, d) in cases for _ in plants]
    duration = start_s + max(d for _, d in cases) + SETTLE_S
    fs = fused or FusedSettings()
    lo, hi = fs.flight.min_flight_thrust, fs.flight.max_flight_thrust
    out = []
    for seed in seeds:
        res = simulate_fused(
            plants * len(cases), gains, duration, lambda t: GUST_HOVER_M, sources=sources, reference=reference,
            fused=fs, seed=seed, noise_seeds=draw_seeds(seed, per * len(cases), offset=20_000),
            wind=GustBatch(gusts).step, record_every=5, process_noise_n=PROCESS_NOISE_N, z0_m=GUST_HOVER_M,
        )
        out.append(_figures(res, per, cases, start_s, lo, hi))
    return GustFigures(tuple(cases), *(np.stack([o[k] for o in out]) for k in range(4)))


def baseline_gusts(
    box: PlantBox,
    gains: DigitalGains,
    source: str = "pressure",
    seeds: Sequence[int] = (0,),
    cases: Sequence[tuple[float, float]] = DEFAULT_GUSTS,
    start_s: float = GUST_START_S,
) -> GustFigures:
    """The PX4-style cascade on one altitude sensor, the same plants and gusts."""
    plants = _plants(box)
    per = len(plants)
    n = per * len(cases)
    gusts = [Gust(start_s, d, a) for (a, d) in cases for _ in plants]
    duration = start_s + max(d for _, d in cases) + SETTLE_S
    out = []
    for seed in seeds:
        res = simulate(
            plants * len(cases), gains, duration, lambda t: GUST_HOVER_M, sensor=DEFAULT_SENSORS[source],
            seed=seed, z0_m=GUST_HOVER_M, wind=GustBatch(gusts).step,
            controller=make_controller("baseline", gains, n, z0_m=GUST_HOVER_M), record_every=5,
            process_noise_n=PROCESS_NOISE_N, noise_seeds=draw_seeds(seed, n, offset=20_000),
        )
        out.append(_figures(res, per, cases, start_s, -math.inf, math.inf))
    return GustFigures(tuple(cases), *(np.stack([o[k] for o in out]) for k in range(4)))


def ratios(fused: GustFigures, baseline: GustFigures) -> dict[str, float]:
    """Worst ratio over the cases of the fused loop's figure to the baseline's (peaks, nominal and corners)."""
    f, b = fused.summary(), baseline.summary()
    return {
        "peak": max(x["peak_m"] / y["peak_m"] for x, y in zip(f, b, strict=True)),
        "corners_peak": max(x["corners_peak_max_m"] / y["corners_peak_max_m"] for x, y in zip(f, b, strict=True)),
        "rms": max(x["rms_m"] / y["rms_m"] for x, y in zip(f, b, strict=True)),
        "corners_rms": max(x["corners_rms_max_m"] / y["corners_rms_max_m"] for x, y in zip(f, b, strict=True)),
    }
