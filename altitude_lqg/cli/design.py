"""`altitude-lqg design`: LQG/LTR design, robustness report, gains file and figures.

    altitude-lqg design [--plant FILE] [--q-i X] [--mu X] [--r X] [--rate HZ] [--command-rate-hz HZ] [--search]
                        [--out DIR] [--json]

Writes DIR/gains.yaml (the ROS 2 parameters file the controller node loads) and the PNG figures of
:mod:`altitude_lqg.evaluation.design_figures` into DIR (default ``design_out``). With --json prints one JSON
object (non-finite numbers, e.g. an infinite gain margin, are printed as null); otherwise a readable
report. Bad input -> one line on stderr, exit status 2.

--command-rate-hz F analyses the flown multirate loops also with the command held at F Hz between the
controller and the plant, as the PX4 bridge (its ``rate_hz``) passes the controller's thrust on: the JSON
gets "command_rate_hz" and, per source, multirate[source]["at_command_rate"]
(:class:`~altitude_lqg.analysis.robustness.CommandRateReport` plus "phase_margin_cost_deg", the phase margin lost
against the loop without a hold); the figures are the worst over the bridge's phase against the sensor.
The fused loops get "flown_fused_at_command_rate" (worst margins over nominal + 16 corners, one entry
per loop of "flown_fused", lifted without the sources' latency, beside the same loop unheld), from the
steady-state filter, which has no phase against the bridge.

--search looks for design weights (R, q_v, q_t, q_I, mu; q_z = 1 fixes the scale, since scaling Q and
R together leaves K unchanged) whose 1 kHz sampled-data loop meets every bound with the largest
worst-case margin: a coarse log grid, then Nelder-Mead (scipy) from the best grid points. Then it
picks the reference prefilter time constant (the command path, which no bound sees) for which the
noise-free 1 m step of the nominal plant and the 16 corners tracks best.
"""

from __future__ import annotations

import os

# The search solves a few thousand 4x4 Riccati equations: OpenBLAS threads only add contention on
# matrices this small (10x slower on a loaded 2-core machine). Effective when this module is the
# first to import numpy, as under `altitude-lqg design`.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import dataclasses
import itertools
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.optimize

from altitude_lqg.analysis.robustness import (
    BOUND_NAMES,
    RobustnessReport,
    StepMetrics,
    analyse,
    analyse_command_rate,
    analyse_multirate,
    evaluate_bounds,
    frequency_grid,
    ideal_step,
    inverse_uncertainty,
    lifted_schedule,
    response,
    sampled_closed_loop_decay_rate,
    sampled_loop,
    step_metrics,
    zoh_plant_ss,
)
from altitude_lqg.core.cli_common import OneLineArgumentParser, json_safe
from altitude_lqg.core.errors import UserError
from altitude_lqg.estimators.ltr import DEFAULT_INTEGRATE_ESTIMATE
from altitude_lqg.evaluation import design_search as fused_design
from altitude_lqg.evaluation import gusts as fused_gusts
from altitude_lqg.plant.model import PlantBox, load_plant
from altitude_lqg.plant.sensors import DEFAULT_SENSORS
from altitude_lqg.sim.closed_loop import simulate, step_reference
from altitude_lqg.synthesis.design import (
    DEFAULT_RATE_HZ,
    FUSED_WEIGHTS,
    DesignWeights,
    DigitalGains,
    design_continuous,
    digital_gains,
)
from altitude_lqg.synthesis.gains_io import write_gains_file

MIN_RATE_HZ, MAX_RATE_HZ = 10.0, 10000.0  # the time-domain figures simulate at the rate
STEP = {"z_before": 1.0, "z_after": 2.0, "t_step": 1.0}  # hover at 1 m, 1 m step at 1 s
STEP_DURATION_S = 9.0
NOISY_PROCESS_NOISE_N = 1.0
PREFILTER_CANDIDATES_S = (0.0, 0.1, 0.2, 0.35, 0.5, 1.0)
TRACKING_GOAL = {"nominal_overshoot_pct": 5.0, "corner_overshoot_pct": 20.0}  # paper section 5

# search space: log10 of each weight (q_z = 1)
SEARCH_SPACE = {
    "r": (-4.0, 0.0),
    "q_v": (-3.0, 1.0),
    "q_t": (-8.0, -2.0),
    "q_i": (-3.0, 1.0),
    "mu": (-4.0, 0.0),
}
SEARCH_N_W = 200
TIE_BREAK = 0.01  # weight of the second-worst bound margin in the search objective
MIN_DECAY_RATE = 3.0 / 6.0  # [1/s]: slowest closed-loop mode down to 5 % within 6 s (paper section 5)
DECAY_PENALTY_DB = 20.0  # objective penalty per 1/s of decay rate below MIN_DECAY_RATE


