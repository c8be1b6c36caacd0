"""The default design for the fused estimator: the loops flown, their margins on Table 1, and the search.

Two sets of requirements meet here (issue 10):

* on the paper's design loop (LQR with the LTR observer, continuous and 1 kHz sampled, as
  :mod:`altitude_lqg.analysis.robustness` analyses it) the four bounds (14a), (14b), (15), (19);
* on every loop actually flown (the fused filter with each reference and source set, linearised at hover,
  :mod:`altitude_lqg.analysis.fused_loop`): stability at all 16 corners with a phase margin >= 30 deg and a gain
  margin >= 6 dB, and a thrust command quiet enough for motors (std from the sensors' noise).

:func:`search` evaluates a grid of LQR weights (q_z, q_v, q_i, R; q_t and mu as the paper's search found
them) on both and returns every point (the trade-off between command noise and the worst flown margin,
drawn as a Pareto front by ``design --fused-search``) and the choice: the quietest design that meets the
bounds and the margin requirements.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from altitude_lqg.analysis.fused_loop import command_noise_std, corner_margins, slowest_decay_rate
from altitude_lqg.analysis.robustness import (
    evaluate_bounds,
    frequency_grid,
    inverse_uncertainty,
    response,
    sampled_loop,
)
from altitude_lqg.core.errors import UserError
from altitude_lqg.estimation.fusion_filter import DEFAULT_POSITION_WEIGHT, FusionModel, FusionNoise, schedule_class
from altitude_lqg.plant.model import PlantBox
from altitude_lqg.plant.sensors import DEFAULT_SENSORS, SensorSpec
from altitude_lqg.synthesis.design import DesignWeights, DigitalGains, design_continuous, digital_gains

# (name, sources, reference): the loops flown with the fused estimator that the design must hold
FLOWN_LOOPS: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("pressure", ("pressure",), "pressure"),
    ("slam", ("slam",), "slam"),
    ("gps+pressure", ("pressure", "gps"), "gps"),
    ("all, pressure reference", ("pressure", "gps", "slam"), "pressure"),
    ("gps only", ("gps",), "gps"),
)
MIN_PHASE_MARGIN_DEG = 30.0
MIN_GAIN_MARGIN_DB = 6.0
# issue 10's hover command targets (std of the normalized thrust command), on the linear loop at the worst
# Table 1 corner (the scheduled law commands c times the nominal's deviation on a heavy corner)
COMMAND_STD_TARGETS = {"pressure": 0.02, "slam": 0.01, "gps+pressure": 0.02}
MAX_COMMAND_STD = max(COMMAND_STD_TARGETS.values())  # the Pareto figure's line: the loosest target
SEARCH_GRID: dict[str, tuple[float, ...]] = {
    "q_z": (1.0, 3.0, 10.0),
    "q_v": (1.0, 3.0, 10.0, 30.0),
    "q_i": (0.01, 0.1),
    "r": (3.0, 10.0, 30.0),
}


@dataclass(frozen=True)
class FlownLoop:
    """One flown loop: worst margins over nominal + 16 corners, and the command noise on the nominal plant."""

    name: str
    sources: tuple[str, ...]
    reference: str
    stable: bool
    phase_margin_deg: float
    gain_margin_upper_db: float
    gain_margin_lower_db: float
    command_std: float  # worst over nominal + corners
    decay_rate_per_s: float  # slowest closed-loop mode over nominal + corners
    command_std_target: float | None = None

    @property
    def meets_margins(self) -> bool:
        return (
            self.stable
            and self.phase_margin_deg >= MIN_PHASE_MARGIN_DEG
            and self.gain_margin_upper_db >= MIN_GAIN_MARGIN_DB
            and self.gain_margin_lower_db <= -MIN_GAIN_MARGIN_DB
        )

    @property
    def meets(self) -> bool:
        """Margins, and the command-noise target where the loop has one."""
        quiet = self.command_std_target is None or self.command_std <= self.command_std_target
        return self.meets_margins and quiet

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["sources"] = list(self.sources)
        d["meets_margins"] = self.meets_margins
        d["meets"] = self.meets
        return d


def _worst(margins: Sequence[tuple[float, float, float]]) -> dict:
    """Stability and the worst margins over the plants of ``corner_margins`` (its -inf phase margin: unstable)."""
    return {
        "stable": all(pm > 0 for _, _, pm in margins),
        "phase_margin_deg": float(min(pm for _, _, pm in margins)),
        "gain_margin_upper_db": float(min(up for up, _, _ in margins)),
        "gain_margin_lower_db": float(max(low for _, low, _ in margins)),
    }


def fused_model(gains: DigitalGains, noise: FusionNoise | None = None, sensors: dict[str, SensorSpec] | None = None):
    """The fused filter's model for ``gains``' design plant with the sensors' noise and rates."""
    from altitude_lqg.sim.closed_loop import default_fusion_noise

    base = default_fusion_noise(sensors)
    if noise is not None:
        base = dataclasses.replace(noise, sources=noise.sources or base.sources)
    return FusionModel(gains.plant, gains.dt, base)


