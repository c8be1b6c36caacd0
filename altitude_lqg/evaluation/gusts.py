"""Disturbance rejection of the shipped default (``estimator: fused``) per source set, beside the PX4-style
cascade: 1-cosine gusts on the nominal plant and the 16 corners, and the calm-hover command noise.

Conditions as the LTR loop's gust runs (:func:`~altitude_lqg.evaluation.ltr_loop.gust_rejection`): hover at
``GUST_HOVER_M``, a white force disturbance of ``PROCESS_NOISE_N`` per tick, the gust at ``GUST_START_S``,
the peak and RMS of z about its mean over the ``PRE_WINDOW_S`` before the gust. The fused loop flies
:func:`~altitude_lqg.sim.closed_loop.simulate_fused` (the node's estimator logic, each vehicle its own
covariance); its noise streams are not the baseline's, so figures are means over ``seeds``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from altitude_lqg.estimation.disturbance_adaptation import AdaptationSettings
from altitude_lqg.estimators.fused import FusedSettings
from altitude_lqg.evaluation.ltr_loop import (
    DEFAULT_GUSTS,
    DEFAULT_TURBULENCE_SIGMAS,
    GUST_HOVER_M,
    GUST_START_S,
    PROCESS_NOISE_N,
    TURBULENCE_RUN_IN_S,
    GustBatch,
    _deviation_stats,
    draw_seeds,
    make_controller,
)
from altitude_lqg.plant.model import PlantBox, PlantParams
from altitude_lqg.plant.sensors import DEFAULT_SENSORS
from altitude_lqg.plant.wind import Gust, WindConfig, WindModel
from altitude_lqg.sim.closed_loop import SimResult, simulate, simulate_fused
from altitude_lqg.synthesis.design import DigitalGains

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
TURBULENCE_DURATION_S = 34.0  # as turbulence_rejection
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

    def command_std_with_process_noise(self) -> tuple[float, float]:
        """(nominal, worst corner) command std over the CALM_WINDOW_S before the gust (no wind, but the
        process noise on), means over seeds; the calm figure proper: :func:`calm_command_std`."""
        return float(self.command_std[:, 0].mean()), float(self.command_std[:, 1:].max(axis=1).mean())


SourceSet = str | tuple[tuple[str, ...], str]


def resolve(source_set: SourceSet) -> tuple[tuple[str, ...], str]:
    """(sources, reference) of a named set (SOURCE_SETS) or of the pair itself."""
    if isinstance(source_set, str):
        return SOURCE_SETS[source_set]
    sources, reference = source_set
    return tuple(sources), reference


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


def _hover(kind: str, plants: list[PlantParams], gains: DigitalGains, duration_s: float, source_set: SourceSet,
           fused: FusedSettings | None, **common) -> SimResult:
    """Hover at GUST_HOVER_M for ``duration_s`` with the fused default (``kind`` fused: ``source_set``'s sources)
    or the PX4-style cascade (``kind`` baseline: on ``source_set``'s one sensor); ``common``: simulate's rest."""
    if kind == "fused":
        sources, reference = resolve(source_set)
        return simulate_fused(plants, gains, duration_s, lambda t: GUST_HOVER_M, sources=sources,
                              reference=reference, fused=fused, z0_m=GUST_HOVER_M, **common)
    controller = make_controller("baseline", gains, len(plants), z0_m=GUST_HOVER_M)
    return simulate(plants, gains, duration_s, lambda t: GUST_HOVER_M, sensor=DEFAULT_SENSORS[str(source_set)],
                    controller=controller, z0_m=GUST_HOVER_M, **common)


def _gusts(kind: str, box: PlantBox, gains: DigitalGains, source_set: SourceSet, seeds: Sequence[int],
           cases: Sequence[tuple[float, float]], fused: FusedSettings | None, start_s: float) -> GustFigures:
    plants = _plants(box)
    per = len(plants)
    n = per * len(cases)
    gusts = [Gust(start_s, d, a) for (a, d) in cases for _ in plants]
    duration = start_s + max(d for _, d in cases) + SETTLE_S
    if kind == "fused":
        fused = fused or FusedSettings()
        lo, hi = fused.flight.min_flight_thrust, fused.flight.max_flight_thrust
    else:
        lo, hi = -math.inf, math.inf
    out = []
    for seed in seeds:
        res = _hover(kind, plants * len(cases), gains, duration, source_set, fused, seed=seed,
                     noise_seeds=draw_seeds(seed, n, offset=20_000), wind=GustBatch(gusts).step, record_every=5,
                     process_noise_n=PROCESS_NOISE_N)
        out.append(_figures(res, per, cases, start_s, lo, hi))
    return GustFigures(tuple(cases), *(np.stack([o[k] for o in out]) for k in range(4)))


def fused_gusts(
    box: PlantBox,
    gains: DigitalGains,
    source_set: SourceSet = "all",
    seeds: Sequence[int] = (0,),
    cases: Sequence[tuple[float, float]] = DEFAULT_GUSTS,
    fused: FusedSettings | None = None,
    start_s: float = GUST_START_S,
) -> GustFigures:
    """The fused default flown through every gust of ``cases`` on the nominal plant and the 16 corners."""
    return _gusts("fused", box, gains, source_set, seeds, cases, fused, start_s)


def baseline_gusts(
    box: PlantBox,
    gains: DigitalGains,
    source: str = "pressure",
    seeds: Sequence[int] = (0,),
    cases: Sequence[tuple[float, float]] = DEFAULT_GUSTS,
    start_s: float = GUST_START_S,
) -> GustFigures:
    """The PX4-style cascade on one altitude sensor, the same plants and gusts."""
    return _gusts("baseline", box, gains, source, seeds, cases, None, start_s)


def _turbulence(kind: str, plant: PlantParams, gains: DigitalGains, source_set: SourceSet, seed: int,
                sigmas: Sequence[float], realisations: int, fused: FusedSettings | None) -> list[dict]:
    """Dryden vertical turbulence on ``plant`` (the LTR runs' conditions: turbulence_rejection), per sigma the
    mean and max over ``realisations`` of the peak and the RMS of z - r from TURBULENCE_RUN_IN_S."""
    n = len(sigmas) * realisations
    scale = np.repeat(np.asarray(sigmas, dtype=float), realisations)
    wm = WindModel(WindConfig(turbulence_sigma_mps=1.0, turbulence_length_m=10.0, airspeed_mps=5.0), gains.dt,
                   n=n, seed=seed)
    res = _hover(kind, [plant] * n, gains, TURBULENCE_DURATION_S, source_set, fused, seed=seed,
                 wind=lambda t: scale * wm.step(t), record_every=5, process_noise_n=PROCESS_NOISE_N,
                 noise_seeds=draw_seeds(seed, n, offset=30_000))
    peak, rms = _deviation_stats(res, TURBULENCE_RUN_IN_S, from_pre_hover=False)
    rows = []
    for c, s in enumerate(sigmas):
        sl = slice(c * realisations, (c + 1) * realisations)
        rows.append({"sigma_mps": float(s), "peak_mean_m": float(peak[sl].mean()), "peak_max_m": float(peak[sl].max()),
                     "rms_mean_m": float(rms[sl].mean())})
    return rows


def fused_turbulence(plant: PlantParams, gains: DigitalGains, source_set: SourceSet = "all", seed: int = 0,
                     sigmas: Sequence[float] = DEFAULT_TURBULENCE_SIGMAS, realisations: int = 20,
                     fused: FusedSettings | None = None) -> list[dict]:
    """The fused default in Dryden turbulence (nominal plant, every realisation its own noise streams)."""
    return _turbulence("fused", plant, gains, source_set, seed, sigmas, realisations, fused)


def baseline_turbulence(plant: PlantParams, gains: DigitalGains, source: str = "pressure", seed: int = 0,
                        sigmas: Sequence[float] = DEFAULT_TURBULENCE_SIGMAS, realisations: int = 20) -> list[dict]:
    """The PX4-style cascade on one altitude sensor in the same turbulence."""
    return _turbulence("baseline", plant, gains, source, seed, sigmas, realisations, None)


CALM_S = 20.0  # calm hover: no wind, no process noise; the command std over its last CALM_WINDOW_S


def calm_command_std(box: PlantBox, gains: DigitalGains, source_set: SourceSet, seed: int = 0, kind: str = "fused",
                     fused: FusedSettings | None = None) -> tuple[float, float]:
    """(nominal, worst corner) command std in calm hover at GUST_HOVER_M: sensor noise only (the figure the
    command-noise targets are stated in); ``kind`` baseline: the cascade on ``source_set``'s sensor."""
    plants = _plants(box)
    res = _hover(kind, plants, gains, CALM_S, source_set, fused, seed=seed, record_every=5,
                 noise_seeds=draw_seeds(seed, len(plants), offset=40_000))
    std = res.u[:, res.t >= CALM_S - CALM_WINDOW_S].std(axis=1)
    return float(std[0]), float(std[1:].max())


_BASELINE_CACHE: dict[tuple, object] = {}


def _cached(key: tuple, box: PlantBox, gains: DigitalGains, compute):
    """The cascade's figures do not depend on the fused source set: computed once per plants, gains and seeds."""
    full = (*key, box.nominal, tuple(box.corners()), gains.u_trim, gains.dt)
    if full not in _BASELINE_CACHE:
        _BASELINE_CACHE[full] = compute()
    return _BASELINE_CACHE[full]


def gust_report(box: PlantBox, gains: DigitalGains, source_set: SourceSet, seeds: Sequence[int],
                fused: FusedSettings | None = None, turbulence: bool = True, keep_seed0: bool = False) -> dict:
    """``evaluate``'s gust and turbulence section for the default on ``source_set``, beside the cascade on the
    barometer and on SLAM: per case the means over ``seeds`` and the worst ratio to the baseline it is judged
    against (the barometer's for a set without a precise source, else the better of the two)."""
    f = fused_gusts(box, gains, source_set, seeds, fused=fused)
    base = {s: _cached(("gusts", s, tuple(seeds)), box, gains, lambda s=s: baseline_gusts(box, gains, s, seeds))
            for s in BASELINE_SOURCES}
    sources, reference = resolve(source_set)
    precise = any(s in sources for s in ("slam", "px4"))
    rows = []
    for c, row in enumerate(f.summary()):
        b = {s: base[s].summary()[c] for s in BASELINE_SOURCES}
        judge = min(b.values(), key=lambda r: r["peak_m"]) if precise else b["pressure"]
        rows.append({**row, "baseline": b, "peak_ratio": row["peak_m"] / judge["peak_m"],
                     "corners_peak_ratio": row["corners_peak_max_m"] / judge["corners_peak_max_m"]})
    out = {"sources": list(sources), "reference": reference, "seeds": list(seeds), "gusts": rows,
           "calm_command_std": list(calm_command_std(box, gains, source_set, seeds[0], fused=fused)),
           "baseline_calm_command_std": {
               s: list(_cached(("calm", s, seeds[0]), box, gains,
                               lambda s=s: calm_command_std(box, gains, s, seeds[0], "baseline")))
               for s in BASELINE_SOURCES},
           "command_std_with_process_noise": list(f.command_std_with_process_noise())}
    if keep_seed0:  # the first seed's own figures: a run with fewer seeds reproduces them exactly
        out["seed0"] = {"peak_m": f.peak[0, :, 0].tolist(), "corners_peak_max_m": f.peak[0, :, 1:].max(axis=1).tolist(),
                        "baseline_peak_m": {s: base[s].peak[0, :, 0].tolist() for s in BASELINE_SOURCES}}
    if turbulence:
        out["turbulence"] = fused_turbulence(box.nominal, gains, source_set, seeds[0], fused=fused)
        out["baseline_turbulence"] = {
            s: _cached(("turbulence", s, seeds[0]), box, gains, lambda s=s: baseline_turbulence(box.nominal, gains, s,
                                                                                                 seeds[0]))
            for s in BASELINE_SOURCES}
    return out


DESIGN_GUST = (4.0, 2.0)  # (amplitude [m/s], duration [s]): the gust `design --fused` reports per source set


def design_trade_off(box: PlantBox, gains: DigitalGains, sets: Sequence[str] = tuple(SOURCE_SETS), seed: int = 0,
                     fused: FusedSettings | None = None) -> dict[str, dict]:
    """Per source set, the two axes a design trades (``design --fused``): the peak of the DESIGN_GUST on the
    nominal plant and the worst corner (one noise seed, 1 N process noise, as ``evaluate``'s grid), and the
    calm-hover command std (nominal, worst corner); with the PX4-style cascade's peak beside it (barometer
    and SLAM)."""
    cases = (DESIGN_GUST,)
    base = {s: _cached(("design-gust", s, seed), box, gains, lambda s=s: baseline_gusts(box, gains, s, (seed,), cases))
            for s in BASELINE_SOURCES}
    out = {}
    for name in sets:
        row = fused_gusts(box, gains, name, (seed,), cases, fused=fused).summary()[0]
        nominal, worst = calm_command_std(box, gains, name, seed, fused=fused)
        out[name] = {
            "gust_amplitude_mps": DESIGN_GUST[0], "gust_duration_s": DESIGN_GUST[1],
            "peak_m": row["peak_m"], "corners_peak_max_m": row["corners_peak_max_m"],
            "calm_command_std": nominal, "calm_command_std_worst_corner": worst,
            "baseline_peak_m": {s: base[s].summary()[0]["peak_m"] for s in BASELINE_SOURCES},
            "baseline_corners_peak_max_m": {s: base[s].summary()[0]["corners_peak_max_m"] for s in BASELINE_SOURCES},
        }
    return out


# the adaptation's threshold [sigma] a user moves along the front with (`adaptation_threshold`, its `full` 1.5
# above); None: the adaptation off (the calm setting always)
TRADE_OFF_THRESHOLDS: tuple[float | None, ...] = (3.0, 3.5, 4.0, 4.5, 5.5, 7.0, None)


def trade_off_front(box: PlantBox, gains: DigitalGains, sets: Sequence[str] = ("all", "barometer"),
                    thresholds: Sequence[float | None] = TRADE_OFF_THRESHOLDS, seed: int = 0) -> list[dict]:
    """The gust peak against the calm-hover command std as the adaptation's threshold moves (``design --fused
    --trade-off``): per source set and threshold the figures of :func:`design_trade_off`."""
    rows = []
    for threshold in thresholds:
        base = AdaptationSettings()
        adaptation = (replace(base, enabled=False) if threshold is None
                      else replace(base, threshold=threshold, full=threshold + base.full - base.threshold))
        figures = design_trade_off(box, gains, sets, seed, FusedSettings(adaptation=adaptation))
        default = adaptation == base
        rows += [{"set": name, "threshold": threshold, "default": default, **f} for name, f in figures.items()]
    return rows


def trade_off_figure(rows: Sequence[dict], path):
    """The front: worst-corner gust peak against worst-corner calm command std, one line per source set, each
    point labelled with its threshold; the default circled, the cascade's worst-corner peaks as lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name in dict.fromkeys(r["set"] for r in rows):
        sel = [r for r in rows if r["set"] == name]
        xs = [r["calm_command_std_worst_corner"] for r in sel]
        ys = [100 * r["corners_peak_max_m"] for r in sel]
        ax.plot(xs, ys, "o-", label=name)
        for r, x, y in zip(sel, xs, ys, strict=True):
            ax.annotate("off" if r["threshold"] is None else f"{r['threshold']:g}", (x, y), fontsize=7,
                        textcoords="offset points", xytext=(4, 4))
            if r["default"]:
                ax.scatter([x], [y], s=160, facecolors="none", edgecolors="r")
    for src, ls in (("pressure", "--"), ("slam", ":")):
        cascade = 100 * rows[0]["baseline_corners_peak_max_m"][src]
        ax.axhline(cascade, color="k", ls=ls, lw=0.8, label=f"PX4-style cascade on {src}")
    a, d = rows[0]["gust_amplitude_mps"], rows[0]["gust_duration_s"]
    ax.set_xlabel("calm-hover thrust command std, worst corner")
    ax.set_ylabel(f"{a:g} m/s, {d:g} s gust: peak, worst corner [cm]")
    ax.set_title("The default's trade-off along adaptation_threshold (red: the default)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