_Parser = OneLineArgumentParser


def _positive(name: str):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"{name} must be a positive finite number, got {text!r}")
        return v

    return parse


def _non_negative(name: str):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not (math.isfinite(v) and v >= 0):
            raise argparse.ArgumentTypeError(f"{name} must be a finite number >= 0, got {text!r}")
        return v

    return parse


def build_parser() -> argparse.ArgumentParser:
    d = DesignWeights()
    p = _Parser(prog="altitude-lqg design", description="LQG/LTR altitude design, robustness report, gains file.")
    p.add_argument("--plant", metavar="FILE", help="plant file (config/plant.yaml layout; default: packaged Table 1)")
    f = FUSED_WEIGHTS
    for flag, conv, name, what in (
        ("--q-z", _positive, "q_z", "LQR weight on z"),
        ("--q-v", _non_negative, "q_v", "LQR weight on z'"),
        ("--q-t", _non_negative, "q_t", "LQR weight on T"),
        ("--q-i", _positive, "q_i", "LQR weight on x_I"),
        ("--r", _positive, "r", "LQR input weight R"),
        ("--mu", _positive, "mu", "LTR parameter mu"),
        ("--rn0", _positive, "rn0", "observer Rn0"),
    ):
        p.add_argument(
            flag,
            type=conv(flag),
            default=None,
            help=f"{what} (default {getattr(d, name):g}; with --fused {getattr(f, name):g})",
        )
    p.add_argument("--rate", type=_positive("--rate"), default=DEFAULT_RATE_HZ, help="controller rate [Hz]")
    p.add_argument(
        "--command-rate-hz",
        type=_positive("--command-rate-hz"),
        default=None,
        metavar="HZ",
        help="also analyse the flown loops with the command held at this rate (the PX4 bridge's rate_hz), <= --rate",
    )
    p.add_argument(
        "--ref-time-constant",
        type=_non_negative("--ref-time-constant"),
        default=None,
        help="reference prefilter time constant [s] (default 0 = error feed-forward; --search picks one)",
    )
    p.add_argument(
        "--fused",
        action="store_true",
        help="the default design for the fused estimator (FUSED_WEIGHTS) instead of the paper's weights",
    )
    p.add_argument(
        "--fused-search",
        action="store_true",
        help="grid search for the fused estimator: bounds, flown-loop margins, noise, settling; Pareto figure",
    )
    p.add_argument(
        "--no-gusts",
        action="store_true",
        help="with --fused: skip the per-source-set gust peak and calm command std (about 1 min of flights)",
    )
    p.add_argument(
        "--trade-off",
        action="store_true",
        help="with --fused: the gust peak against the calm command std along adaptation_threshold (every source "
        "fused and the barometer alone; about 10 min of flights), and fused_trade_off.png",
    )
    p.add_argument(
        "--gust-sets",
        default=",".join(fused_gusts.SOURCE_SETS),
        help="with --fused: the source sets flown for the gust and calm figures (default every one: "
        + ", ".join(fused_gusts.SOURCE_SETS) + ")",
    )
    p.add_argument("--search", action="store_true", help="search weights maximising the sampled-loop margins")
    p.add_argument(
        "--search-points",
        type=int,
        default=3,
        help="grid points per searched weight (default 3; 2 is a quick check)",
    )
    p.add_argument("--out", metavar="DIR", default="design_out", help="output directory (default design_out)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the report")
    p.add_argument("--no-figures", action="store_true", help="do not write the PNG figures")
    return p


# ---------------------------------------------------------------------------------------------------
# Time domain
# ---------------------------------------------------------------------------------------------------


def tracking(gains: DigitalGains, box: PlantBox, ref_time_constant_s: float) -> tuple[StepMetrics, StepMetrics]:
    """Noise-free 1 m step metrics (nominal plant, worst of the 16 corners) of the design loop."""
    plants = [box.nominal, *box.corners()]
    t, z, u = ideal_step(gains, plants, ref_time_constant_s, duration_s=STEP_DURATION_S, **STEP)
    nominal = step_metrics(t, z[:1], u[:1], STEP["t_step"], STEP["z_before"], STEP["z_after"])
    corners = step_metrics(t, z[1:], u[1:], STEP["t_step"], STEP["z_before"], STEP["z_after"])
    return nominal, corners


def noisy_step(gains: DigitalGains, seed: int = 1) -> StepMetrics:
    """The flown loop: nominal plant, barometer (50 Hz, 5 cm) observer and noise, process noise (as Fig. 9)."""
    res = simulate(
        gains.plant,
        gains,
        STEP_DURATION_S,
        step_reference(STEP["t_step"], STEP["z_before"], STEP["z_after"]),
        sensor=DEFAULT_SENSORS["pressure"],
        seed=seed,
        z0_m=STEP["z_before"],
        process_noise_n=NOISY_PROCESS_NOISE_N,
    )
    return step_metrics(res.t, res.z, res.u, STEP["t_step"], STEP["z_before"], STEP["z_after"])