def analyse_flown(
    gains: DigitalGains,
    box: PlantBox,
    noise: FusionNoise | None = None,
    sensors: dict[str, SensorSpec] | None = None,
    loops: Sequence[tuple[str, tuple[str, ...], str]] = FLOWN_LOOPS,
) -> list[FlownLoop]:
    """Margins and command noise of each flown loop (see module docstring)."""
    model = fused_model(gains, noise, sensors)
    specs = {**DEFAULT_SENSORS, **(sensors or {})}
    plants = [box.nominal, *box.corners()]
    out = []
    for name, sources, reference in loops:
        out.append(
            FlownLoop(
                name=name,
                sources=sources,
                reference=reference,
                **_worst(corner_margins(gains, model, sources, reference, plants, sensors=sensors)),
                command_std=max(command_noise_std(gains, model, sources, reference, p, specs) for p in plants),
                decay_rate_per_s=slowest_decay_rate(gains, model, sources, reference, plants),
                command_std_target=COMMAND_STD_TARGETS.get(name),
            )
        )
    return out


def flown_margins_at_command_rate(
    gains: DigitalGains,
    box: PlantBox,
    command_rate_hz: float,
    loops: Sequence[tuple[str, tuple[str, ...], str]] = FLOWN_LOOPS,
) -> list[dict]:
    """Worst margins over nominal + 16 corners of each flown loop with the command held at
    ``command_rate_hz`` (``design --command-rate-hz``); the keys of :class:`FlownLoop`'s margins, of the loop
    without the sources' latency (see :func:`~altitude_lqg.analysis.fused_loop.corner_margins`), and beside them
    ``phase_margin_deg_without_hold``: the same loop's at the control rate, so that their difference is
    the hold's cost."""
    model = fused_model(gains)
    plants = [box.nominal, *box.corners()]
    out = []
    for name, sources, reference in loops:
        m = corner_margins(gains, model, sources, reference, plants, command_rate_hz)
        free = _worst(corner_margins(gains, model, sources, reference, plants, latency=False))
        out.append({"name": name, "command_rate_hz": float(command_rate_hz), **_worst(m),
                    "phase_margin_deg_without_hold": free["phase_margin_deg"]})
    return out


@dataclass(frozen=True)
class SearchPoint:
    weights: DesignWeights
    bounds_margin_db: float  # worst of the four bounds on the sampled design loop (positive: all met)
    worst_phase_margin_deg: float  # over the flown loops and corners
    worst_gain_margin_db: float  # smallest |gain margin| over the flown loops and corners
    command_std: float  # largest over the flown loops with a precise source (barometer or SLAM), worst corner
    decay_rate_per_s: float  # slowest closed-loop mode of the single-source loops over the corners (tracking)
    meets: bool

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["weights"] = dataclasses.asdict(self.weights)
        return d