def choose_prefilter(gains: DigitalGains, box: PlantBox) -> tuple[float, list[dict]]:
    """Prefilter time constant for the best tracking: shortest worst-case settling among the candidates
    meeting the paper's overshoot figures (nominal <= 5 %, corners <= 20 %), else the least overshoot."""
    rows = []
    for tc in PREFILTER_CANDIDATES_S:
        nom, cor = tracking(gains, box, tc)
        rows.append({"ref_time_constant_s": tc, "nominal": nom.as_dict(), "corners": cor.as_dict()})
    ok = [
        r
        for r in rows
        if r["nominal"]["overshoot_pct"] <= TRACKING_GOAL["nominal_overshoot_pct"]
        and r["corners"]["overshoot_pct"] <= TRACKING_GOAL["corner_overshoot_pct"]
    ]
    if ok:
        best = min(
            ok, key=lambda r: (max(r["nominal"]["settling_s"], r["corners"]["settling_s"]), r["ref_time_constant_s"])
        )
    else:
        best = min(rows, key=lambda r: (r["corners"]["overshoot_pct"], r["nominal"]["overshoot_pct"]))
    return float(best["ref_time_constant_s"]), rows


# ---------------------------------------------------------------------------------------------------
# Search
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SearchResult:
    """Best weights found; dc_cap_19_db: 20 log10 1/m at the lowest frequency, the most any integrating
    design can reach on (19); at_range_edge: weights that ended on a bound of SEARCH_SPACE."""

    at_range_edge: list[str]
    slowest_decay_rate: float  # [1/s] slowest sampled closed-loop mode over nominal + 16 corners
    dc_cap_19_db: float
    weights: DesignWeights
    worst_margin_db: float
    margins_db: dict[str, float]
    all_met: bool
    evaluations: int
    seconds: float
    ranges: dict[str, tuple[float, float]]


def _weights_from(theta: np.ndarray, base: DesignWeights) -> DesignWeights:
    values = {}
    for (name, (lo, hi)), x in zip(SEARCH_SPACE.items(), theta, strict=True):
        values[name] = 10.0 ** float(np.clip(x, lo, hi))
    return dataclasses.replace(base, **values)


def search(box: PlantBox, rate_hz: float, base: DesignWeights, points: int = 3) -> SearchResult:
    """Weights maximising the worst-case margin of the four bounds on the sampled loop (see module doc)."""
    start = time.perf_counter()
    dt = 1.0 / rate_hz
    w = frequency_grid("sampled", dt, n=SEARCH_N_W)
    inv_m = inverse_uncertainty(box, w, dt)  # depends only on the box and the rate
    zoh = [(lambda s: (np.asarray(s.A), np.asarray(s.B)))(zoh_plant_ss(p, dt)) for p in [box.nominal, *box.corners()]]
    count = 0

    def margins_of(theta: np.ndarray) -> dict[str, float] | None:
        nonlocal count
        count += 1
        try:
            gains = digital_gains(design_continuous(box.nominal, _weights_from(theta, base)), rate_hz)
            loop = response(sampled_loop(gains), w)
        except (UserError, ValueError, np.linalg.LinAlgError, ArithmeticError):
            return None  # no stabilising Riccati solution or a non-integrating design: not a candidate
        if not np.all(np.isfinite(loop)):
            return None
        out = {k: b.margin_db for k, b in evaluate_bounds(w, loop, inv_m).items()}
        out["decay_rate"] = sampled_closed_loop_decay_rate(gains, zoh)
        return out

    def cost(theta: np.ndarray) -> float:
        m = margins_of(theta)
        if m is None:
            return 1e3
        # the worst margin decides; the second worst breaks ties, because (19) caps the worst margin of
        # every integrating design at DC (T(0) = 1, so its margin there is 1/m(0), whatever the weights).
        # Designs whose slowest closed-loop mode (nominal or a corner) decays slower than the paper's
        # 6 s to steady hover are penalised: the bounds alone favour a near-dead integrator.
        first, second = sorted(m[b] for b in BOUND_NAMES)[:2]
        penalty = max(0.0, MIN_DECAY_RATE - m["decay_rate"]) * DECAY_PENALTY_DB
        return -(first + TIE_BREAK * second) + penalty

    axes = [np.linspace(lo, hi, max(points, 2)) for lo, hi in SEARCH_SPACE.values()]
    scored = [(cost(np.array(th)), np.array(th)) for th in itertools.product(*axes)]
    scored.sort(key=lambda s: s[0])
    best_cost, best_theta = scored[0]
    span = np.array([hi - lo for lo, hi in SEARCH_SPACE.values()])
    for _c, theta0 in scored[:3]:
        simplex = np.vstack([theta0, theta0 + np.diag(span / (2 * max(points, 2)))])
        res = scipy.optimize.minimize(
            cost,
            theta0,
            method="Nelder-Mead",
            options={"initial_simplex": simplex, "maxfev": 50 * points, "xatol": 1e-3, "fatol": 1e-3},
        )
        if res.fun < best_cost:
            best_cost, best_theta = float(res.fun), res.x
    lo = np.array([lo for lo, _ in SEARCH_SPACE.values()])
    hi = np.array([hi for _, hi in SEARCH_SPACE.values()])
    best_theta = np.clip(best_theta, lo, hi)
    margins = margins_of(best_theta) or {}
    decay = margins.pop("decay_rate", -math.inf)
    worst = min(margins.values()) if margins else -math.inf
    edge = [
        name
        for (name, (lo_, hi_)), x in zip(SEARCH_SPACE.items(), best_theta, strict=True)
        if min(x - lo_, hi_ - x) < 1e-3
    ]
    return SearchResult(
        at_range_edge=edge,
        slowest_decay_rate=decay,
        dc_cap_19_db=float(20 * np.log10(inv_m[0])),
        weights=_weights_from(best_theta, base),
        worst_margin_db=worst,
        margins_db=margins,
        all_met=bool(worst > 0),
        evaluations=count,
        seconds=time.perf_counter() - start,
        ranges={k: (10**lo_, 10**hi_) for k, (lo_, hi_) in SEARCH_SPACE.items()},
    )


# ---------------------------------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------------------------------


_clean = json_safe


def build_report(
    gains: DigitalGains, box: PlantBox, robust: RobustnessReport, command_rate_hz: float | None = None
) -> dict:
    """The --json object (before cleaning): gains, bounds, margins, multirate loops, time-domain figures."""
    multirate = {}
    observers = {}
    for name, spec in DEFAULT_SENSORS.items():
        from altitude_lqg.synthesis.design import observer_gain

        obs = observer_gain(
            design_continuous(gains.plant, gains.weights), spec.period_s, spec.noise_std_m, spec.input_noise_scale
        )
        observers[name] = {
            "l": list(obs.l),
            "period_s": spec.period_s,
            "noise_std_m": spec.noise_std_m,
            "input_noise_scale": spec.input_noise_scale,
        }
        integrate = DEFAULT_INTEGRATE_ESTIMATE.get(name, False)
        try:
            flown = analyse_multirate(gains, box, name, spec.rate_hz, obs, spec.latency_s, integrate)
            multirate[name] = flown.as_dict()
        except ValueError as exc:
            multirate[name] = {"error": str(exc)}
            continue
        if command_rate_hz is not None:
            held = analyse_command_rate(gains, box, name, spec.rate_hz, obs, spec.latency_s, integrate, command_rate_hz)
            cost = multirate[name]["phase_margin_deg"] - held.phase_margin_deg
            multirate[name]["at_command_rate"] = {**held.as_dict(), "phase_margin_cost_deg": cost}
    nominal, corners = tracking(gains, box, gains.ref_time_constant_s)
    noisy = noisy_step(gains)
    return {
        "plant": {**gains.plant.as_dict(), "g": gains.plant.g},
        "weights": dataclasses.asdict(gains.weights),
        "rate_hz": gains.rate_hz,
        "command_rate_hz": command_rate_hz,
        "K": list(gains.k_continuous),
        "Kf": list(gains.kf_continuous),
        "Kd": list(gains.kd),
        "L": list(gains.observer_every_tick.l),
        "phi": gains.phi.tolist(),
        "gamma": list(gains.gamma),
        "u_trim": gains.u_trim,
        "hover_thrust_n": gains.hover_thrust_n,
        "thrust_max_n": gains.thrust_max_n,
        "anti_windup_gain": gains.anti_windup_gain,
        "ref_time_constant_s": gains.ref_time_constant_s,
        "observers": observers,
        "bounds": robust.bounds_dict(),
        "all_bounds_met": {
            "continuous": all(b.passed for b in robust.continuous.bounds.values()),
            "sampled": all(b.passed for b in robust.sampled.bounds.values()),
        },
        "worst_margin_db": {"continuous": robust.continuous.worst_margin_db, "sampled": robust.sampled.worst_margin_db},
        "margins": {"continuous": robust.continuous.margins.as_dict(), "sampled": robust.sampled.margins.as_dict()},
        "corners_stable": {
            "continuous": robust.continuous.corners_stable,
            "sampled": robust.sampled.corners_stable,
            "worst_pole_continuous_real": robust.continuous.worst_corner_pole,
            "worst_pole_sampled_abs": robust.sampled.worst_corner_pole,
        },
        "multirate": multirate,
        "time_domain": {
            "step": dict(STEP, duration_s=STEP_DURATION_S, settle_band="5 % of the step"),
            "nominal_step": nominal.as_dict(),
            "corners_step": corners.as_dict(),
            "noisy_step": {
                **noisy.as_dict(),
                "sensor": "pressure",
                "process_noise_n": NOISY_PROCESS_NOISE_N,
            },
        },
    }