def evaluate_point(
    weights: DesignWeights, box: PlantBox, rate_hz: float, noise: FusionNoise | None = None
) -> SearchPoint | None:
    """Bounds on the design loop and the flown loops' margins and noise for one set of weights."""
    try:
        gains = digital_gains(design_continuous(box.nominal, weights), rate_hz)
    except (UserError, ValueError, np.linalg.LinAlgError, ArithmeticError):
        return None
    w = frequency_grid("sampled", gains.dt, n=200)
    bounds = evaluate_bounds(w, response(sampled_loop(gains), w), inverse_uncertainty(box, w, gains.dt))
    worst_bound = min(b.margin_db for b in bounds.values())
    flown = analyse_flown(gains, box, noise)
    pm = min(f.phase_margin_deg for f in flown)
    gm = min(min(f.gain_margin_upper_db, -f.gain_margin_lower_db) for f in flown)
    precise = [f for f in flown if f.name != "gps only"]
    noise_std = max(f.command_std for f in precise)
    return SearchPoint(
        weights=weights,
        bounds_margin_db=float(worst_bound),
        worst_phase_margin_deg=float(pm),
        worst_gain_margin_db=float(gm),
        command_std=float(noise_std),
        # single-source loops only: a fused set adds the bias estimates' slow modes (the barometer's bias
        # against GPS takes minutes), which do not move the vehicle
        decay_rate_per_s=float(min(f.decay_rate_per_s for f in precise if len(f.sources) == 1)),
        # a loop whose schedule class flies its own position weight (the precise sources': fusion.py's
        # DEFAULT_POSITION_WEIGHT) does not fly these weights' q_z: its margins count, its noise target is
        # the class weight's trade-off, not the searched point's
        meets=bool(worst_bound > 0 and all(f.meets if _flies_searched(f) else f.meets_margins for f in flown)),
    )


def _flies_searched(loop: FlownLoop) -> bool:
    return DEFAULT_POSITION_WEIGHT[schedule_class(loop.sources)] <= 0


def search(
    box: PlantBox,
    rate_hz: float,
    base: DesignWeights | None = None,
    grid: dict[str, Sequence[float]] | None = None,
    noise: FusionNoise | None = None,
) -> tuple[SearchPoint | None, list[SearchPoint]]:
    """Every grid point, and the choice: of the points that meet the bounds, every flown loop's margins and
    its command-noise target (``COMMAND_STD_TARGETS``, on the linear loop at the worst corner), the one whose
    slowest closed-loop mode decays fastest (it tracks and trims best)."""
    base = base or DesignWeights(q_t=2.4e-5, mu=1e-4)
    grid = grid or SEARCH_GRID
    points = []
    for values in itertools.product(*grid.values()):
        p = evaluate_point(dataclasses.replace(base, **dict(zip(grid, values, strict=True))), box, rate_hz, noise)
        if p is not None:
            points.append(p)
    ok = [p for p in points if p.meets]
    best = max(ok, key=lambda p: p.decay_rate_per_s) if ok else None
    return best, points


def pareto_front(points: Sequence[SearchPoint]) -> list[SearchPoint]:
    """Points meeting the bounds that no other such point beats in both noise and worst phase margin."""
    cand = [p for p in points if p.bounds_margin_db > 0]
    return sorted(
        (
            p
            for p in cand
            if not any(
                q.command_std <= p.command_std
                and q.worst_phase_margin_deg >= p.worst_phase_margin_deg
                and (q.command_std < p.command_std or q.worst_phase_margin_deg > p.worst_phase_margin_deg)
                for q in cand
            )
        ),
        key=lambda p: p.command_std,
    )


def pareto_figure(points: Sequence[SearchPoint], chosen: DesignWeights, path):
    """Command noise against the worst flown phase margin, every searched design; the front and the choice."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for met, style, label in ((True, "o", "meets the four bounds"), (False, "x", "fails a bound")):
        sel = [p for p in points if (p.bounds_margin_db > 0) == met]
        if sel:
            ax.scatter(
                [p.command_std for p in sel],
                [p.worst_phase_margin_deg for p in sel],
                c=[p.decay_rate_per_s for p in sel],
                cmap="viridis",
                marker=style,
                label=label,
            )
    front = pareto_front(points)
    xs, ys = [p.command_std for p in front], [p.worst_phase_margin_deg for p in front]
    ax.plot(xs, ys, "k--", lw=1, label="Pareto front")
    pick = [p for p in points if p.weights == chosen]
    if pick:
        ax.scatter([pick[0].command_std], [pick[0].worst_phase_margin_deg], s=160, facecolors="none", edgecolors="r",
                   label="chosen (default)")
    ax.axhline(MIN_PHASE_MARGIN_DEG, color="r", lw=0.8)
    ax.axvline(MAX_COMMAND_STD, color="r", lw=0.8)
    ax.set_xlabel("thrust command std from sensor noise (linear, worst precise loop)")
    ax.set_ylabel("worst phase margin over flown loops and corners [deg]")
    ax.set_title("Fused-estimator design trade-off (colour: slowest mode decay rate [1/s])")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