def _fmt(v: float | None, unit: str = "") -> str:
    """Two decimals; infinities by name; None (a non-finite number after JSON cleaning) as 'n/a'."""
    if v is None:
        return "n/a"
    return "inf" if v == math.inf else "-inf" if v == -math.inf else f"{v:.2f}{unit}"


def _command_rate_line(held: dict, rate_hz: float) -> str:
    """One source's loop with the bridge's hold: worst over the bridge's phase, and the phase margin it costs."""
    head = f"    at {held['command_rate_hz']:g} Hz commands (held; worst of {held['offsets']} bridge phases): "
    best = f"best phase PM {_fmt(held['best_phase_margin_deg'])} deg"
    if held["phase_margin_deg"] in (None, -math.inf):
        return head + f"UNSTABLE at some phase, nominal plant ({best})"
    return head + (
        f"GM +{_fmt(held['gain_margin_upper_db'])}/{_fmt(held['gain_margin_lower_db'])} dB, "
        f"PM {_fmt(held['phase_margin_deg'])} deg ({best}), "
        f"16 corners {'stable' if held['corners_stable'] else 'UNSTABLE'}; "
        f"costs {_fmt(held['phase_margin_cost_deg'])} deg of phase margin vs {rate_hz:g} Hz"
    )


def _multirate_lines(rep: dict) -> list[str]:
    lines = ["flown multirate loops (observer corrected at the sensor rate, with latency; * integrates z_hat):"]
    for name, mr in rep["multirate"].items():
        if "error" in mr:
            lines.append(f"  {name}: {mr['error']}")
            continue
        label = name + ("*" if mr["integrate_estimate"] else "")
        lines.append(
            f"  {label:<9} GM +{_fmt(mr['gain_margin_upper_db'])}/{_fmt(mr['gain_margin_lower_db'])} dB, "
            f"PM {_fmt(mr['phase_margin_deg'])} deg, 16 corners {'stable' if mr['corners_stable'] else 'UNSTABLE'}"
        )
        if "at_command_rate" in mr:
            lines.append(_command_rate_line(mr["at_command_rate"], rep["rate_hz"]))
    return lines


def _design_lines(rep: dict, robust: RobustnessReport) -> list[str]:
    """The weights and gains, the paper's four bounds and the margins, continuous and sampled."""
    w = rep["weights"]
    lines = [
        f"LQG/LTR design: q = [{w['q_z']:.4g}, {w['q_v']:.4g}, {w['q_t']:.4g}, {w['q_i']:.4g}], R = {w['r']:.4g}, "
        f"mu = {w['mu']:.4g}, rate {rep['rate_hz']:g} Hz",
        "  K  = [" + ", ".join(f"{v:.4g}" for v in rep["K"]) + "]   (u = -K [z, z', T - m g, x_I], T in N)",
        "  Kf = [" + ", ".join(f"{v:.4g}" for v in rep["Kf"]) + "]",
        "  Kd = [" + ", ".join(f"{v:.4g}" for v in rep["Kd"]) + f"]   ({rep['rate_hz']:g} Hz, flown)",
        f"  u_trim = {rep['u_trim']:.4f}, prefilter {rep['ref_time_constant_s']:g} s",
        "",
        "bound                      continuous          sampled (1 kHz)",
    ]
    if rep["rate_hz"] != 1000.0:
        lines[-1] = lines[-1].replace("(1 kHz)", f"({rep['rate_hz']:g} Hz)")
    labels = {
        "14a": "(14a) |L| > 10/w, w<=1",
        "14b": "(14b) |L| < 20/w, w>=200",
        "15": "(15) |1+L| > -3 dB",
        "19": "(19) |T| < 1/m(w)",
    }
    for name in BOUND_NAMES:
        c, s = robust.continuous.bounds[name], robust.sampled.bounds[name]
        lines.append(
            f"  {labels[name]:<25}{'met' if c.passed else 'FAILS':<6}{_fmt(c.margin_db, ' dB'):>10}   "
            f"{'met' if s.passed else 'FAILS':<6}{_fmt(s.margin_db, ' dB'):>10}"
        )
    lines.append(
        "  (the paper claims q_I = 0.5, mu = 0.01, R = 1e-2 meet all four; margins are worst cases, > 0 = met)"
    )
    for kind in ("continuous", "sampled"):
        m = getattr(robust, kind).margins
        lines.append(
            f"  {kind:<11} GM +{_fmt(m.gain_margin_upper_db)}/{_fmt(m.gain_margin_lower_db)} dB, "
            f"PM {_fmt(m.phase_margin_deg)} deg, "
            f"disk {m.disk_margin:.3f} (+-{m.disk_gain_margin_db:.2f} dB, {m.disk_phase_margin_deg:.1f} deg), "
            f"min|1+L| {m.stability_margin:.3f}; "
            f"16 corners {'stable' if getattr(robust, kind).corners_stable else 'UNSTABLE'}"
        )
    return lines


def _fused_lines(rep: dict) -> list[str]:
    """The loop flown with the fused estimator: margins, per source set the gust and the command noise, the search."""
    lines: list[str] = []
    lines.append(
        f"flown with the fused estimator (steady-state gains, nominal + 16 corners; need PM >= "
        f"{fused_design.MIN_PHASE_MARGIN_DEG:g} deg, GM >= {fused_design.MIN_GAIN_MARGIN_DB:g} dB):"
    )
    for fl in rep["flown_fused"]:
        target = fl.get("command_std_target")
        lines.append(
            f"  {fl['name']:<24} PM {_fmt(fl['phase_margin_deg'])} deg, GM +{_fmt(fl['gain_margin_upper_db'])}/"
            f"{_fmt(fl['gain_margin_lower_db'])} dB, command std {fl['command_std']:.4f}"
            f"{'' if target is None else f' (target {target:g})'}"
            f", slowest mode {_fmt(fl['decay_rate_per_s'])}/s: {'meets' if fl['meets'] else 'FAILS'}"
        )
    for fl in rep.get("flown_fused_at_command_rate", []):
        lines.append(
            f"    {fl['name']:<22} at {fl['command_rate_hz']:g} Hz commands (held, without the latency): PM "
            f"{_fmt(fl['phase_margin_deg'])} deg (unheld {_fmt(fl['phase_margin_deg_without_hold'])}), GM "
            f"+{_fmt(fl['gain_margin_upper_db'])}/{_fmt(fl['gain_margin_lower_db'])} dB"
            f"{'' if fl['stable'] else ', UNSTABLE'}"
        )
    if "fused_trade_off" in rep:
        first = next(iter(rep["fused_trade_off"].values()))
        a, d = first["gust_amplitude_mps"], first["gust_duration_s"]
        lines.append(
            f"flown with the fused estimator per source set (nominal + 16 corners, hover at 10 m, one seed): the "
            f"{a:g} m/s, {d:g} s gust's peak and the calm-hover command std, beside the PX4-style cascade's peak:"
        )
        for name, t in rep["fused_trade_off"].items():
            b = t["baseline_peak_m"]
            lines.append(
                f"  {name:<14} gust peak {100 * t['peak_m']:.1f} cm nominal / {100 * t['corners_peak_max_m']:.1f} cm "
                f"worst corner (cascade {100 * b['pressure']:.1f} cm barometer, {100 * b['slam']:.1f} cm SLAM); "
                f"calm command std {t['calm_command_std']:.4f} / {t['calm_command_std_worst_corner']:.4f}"
            )
    if "fused_trade_off_front" in rep:
        lines.append("along adaptation_threshold (its full 1.5 above; off: the calm setting always), worst corner:")
        for r in rep["fused_trade_off_front"]:
            th = "off" if r["threshold"] is None else f"{r['threshold']:g}"
            lines.append(
                f"  {r['set']:<10} threshold {th:>4}{' (default)' if r['default'] else '':<10} gust peak "
                f"{100 * r['corners_peak_max_m']:.1f} cm (nominal {100 * r['peak_m']:.1f} cm), calm command std "
                f"{r['calm_command_std_worst_corner']:.4f}"
            )
    if "fused_search" in rep:
        fs = rep["fused_search"]
        w2 = fs["chosen"]
        lines.append(
            f"fused search: {len(fs['points'])} designs, chosen q = [{w2['q_z']:g}, {w2['q_v']:g}, {w2['q_t']:g}, "
            f"{w2['q_i']:g}], R = {w2['r']:g} (meets all, each loop's command-noise target, "
            f"fastest slowest mode); Pareto front of {len(fs['pareto'])} designs in fused_pareto.png"
        )
    return lines


def _warning_lines(rep: dict) -> list[str]:
    """Corner plants that some multirate loop leaves unstable."""
    lines: list[str] = []
    unstable = [n for n, mr in rep["multirate"].items() if not mr.get("corners_stable", True)]
    if unstable:
        lines.append(f"  WARNING: with {', '.join(unstable)} some Table 1 corner plant is unstable with this design")
    held = [n for n, mr in rep["multirate"].items() if not mr.get("at_command_rate", {}).get("corners_stable", True)]
    if held:
        lines.append(
            f"  WARNING: with commands held at {rep['command_rate_hz']:g} Hz, the loop with {', '.join(held)} is "
            "unstable on some corner plant (or nominally) at some bridge phase"
        )
    return lines


def _step_lines(rep: dict) -> list[str]:
    """The 1 m step from hover: nominal, the corners' worst, with noise."""
    lines: list[str] = []
    td = rep["time_domain"]
    lines.append("")
    lines.append("1 m step from hover (5 % band):")
    for key, label in (
        ("nominal_step", "nominal, noise-free"),
        ("corners_step", "16 corners, worst"),
        ("noisy_step", "nominal, baro+process noise"),
    ):
        m = td[key]
        lines.append(
            f"  {label:<28} overshoot {m['overshoot_pct']:.1f} %, settling {_fmt(m['settling_s'], ' s')}, "
            f"steady error {m['steady_error_m'] * 100:.1f} cm, saturated {m['saturated_fraction'] * 100:.1f} % of ticks"
        )
    return lines


def _search_lines(rep: dict) -> list[str]:
    """The weight search's verdict and the reference prefilter's choice."""
    lines: list[str] = []
    if "search" in rep:
        s = rep["search"]
        lines.append("")
        verdict = (
            "meets every bound" if s["all_met"] else "NO design in the searched range meets every bound; best trade-off"
        )
        lines.append(
            f"search: {verdict}, worst sampled margin {_fmt(s['worst_margin_db'], ' dB')} "
            f"({s['evaluations']} designs, {s['seconds']:.1f} s)"
        )
        cap, decay, asked = s["dc_cap_19_db"], s["slowest_decay_rate_per_s"], s["min_decay_rate_per_s"]
        lines.append(f"  (19) at DC caps every integrating design at {cap:.2f} dB (T(0) = 1, 1/m(0) from Table 1)")
        lines.append(f"  slowest closed-loop mode (nominal and corners) {_fmt(decay)}/s, >= {asked:g}/s asked")
        if s["at_range_edge"]:
            lines.append(f"  weights on the edge of the searched range: {', '.join(s['at_range_edge'])}")
        tried = ", ".join(f"{r['ref_time_constant_s']:g}" for r in s["prefilter_candidates"])
        lines.append(f"  reference prefilter {rep['ref_time_constant_s']:g} s chosen from [{tried}] s on the 1 m step")
    return lines


def text_report(rep: dict, robust: RobustnessReport) -> str:
    lines = _design_lines(rep, robust)
    lines += ["", *_multirate_lines(rep), "", *_fused_lines(rep), *_warning_lines(rep), *_step_lines(rep)]
    lines += _search_lines(rep)
    if "files" in rep:
        lines.append("")
        lines.append("wrote " + ", ".join(rep["files"]["written"]))
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------
# Entry point
# ---------------------------------------------------------------------------------------------------


def _check_command_rate(command_rate_hz: float | None, rate_hz: float) -> None:
    """--command-rate-hz: at most the controller's rate, and a schedule the lifted analysis can hold."""
    if command_rate_hz is None:
        return
    if command_rate_hz > rate_hz:
        raise UserError(f"--command-rate-hz must be <= --rate ({rate_hz:g} Hz), got {command_rate_hz:g}")
    for spec in DEFAULT_SENSORS.values():
        try:
            lifted_schedule(rate_hz, spec.rate_hz, command_rate_hz)
        except ValueError as exc:
            raise UserError(f"--command-rate-hz: {exc}") from None


def run(args: argparse.Namespace) -> tuple[dict, RobustnessReport]:
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} exists and is not a directory")
    if not MIN_RATE_HZ <= args.rate <= MAX_RATE_HZ:
        raise UserError(f"--rate must be within [{MIN_RATE_HZ:g}, {MAX_RATE_HZ:g}] Hz, got {args.rate:g}")
    _check_command_rate(args.command_rate_hz, args.rate)
    if args.trade_off and not (args.fused or args.fused_search):
        raise UserError("--trade-off needs --fused (it flies the fused estimator)")
    gust_sets: list[str] = []
    if (args.fused or args.fused_search) and not args.no_gusts:
        gust_sets = [x.strip() for x in args.gust_sets.split(",") if x.strip()]
        unknown = [x for x in gust_sets if x not in fused_gusts.SOURCE_SETS]
        if unknown or not gust_sets:
            known = ", ".join(fused_gusts.SOURCE_SETS)
            raise UserError(f"--gust-sets: unknown {', '.join(unknown) or '(none given)'} (any of {known})")
    box = load_plant(args.plant)
    base = FUSED_WEIGHTS if (args.fused or args.fused_search) else DesignWeights()
    names = ("q_z", "q_v", "q_t", "q_i", "r", "mu", "rn0")
    given = {k: getattr(args, k) for k in names if getattr(args, k) is not None}
    weights = dataclasses.replace(base, **given)
    fused_points = None
    if args.fused_search:
        best, fused_points = fused_design.search(box, args.rate, weights)
        if best is None:
            raise UserError("no design in the fused search grid meets the bounds, flown margins and noise target")
        weights = best.weights
    search_info = None
    if args.search:
        if args.search_points < 2 or args.search_points > 8:
            raise UserError(f"--search-points must be 2..8, got {args.search_points}")
        found = search(box, args.rate, weights, args.search_points)
        weights = found.weights
        search_info = found
    gains = digital_gains(design_continuous(box.nominal, weights), args.rate)
    prefilter_rows = None
    if args.ref_time_constant is not None:
        gains = dataclasses.replace(gains, ref_time_constant_s=args.ref_time_constant)
    elif args.search:
        tc, prefilter_rows = choose_prefilter(gains, box)
        gains = dataclasses.replace(gains, ref_time_constant_s=tc)
    robust = analyse(gains, box)
    rep = build_report(gains, box, robust, args.command_rate_hz)
    rep["flown_fused"] = [f.as_dict() for f in fused_design.analyse_flown(gains, box)]
    if args.command_rate_hz is not None:
        held = fused_design.flown_margins_at_command_rate(gains, box, args.command_rate_hz)
        rep["flown_fused_at_command_rate"] = held
    if gust_sets:
        rep["fused_trade_off"] = fused_gusts.design_trade_off(box, gains, gust_sets)
    if args.trade_off:
        rep["fused_trade_off_front"] = fused_gusts.trade_off_front(box, gains)
        if not args.no_figures:
            out.mkdir(parents=True, exist_ok=True)
            fused_gusts.trade_off_figure(rep["fused_trade_off_front"], out / "fused_trade_off.png")
    if fused_points is not None:
        rep["fused_search"] = {
            "chosen": dataclasses.asdict(weights),
            "grid": {k: list(v) for k, v in fused_design.SEARCH_GRID.items()},
            "requirements": {
                "min_phase_margin_deg": fused_design.MIN_PHASE_MARGIN_DEG,
                "min_gain_margin_db": fused_design.MIN_GAIN_MARGIN_DB,
                "max_command_std": fused_design.MAX_COMMAND_STD,
                "command_std_targets": dict(fused_design.COMMAND_STD_TARGETS),
            },
            "points": [p.as_dict() for p in fused_points],
            "pareto": [p.as_dict() for p in fused_design.pareto_front(fused_points)],
        }
    if search_info is not None:
        rep["search"] = {
            "all_met": search_info.all_met,
            "worst_margin_db": search_info.worst_margin_db,
            "margins_db": search_info.margins_db,
            "weights": dataclasses.asdict(search_info.weights),
            "ranges": {k: list(v) for k, v in search_info.ranges.items()},
            "evaluations": search_info.evaluations,
            "at_range_edge": search_info.at_range_edge,
            "dc_cap_19_db": search_info.dc_cap_19_db,
            "slowest_decay_rate_per_s": search_info.slowest_decay_rate,
            "min_decay_rate_per_s": MIN_DECAY_RATE,
            "seconds": search_info.seconds,
            "prefilter_candidates": prefilter_rows,
            "tracking_goal": TRACKING_GOAL,
        }
    try:
        estimator = "fused" if (args.fused or args.fused_search) else "ltr"
        written = [write_gains_file(gains, out / "gains.yaml", estimator)]
        if not args.no_figures:
            from altitude_lqg.evaluation.design_figures import write_figures

            written += write_figures(gains, box, out)
            if fused_points is not None:
                written.append(fused_design.pareto_figure(fused_points, weights, out / "fused_pareto.png"))
    except OSError as exc:
        raise UserError(f"cannot write to {out}: {exc.strerror or exc}") from None
    rep["files"] = {"gains": str(written[0]), "written": [str(p) for p in written]}
    return rep, robust


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
        try:
            rep, robust = run(args)
        except (np.linalg.LinAlgError, ValueError, ArithmeticError) as exc:
            # a Riccati equation without a stabilising solution, or a singular loop: the weights' fault
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise UserError(f"no design for these weights/rate ({first})") from None
    except UserError as exc:
        print(f"altitude-lqg design: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(_clean(rep), allow_nan=False))
    else:
        print(text_report(rep, robust))
    return 0


if __name__ == "__main__":
    sys.exit(main())
