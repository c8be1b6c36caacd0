"""The README's results: one computation (:func:`compute`), one JSON object, Markdown tables rendered from it.

``altitude-lqg report`` (:mod:`altitude_lqg.cli.report`) runs :func:`compute` and writes
``results.json``; the README's results tables are the blocks between ``<!-- results:NAME -->`` and
``<!-- /results:NAME -->`` and are replaced by :func:`render` of that JSON, so a number in those
tables is a number this module measured. ``test/test_report.py`` checks that the README equals the
render of the committed JSON and that a CI-sized run reproduces its deterministic figures.

Sections (all seeds fixed, so every figure is deterministic for a given code version):

* design: the paper's weights (gains, bounds (14a, 14b, 15, 19) on the continuous and the sampled
  loop, margins, corner stability, the noise-free 1 m step) and ``design --search`` (its weights,
  margins and prefilter), through :mod:`altitude_lqg.cli.design`'s own functions;
* closed loop: the Monte Carlo of :func:`altitude_lqg.evaluation.ltr_loop.monte_carlo` (16 corners + 1000
  draws, both controllers, barometer), run whole in every size;
* steps: figures that depend on one noise realisation as mean, standard deviation, min and max over
  ``step_seeds`` seeds (the design's noisy 1 m step, the evaluation's 1 m and 5 m steps);
* identification: flights of plants drawn from the Table 1 box (closed loop on the barometer, as
  ``benchmarks/bench_identify.py``), written as rosbag2 bags and identified from each source as
  ``identify`` does (``load_flight`` + ``fit_flight``);
* gusts: all 9 gust cases of :func:`altitude_lqg.evaluation.ltr_loop.gust_rejection` for both controllers,
  and the Dryden turbulence rows;
* fused: the fused estimator with the flight controller and its default design (``FUSED_WEIGHTS``):
  the design loop's bounds, every flown loop's margins on the corners, and the Monte Carlo of
  :mod:`altitude_lqg.evaluation.fused_loop` on the 16 corners (take-off, hover, 1 m step, landing) for each
  reference and source set, against the targets of the fused-estimator and command-quality issues.

No rclpy here; the ROS-over-DDS figures (nodes, demo) are asserted by their own tests.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from altitude_lqg.analysis.robustness import BOUND_NAMES, analyse
from altitude_lqg.cli import design as design_cli
from altitude_lqg.evaluation.fused_loop import FusedScenario
from altitude_lqg.evaluation.ltr_loop import (
    CONTROLLERS,
    StepScenario,
    gust_rejection,
    monte_carlo,
    nominal_steps,
    turbulence_rejection,
)
from altitude_lqg.identification.identify import fit_flight, load_flight
from altitude_lqg.plant.model import PlantBox, load_plant
from altitude_lqg.plant.sensors import DEFAULT_SENSORS, ONBOARD_SOURCES
from altitude_lqg.synthesis.design import DesignWeights, design, design_continuous, digital_gains

SCHEMA = 1
SECTIONS = ("design", "closed-loop", "steps", "identification", "gusts", "fused", "fused-gusts", "flight")
FIGURE_DIR = "figures"  # beside the results (docs/figures): the pictures the report draws
FLIGHT_FIGURE = "flight.png"  # the README's picture, drawn by the flight section


@dataclass(frozen=True)
class ReportSize:
    """How much to run; ``full`` is what the README shows, ``ci`` what the test suite re-runs."""

    name: str
    draws: int = 1000  # random Monte Carlo draws besides the 16 corners
    step_seeds: int = 10
    id_flights: int = 10
    id_duration_s: float = 60.0
    search_points: int = 3
    turbulence_realisations: int = 20
    fused_draws: int = 1000  # the fused cases' random draws besides the corners (0: the corners only)
    gust_seeds: int = 5  # noise seeds of the fused default's gust grid (figures: means over them)
    seed: int = 0
    # the fused corner table flown alone (`evaluate --draws 0`'s run); else taken from the flight with the draws,
    # whose take-off hold couples a batch's vehicles a little (figures within ~1e-4)
    corners_alone: bool = True


SIZES = {
    "full": ReportSize("full"),
    # the Monte Carlo, the design and the gusts are the README's own runs; fewer noise seeds and flights
    "ci": ReportSize(
        "ci",
        step_seeds=4,
        id_flights=3,
        search_points=2,
        turbulence_realisations=5,
        fused_draws=40,
        gust_seeds=1,
        corners_alone=False,
    ),
}


def _clean(obj: object) -> object:
    """JSON-safe copy with floats rounded to 6 significant digits (the JSON is committed and diffed)."""
    cleaned = design_cli._clean(obj)
    return _round(cleaned)


def _round(obj: object) -> object:
    if isinstance(obj, dict):
        return {k: _round(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_round(v) for v in obj]
    if isinstance(obj, float):
        return float(f"{obj:.6g}")
    return obj


def spread(values: Sequence[float]) -> dict[str, float | int]:
    """Mean, sample standard deviation, min and max of one figure over noise seeds."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"n": 0, "mean": math.nan, "std": math.nan, "min": math.nan, "max": math.nan}
    return {
        "n": int(v.size),
        "mean": float(v.mean()),
        "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
        "min": float(v.min()),
        "max": float(v.max()),
    }


# --- computation ------------------------------------------------------------------------------------


def design_section(box: PlantBox, size: ReportSize) -> dict:
    """The paper's design (as ``design``) and the searched one (as ``design --search``)."""
    gains = design(box.nominal)
    robust = analyse(gains, box)
    rep = design_cli.build_report(gains, box, robust)
    keep = ("weights", "K", "Kf", "Kd", "bounds", "all_bounds_met", "worst_margin_db", "margins", "corners_stable")
    out = {k: rep[k] for k in keep}
    out["multirate_corners_stable"] = {k: v.get("corners_stable") for k, v in rep["multirate"].items()}
    out["nominal_step"] = rep["time_domain"]["nominal_step"]
    found = design_cli.search(box, gains.rate_hz, DesignWeights(), size.search_points)
    sgains = digital_gains(design_continuous(box.nominal, found.weights), gains.rate_hz)
    tc, _rows = design_cli.choose_prefilter(sgains, box)
    sgains = dataclasses.replace(sgains, ref_time_constant_s=tc)
    srobust = analyse(sgains, box)
    nominal, corners = design_cli.tracking(sgains, box, tc)
    raw_nominal, raw_corners = design_cli.tracking(sgains, box, 0.0)
    out["search"] = {
        "points": size.search_points,
        "weights": dataclasses.asdict(found.weights),
        "all_met": found.all_met,
        "worst_margin_db": srobust.sampled.worst_margin_db,
        "margins_db": {k: srobust.sampled.bounds[k].margin_db for k in BOUND_NAMES},
        "dc_cap_19_db": found.dc_cap_19_db,
        "at_range_edge": found.at_range_edge,
        "ref_time_constant_s": tc,
        "nominal_overshoot_pct": nominal.overshoot_pct,
        "corners_overshoot_pct": corners.overshoot_pct,
        "no_prefilter_nominal_overshoot_pct": raw_nominal.overshoot_pct,
        "no_prefilter_corners_overshoot_pct": raw_corners.overshoot_pct,
    }
    return out


def closed_loop_section(box: PlantBox, size: ReportSize) -> dict:
    gains = design(box.nominal)
    sensor = DEFAULT_SENSORS["pressure"]
    out: dict = {"sensor": "pressure", "seed": size.seed}
    for kind in CONTROLLERS:
        mc = monte_carlo(box, gains, kind, sensor, size.draws, size.seed, StepScenario(), keep_trajectories=0)
        out[kind] = mc.summary
    return out


def steps_section(box: PlantBox, size: ReportSize) -> dict:
    """Noise-dependent step figures over seeds 1..step_seeds (seed 0 is the Monte Carlo's)."""
    gains = design(box.nominal)
    seeds = list(range(1, size.step_seeds + 1))
    design_step = [design_cli.noisy_step(gains, seed=s) for s in seeds]
    evaluated = [nominal_steps(box.nominal, gains, DEFAULT_SENSORS["pressure"], s)[0] for s in seeds]
    out: dict = {
        "seeds": seeds,
        "design_1m": {
            "overshoot_pct": spread([m.overshoot_pct for m in design_step]),
            "steady_error_m": spread([m.steady_error_m for m in design_step]),
        },
    }
    for name in ("step_1m", "step_5m"):
        out[name] = {
            kind: {
                key: spread([row[name][kind][key] for row in evaluated])
                for key in ("overshoot", "rise_time_s", "settling_time_s", "hover_rms_m")
            }
            for kind in CONTROLLERS
        }
    return out


def identification_section(box: PlantBox, size: ReportSize) -> dict:
    """Errors of ``identify`` against the truth on flights of plants drawn from the box."""
    from altitude_lqg.testing.synthetic_bags import simulate_flights, write_flight_bag

    plants = box.sample(np.random.default_rng(size.seed), size.id_flights)
    flights = simulate_flights(plants, size.id_duration_s, "pressure", seed=size.seed)
    out: dict = {"flights": size.id_flights, "duration_s": size.id_duration_s, "flown_on": "pressure"}
    with tempfile.TemporaryDirectory() as tmp:
        bags = []
        for i, f in enumerate(flights):
            path = Path(tmp) / f"flight_{i:02d}"
            write_flight_bag(path, f, "sqlite3")
            bags.append(path)
        for source in ONBOARD_SOURCES:
            rows = []
            for bag, p in zip(bags, plants, strict=True):
                fit = fit_flight(load_flight(bag, source), box.nominal.m, prior=box.nominal)
                lo, hi = fit.tau.ci95
                rows.append(
                    {
                        "tau": abs(fit.tau.value / p.tau - 1),
                        "tmax_over_m": abs(fit.tmax_over_m.value / (p.tmax / p.m) - 1),
                        "zeta_over_m": abs(fit.zeta_over_m.value / (p.zeta / p.m) - 1),
                        "tau_ci_holds": bool(lo <= p.tau <= hi),
                        "tau_flagged": bool(fit.tau_poorly_determined),
                        "zeta_flagged": bool(fit.zeta_poorly_determined),
                    }
                )
            out[source] = {
                "tmax_over_m_error_max": max(r["tmax_over_m"] for r in rows),
                "zeta_over_m_error_max": max(r["zeta_over_m"] for r in rows),
                "tau_error_median": float(np.median([r["tau"] for r in rows])),
                "tau_error_max": max(r["tau"] for r in rows),
                "tau_ci_holds": sum(r["tau_ci_holds"] for r in rows),
                "tau_flagged": sum(r["tau_flagged"] for r in rows),
                "zeta_flagged": sum(r["zeta_flagged"] for r in rows),
            }
    return out


def gusts_section(box: PlantBox, size: ReportSize) -> dict:
    gains = design(box.nominal)
    sensor = DEFAULT_SENSORS["pressure"]
    rows, _traces = gust_rejection(box, gains, sensor, size.seed)
    turbulence = turbulence_rejection(box.nominal, gains, sensor, size.seed, realisations=size.turbulence_realisations)
    return {"gusts": rows, "turbulence": turbulence, "turbulence_realisations": size.turbulence_realisations}


# (label, sources present, height reference) of the fused Monte Carlo rows
FUSED_CASES: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("GPS reference, barometer and SLAM fused", ("pressure", "gps", "slam"), "gps"),
    ("barometer reference, all fused", ("pressure", "gps", "slam"), "pressure"),
    ("SLAM reference, all fused", ("pressure", "gps", "slam"), "slam"),
    ("barometer alone", ("pressure",), "pressure"),
    ("SLAM alone", ("slam",), "slam"),
    ("GPS alone", ("gps",), "gps"),
    ("GPS reference, barometer fused", ("pressure", "gps"), "gps"),  # issue 10's third noise case
)


def fused_section(box: PlantBox, size: ReportSize) -> dict:
    """The fused default design and its flights: the 16 corners (the same in every size) and, with
    ``size.fused_draws``, the corners and that many random draws flown together."""
    from altitude_lqg.evaluation.design_search import analyse_flown
    from altitude_lqg.evaluation.fused_loop import STEPS_5M, hover_monte_carlo
    from altitude_lqg.evaluation.fused_loop import monte_carlo as fused_monte_carlo
    from altitude_lqg.synthesis.design import FUSED_WEIGHTS

    gains = design(box.nominal, FUSED_WEIGHTS)
    robust = analyse(gains, box)
    out: dict = {
        "weights": dataclasses.asdict(FUSED_WEIGHTS),
        "kd": [float(k) for k in gains.kd],
        "bounds_db": {
            kind: {n: getattr(robust, kind).bounds[n].margin_db for n in BOUND_NAMES}
            for kind in ("continuous", "sampled")
        },
        "flown": [f.as_dict() for f in analyse_flown(gains, box)],
        "monte_carlo": [],
        "seed": size.seed,
    }
    if size.fused_draws:
        out["monte_carlo_draws"] = []
    for label, sources, reference in FUSED_CASES:
        case = {"case": label, "sources": list(sources), "reference": reference}
        # the corners alone, then with the draws as `evaluate` flies them (fused_monte_carlo)
        if size.corners_alone or not size.fused_draws:
            r = fused_monte_carlo(box, gains, sources, reference, 0, size.seed)
            out["monte_carlo"].append({**case, **r["corners"]})
        if size.fused_draws:
            r = fused_monte_carlo(box, gains, sources, reference, size.fused_draws, size.seed, batch_size=512)
            out["monte_carlo_draws"].append({**case, **r["summary"]})
            if not size.corners_alone:
                out["monte_carlo"].append({**case, **r["corners"]})
        out["scenario"] = r["scenario"]
    if size.fused_draws:
        # issue 10's 5 m steps (every source fused, the node's default reference) and issue 9's GPS targets,
        # which are over a minute of hover: GPS the reference with every source fused, and GPS alone
        steps = fused_monte_carlo(
            box, gains, ONBOARD_SOURCES, "pressure", size.fused_draws, size.seed, STEPS_5M, batch_size=512
        )
        reference = hover_monte_carlo(box, gains, ONBOARD_SOURCES, "gps", size.fused_draws, size.seed)
        alone = hover_monte_carlo(box, gains, ("gps",), "gps", size.fused_draws, size.seed)
        for key, r in (("steps_5m", steps), ("gps_reference_minute", reference), ("gps_alone_minute", alone)):
            out[key] = {"corners": r["corners"], "all": r["summary"], "scenario": r["scenario"]}
    return out


def flight_section(box: PlantBox, size: ReportSize, figures_dir: Path | None = None) -> dict:
    """The demo's flight (take-off, hover, 5 m step, two switches of the height reference; `scripts/demo.sh`
    flies it over ROS) flown offline by the shipped default on the nominal plant, every source fused, the
    barometer the first reference; its figures as the demo's summary computes them, and the demo's
    `flight.png` drawn from it (the README's picture; the figures ride in its PNG metadata)."""
    from altitude_lqg.demo.figures import plot
    from altitude_lqg.demo.flight_log import FlightData, FlightLog, Series, analyse
    from altitude_lqg.demo.run import make_scenario
    from altitude_lqg.sim.closed_loop import simulate_fused
    from altitude_lqg.synthesis.design import FUSED_WEIGHTS

    sc = make_scenario("pressure", short=False)
    gains = design(box.nominal, FUSED_WEIGHTS)
    res = simulate_fused(
        box.nominal, gains, sc.end_s, sc.setpoint, sources=ONBOARD_SOURCES, reference=sc.first_source,
        seed=size.seed, reference_switches=sc.switches, record_every=10,
    )
    t = res.t
    active = [sc.first_source] + [src for _, src in sc.switches]
    data = FlightData(
        truth=Series(t, res.z[0]), truth_v=Series(t, res.v[0]), estimate=Series(t, res.z_hat[0]),
        thrust=Series(t, res.u[0]), setpoint=Series(t, res.r), source_t=np.array([0.0] + [s for s, _ in sc.switches]),
        source=active, reference=Series(t, res.extra["r_traj"][0]) if res.extra else Series(t, res.r),
    )
    # the switch calls and the node's rates are what the demo saw live over ROS: not flown here
    figures = {k: v for k, v in analyse(data, sc, FlightLog()).items() if k not in ("switches", "controller_rate")}
    out = {"estimator": "fused", "sources": list(ONBOARD_SOURCES), "seed": size.seed}
    out |= {"scenario": dataclasses.asdict(sc), "figures": figures}
    if figures_dir is not None:
        figures_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp:
            meta = {"Title": "altitude_lqg: the demo's flight, the shipped default", "Description": _figure_key(out)}
            drawn = {p.name: p for p in plot(data, sc, Path(tmp), metadata=meta)}
            (figures_dir / FLIGHT_FIGURE).write_bytes(drawn[FLIGHT_FIGURE].read_bytes())
    return out


def _figure_key(section: dict) -> str:
    """What the figure shows, as text in its PNG metadata: the section's figures, rounded as the JSON holds them
    (a test compares the committed PNG's with the committed JSON)."""
    import json

    return json.dumps(_clean(section["figures"]), sort_keys=True)


# the fused default's source sets in the gust table (fused_gusts.SOURCE_SETS): every source, each alone, GPS with
# the barometer
GUST_SETS = ("all", "barometer", "slam", "gps+barometer", "gps", "px4")


def fused_gusts_section(box: PlantBox, size: ReportSize) -> dict:
    """The shipped default through the gust grid and Dryden turbulence per source set, beside the PX4-style
    cascade (``evaluate``'s disturbance section); ``seed0``: the first seed's own figures (the CI size
    reproduces them exactly)."""
    from altitude_lqg.evaluation.gusts import gust_report
    from altitude_lqg.synthesis.design import FUSED_WEIGHTS

    gains = design(box.nominal, FUSED_WEIGHTS)
    seeds = range(size.seed, size.seed + size.gust_seeds)
    out: dict = {"seeds": list(seeds), "sets": {}}
    for name in GUST_SETS:
        rep = gust_report(box, gains, name, seeds, keep_seed0=True)
        out["sets"][name] = rep
    return out


SECTION_FUNCTIONS: dict[str, Callable[[PlantBox, ReportSize], dict]] = {
    "design": design_section,
    "closed-loop": closed_loop_section,
    "steps": steps_section,
    "identification": identification_section,
    "gusts": gusts_section,
    "fused": fused_section,
    "fused-gusts": fused_gusts_section,
    "flight": flight_section,
}


def compute(
    size: ReportSize | str = "full",
    sections: Sequence[str] = SECTIONS,
    progress: Callable[[str], None] | None = None,
    figures_dir: Path | None = None,
) -> dict:
    """Run the chosen sections; returns the JSON-ready object (floats rounded to 6 digits). The flight section
    draws its figures into ``figures_dir`` (none if None)."""
    sz = SIZES[size] if isinstance(size, str) else size
    box = load_plant()
    data: dict = {"schema": SCHEMA, "size": dataclasses.asdict(sz)}
    for name in sections:
        if progress:
            progress(name)
        data[name] = flight_section(box, sz, figures_dir) if name == "flight" else SECTION_FUNCTIONS[name](box, sz)
    return _clean(data)  # type: ignore[return-value]


# --- rendering --------------------------------------------------------------------------------------


def _v(x: float | None, fmt: str, scale: float = 1.0) -> str:
    return "n/a" if x is None else format(x * scale, fmt)


def _g(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.4g}"


def _vec(v: Sequence[float]) -> str:
    return "[" + ", ".join(_g(x) for x in v) + "]"


def _db(x: float | None) -> str:
    return "n/a" if x is None else f"{x:+.2f} dB"


def _ms(s: dict, scale: float, unit: str, digits: int = 1) -> str:
    """mean +- std (min-max) of a spread."""
    if not s["n"]:
        return "n/a"
    f = f".{digits}f"
    return (
        f"{s['mean'] * scale:{f}} +- {s['std'] * scale:{f}}{unit} "
        f"({s['min'] * scale:{f}} to {s['max'] * scale:{f}})"
    )


BOUND_LABELS = {
    "14a": "(14a) \\|L\\| > 10/w, w <= 1 rad/s",
    "14b": "(14b) \\|L\\| < 20/w, w >= 200 rad/s",
    "15": "(15) \\|1 + L\\| > -3 dB",
    "19": "(19) \\|T\\| < 1/m(w), 16 corners",
}


def render_design(d: dict) -> str:
    w = d["weights"]
    lines = [
        f"The paper's weights (q_I = {_g(w['q_i'])}, mu = {_g(w['mu'])}, R = {_g(w['r'])}) give K = {_vec(d['K'])}",
        f"(u = -K [z, z', T - m g, x_I], T in N), Kf = {_vec(d['Kf'])}, and flown at 1 kHz",
        f"Kd = {_vec(d['Kd'])}. The paper states they meet every bound:",
        "",
        "| bound | paper | continuous loop | 1 kHz sampled-data loop |",
        "|---|---|---|---|",
    ]
    for name in BOUND_NAMES:
        cells = []
        for kind in ("continuous", "sampled"):
            b = d["bounds"][name][kind]
            cell = f"met, {_db(b['margin_db'])}" if b["passed"] else f"**fails, {_db(b['margin_db'])}**"
            if not b["passed"] and b["worst_w_rad_s"] is not None:
                cell += f" (at {b['worst_w_rad_s']:.0f} rad/s)"
            cells.append(cell)
        lines.append(f"| {BOUND_LABELS[name]} | met | {cells[0]} | {cells[1]} |")
    m = d["margins"]["sampled"]
    cs = d["corners_stable"]
    mr = d["multirate_corners_stable"]
    lines += [
        "",
        f"Margins of that design (sampled loop): gain +{_v(m['gain_margin_upper_db'], '.1f')} / "
        f"{_v(m['gain_margin_lower_db'], '.0f')} dB, phase {_v(m['phase_margin_deg'], '.1f')} deg, disk margin "
        f"{_v(m['disk_margin'], '.2f')} (+-{_v(m['disk_gain_margin_db'], '.1f')} dB, "
        f"{_v(m['disk_phase_margin_deg'], '.0f')} deg); closed loop stable at all 16 Table 1 corners: "
        f"continuous {'yes' if cs['continuous'] else '**no**'}, sampled {'yes' if cs['sampled'] else '**no**'}, "
        "multirate loops flown with "
        + ", ".join(f"{k} {'yes' if v else '**no**'}" for k, v in mr.items())
        + f". Noise-free 1 m step: {d['nominal_step']['overshoot_pct']:.1f} % overshoot.",
    ]
    s = d["search"]
    sw = s["weights"]
    verdict = "meets all four bounds" if s["all_met"] else "**meets not all bounds**"
    lines += [
        "",
        f"`design --search` {verdict} on the sampled loop with a worst-case margin of "
        f"**{_db(s['worst_margin_db'])}** ((19) at DC caps any integrating design at {_db(s['dc_cap_19_db'])}): "
        f"q = [{_g(sw['q_z'])}, {_g(sw['q_v'])}, {_g(sw['q_t'])}, {_g(sw['q_i'])}], R = {_g(sw['r'])}, "
        f"mu = {_g(sw['mu'])}, with a {_g(s['ref_time_constant_s'])} s reference prefilter "
        f"({s['nominal_overshoot_pct']:.1f} % nominal overshoot, {s['corners_overshoot_pct']:.1f} % at the "
        f"corners; {s['no_prefilter_nominal_overshoot_pct']:.1f} % / {s['no_prefilter_corners_overshoot_pct']:.1f} % "
        "without the prefilter)"
        + (f"; on the edge of the searched range: {', '.join(s['at_range_edge'])}." if s["at_range_edge"] else "."),
    ]
    return "\n".join(lines)


def _pct(x: float | None, digits: int = 1) -> str:
    return "n/a" if x is None else f"{100 * x:.{digits}f} %"


def _cm(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.1f} cm"


def render_closed_loop(d: dict) -> str:
    lq, bl = d["lqg_ltr"], d["baseline"]
    n = lq["draws"]

    def row(claim: str, key: str, fmt: Callable[[float | None], str], key_p95: str | None = None) -> str:
        cells = []
        for s in (lq, bl):
            text = fmt(s[key])
            if key_p95:
                text += f" (p95 {fmt(s[key_p95])})"
            cells.append(text)
        return f"| {claim} | {cells[0]} | {cells[1]} |"

    return "\n".join(
        [
            f"Monte Carlo over Table 1 ({lq['corners']} corners + {lq['random_draws']} random draws, barometer, "
            f"seed {d['seed']}; `evaluate`), both controllers on the same plants and noise:",
            "",
            "| claim (paper, section 5) | LQG/LTR | PX4-style cascade |",
            "|---|---|---|",
            f"| random parameters (Fig. 10): stable in all cases | {_pct(lq['stable_fraction'])} of {n} "
            f"| {_pct(bl['stable_fraction'])} of {bl['draws']} |",
            row("overshoot at most 20 %", "overshoot_max", _pct, "overshoot_p95"),
            f"| steady hover after at most 6 s (self-trim): max | {_v(lq['trim_time_max_trimmed_s'], '.2f')} s "
            f"(p95 {_v(lq['trim_time_p95_s'], '.1f')} s), {_pct(lq['trimmed_fraction'])} trimmed "
            f"| {_v(bl['trim_time_max_trimmed_s'], '.2f')} s (p95 {_v(bl['trim_time_p95_s'], '.1f')} s), "
            f"{_pct(bl['trimmed_fraction'])} trimmed |",
            row("hover about +-20 cm in flight: RMS mean over 6-10 s", "hover_rms_m", _cm, "hover_rms_p95_m"),
            row("hover peak error max", "hover_peak_max_m", _cm, "hover_peak_p95_m"),
            row("no steady error: max over the last 2 s", "steady_error_max_m", _cm),
        ]
    )


def render_fused(d: dict) -> str:
    w = d["weights"]
    worst = {kind: min(v.values()) for kind, v in d["bounds_db"].items()}
    lines = [
        f"Default design with the fused estimator: q = [{w['q_z']:g}, {w['q_v']:g}, {w['q_t']:g}, {w['q_i']:g}], "
        f"R = {w['r']:g} (`design --fused`), Kd = {_vec(d['kd'])}; the four bounds on the paper's design loop: "
        f"worst {_db(worst['continuous'])} continuous, {_db(worst['sampled'])} sampled (all met: > 0).",
        "",
        "Flown loops (fused filter linearised at hover with each source's latency, `fused_analysis`; nominal + 16 "
        "corners; targets PM >= 30 deg, GM >= 6 dB; the command std without the latency):",
        "",
        "| loop | phase margin (worst) | gain margin (worst) | command std (linear, worst corner) / target | meets |",
        "|---|---|---|---|---|",
    ]
    for f in d["flown"]:
        lines.append(
            f"| {f['name']} | {_v(f['phase_margin_deg'], '.1f')} deg | +{_v(f['gain_margin_upper_db'], '.1f')} / "
            f"{_v(f['gain_margin_lower_db'], '.1f')} dB | {_v(f['command_std'], '.4f')} / "
            f"{_v(f.get('command_std_target'), 'g')} | {'yes' if f.get('meets', f['meets_margins']) else 'NO'} |"
        )
    lines += [
        "",
        f"Flights on the 16 corners (`evaluate --estimator fused --draws 0`, seed {d['seed']}; "
        f"{_scenario_text(d['scenario'])}):",
        "",
        "| case | stable | hover RMS about setpoint / own mean (max) | command std / largest step / above 10 Hz (max) "
        "| 1 m step: overshoot / within 5 cm after its trajectory (max) | take-off: duration / overshoot (max) "
        "| within 5 cm after the take-off trajectory (max) "
        "| landing from 3 m (max; target 3 m / 0.7 m/s + 2 s = 6.3 s) "
        "| gated samples / model resets / frame resets / faults (max per draw) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [_fused_row(m) for m in d["monte_carlo"]]
    draws = d.get("monte_carlo_draws")
    if draws:
        lines += [
            "",
            f"The same on the 16 corners and {draws[0]['draws'] - 16} random draws in the Table 1 box (`evaluate "
            "--estimator fused --source R --sources S`; the largest command run at an in-flight limit while "
            "airborne last):",
            "",
            "| case | stable | hover RMS about setpoint / own mean (max) | command std / largest step / above 10 Hz "
            "(max) | 1 m step: overshoot / within 5 cm after (max) | take-off: duration / overshoot (max) "
            "| within 5 cm after the take-off (max) "
            "| landing from 3 m (max) | gated / model resets / frame resets / faults (max) "
            "| samples at a limit (max) |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        lines += [_fused_row(m, 1) + f" {_v(m['limit_samples_max'], '.0f')} |" for m in draws]
    steps = d.get("steps_5m")
    if steps:
        lines += ["", *_steps_5m_lines(steps)]
    if d.get("gps_alone_minute"):
        lines += ["", *_gps_minute_lines(d)]
    return "\n".join(lines)


def _scenario_text(scenario: dict) -> str:
    # the JSON holds an infinite time (no step down, no landing) as null
    return FusedScenario(**{k: math.inf if v is None else v for k, v in scenario.items()}).describe()


def _plant_rows(section: dict) -> tuple[tuple[str, dict], ...]:
    """A corners-and-draws section's two table rows: (label, summary)."""
    every = section["all"]
    return ("16 corners", section["corners"]), (f"corners + {every['draws'] - 16} draws", every)


def _steps_5m_lines(steps: dict) -> list[str]:
    lines = [
        f"5 m steps, every source fused, barometer reference ({_scenario_text(steps['scenario'])}; targets: "
        "overshoot <= 10 %, within 5 cm 1 s after the trajectory, climb and descent within the trajectory's "
        "1.5 / 1.0 m/s, no command at an in-flight limit):",
        "",
        "| plants | stable | up: overshoot / within 5 cm after (max) | down: undershoot / within 5 cm after (max) "
        "| climb / descent rate (max; take-off included) | samples at a limit (max) |",
        "|---|---|---|---|---|---|",
    ]
    for label, m in _plant_rows(steps):
        lines.append(
            f"| {label} | {_pct(m['stable_fraction'], 1)} | {_pct(m['overshoot_max'])} / "
            f"{_v(m['step_settle_s_max'], '.1f')} s{_over_1s(m, 'step_settle_over_1s')} | "
            f"{_pct(m['step_down_overshoot_max'])} / {_v(m['step_down_settle_s_max'], '.1f')} s"
            f"{_over_1s(m, 'step_down_settle_over_1s')} | {_v(m['climb_rate_mps_max'], '.2f')} / "
            f"{_v(m['descent_rate_mps_max'], '.2f')} m/s | {_v(m['limit_samples_max'], '.0f')} |"
        )
    return lines


def _over_1s(m: dict, key: str) -> str:
    n = m.get(key, 0)
    return f" ({n} of {m['draws']} over 1 s)" if n else ""


def _gps_minute_lines(d: dict) -> list[str]:
    """Issue 9's minute of hover with GPS the reference: every source fused (when the JSON has it) and GPS
    alone, each with its own targets."""
    alone = d["gps_alone_minute"]
    a = alone["all"]
    cases = [("GPS alone", alone)]
    lines = [
        f"A minute of hover with GPS the reference (`evaluate --estimator fused --source gps [--sources gps] "
        f"--hover-s 60`; {_scenario_text(alone['scenario'])}). GPS alone flies its fix and Doppler "
        f"velocity, the barometer and SLAM absent; its frame zero averages the fixes on the ground: "
        f"{_cm(a['frame_std_m_max'])} std as the filter reports it at lift-off. Issue 9's targets: with every "
        f"source fused, stable, RMS about its own mean <= 5 cm, the frame error within 2 std in >= 95 % of draws, "
        f"no drift; GPS alone, stable, RMS about its own mean <= 0.3 m, |z - setpoint| <= {a['error_bound_m']:g} m"
        f" + that std (its frame error within 2 std is shown, not a target):",
        "",
        "| case | plants | stable | RMS about own mean: max / 99th pct / median | \\|z - setpoint\\| max | within "
        "1 m + std | frame error max / within 2 std | drift (last 10 s - first 10 s) max | take-off (max) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    if d.get("gps_reference_minute"):
        cases.insert(0, ("GPS reference, barometer and SLAM fused", d["gps_reference_minute"]))
    for case, minute in cases:
        for label, m in _plant_rows(minute):
            lines.append(
                f"| {case} | {label} | {_pct(m['stable_fraction'], 1)} | {_cm(m['own_rms_m_max'])} / "
                f"{_cm(m['own_rms_m_p99'])} / {_cm(m['own_rms_m_median'])} | {_cm(m['error_abs_max_m'])} | "
                f"{_pct(m['within_error_bound_fraction'], 1)} | {_cm(m['frame_error_abs_max_m'])} / "
                f"{_pct(m['frame_within_2sigma_fraction'], 2)} | {_cm(m['drift_abs_max_m'])} | "
                f"{_v(m['takeoff_s_max'], '.1f')} s |"
            )
    return lines


def _fused_row(m: dict, stable_digits: int = 0) -> str:
    trim = "never within 5 cm" if m["not_trimmed"] == m["draws"] else _v(m["trim_s_max"], ".1f") + " s"
    if 0 < m["not_trimmed"] < m["draws"]:
        trim += f" ({m['not_trimmed']} not within 5 cm)"
    settle = "not within 5 cm" if m.get("step_settle_s_max") is None else _v(m["step_settle_s_max"], ".1f") + " s"
    if m.get("step_not_settled"):
        settle += f" ({m['step_not_settled']} not within 5 cm)"
    return (
        f"| {m['case']} | {_pct(m['stable_fraction'], stable_digits)} | {_cm(m['hover_rms_m_max'])} / "
        f"{_cm(m['hover_own_rms_m_max'])} | {_v(m['u_std_max'], '.4f')} / {_v(m['u_step_max_max'], '.4f')} / "
        f"{_pct(m['u_hf_fraction_max'])} | {_pct(m['overshoot_max'])} / "
        f"{settle} | "
        f"{_v(m.get('takeoff_s_max'), '.1f')} s / {_pct(m.get('takeoff_overshoot_max'))} | {trim} | "
        f"{_v(m['landing_s_max'], '.1f')} s | {_counts(m)} |"
    )


def _counts(m: dict) -> str:
    """The estimator's counts per draw (max): gated samples, model resets, frame resets, faults."""
    if "gated_max" not in m:
        return "n/a"
    return f"{m['gated_max']} / {m['model_resets_max']} / {m['frame_resets_max']} / {m['faults_max']}"


def render_steps(d: dict) -> str:
    n = len(d["seeds"])
    lines = [
        f"Figures of one noise realisation, as mean +- standard deviation (min to max) over {n} noise seeds "
        f"({d['seeds'][0]}-{d['seeds'][-1]}); nominal plant, hover at 1 m, barometer noise + 1 N process noise:",
        "",
        "| claim | measured |",
        "|---|---|",
        f"| nominal 1 m step: about 5 % overshoot (`design`'s noisy step) | "
        f"{_ms(d['design_1m']['overshoot_pct'], 1, ' %')} |",
        f"| no steady error (`design`, mean \\|error\\| over the last second) | "
        f"{_ms(d['design_1m']['steady_error_m'], 100, ' cm')} |",
    ]
    for name, label in (("step_1m", "1 m step (`evaluate`)"), ("step_5m", "5 m step, Fig. 12 (`evaluate`)")):
        for kind, ctl in (("lqg_ltr", "LQG/LTR"), ("baseline", "PX4-style")):
            s = d[name][kind]
            lines.append(
                f"| {label}, {ctl}: overshoot; settling to 5 % | {_ms(s['overshoot'], 100, ' %')}; "
                f"{_ms(s['settling_time_s'], 1, ' s')} |"
            )
    return "\n".join(lines)


def render_identification(d: dict) -> str:
    n = d["flights"]
    lines = [
        f"{n} random plants from the Table 1 box, {d['duration_s']:.0f} s climb/descent flights flown on the "
        "barometer, eq. (10) with its z term (identify's default, --alpha1 0 --alpha2 0):",
        "",
        "| source | Tmax/m error (max) | zeta/m error (max) | tau error median / max "
        "| 95 % interval holds tau | tau / zeta/m flagged poorly determined |",
        "|---|---|---|---|---|---|",
    ]
    for source in ONBOARD_SOURCES:
        s = d[source]
        lines.append(
            f"| {source} | {_pct(s['tmax_over_m_error_max'], 3)} | {_pct(s['zeta_over_m_error_max'], 2)} "
            f"| {_pct(s['tau_error_median'])} / {_pct(s['tau_error_max'])} | {s['tau_ci_holds']} of {n} "
            f"| {s['tau_flagged']} / {s['zeta_flagged']} of {n} |"
        )
    return "\n".join(lines)


def render_gusts(d: dict) -> str:
    lines = [
        "1-cosine vertical gusts at 12 s on the nominal plant hovering at 10 m (deviation from the mean of "
        "the 2 s before the gust), and the worst of the 16 corners; all cases, barometer:",
        "",
        "| gust A [m/s], d [s] | LQG peak / RMS | baseline peak / RMS | corners peak max LQG / baseline | better |",
        "|---|---|---|---|---|",
    ]
    for g in d["gusts"]:
        a, b = g["lqg_ltr"], g["baseline"]
        better = "LQG/LTR" if a["peak_m"] < b["peak_m"] else "baseline" if b["peak_m"] < a["peak_m"] else "equal"
        lines.append(
            f"| {g['amplitude_mps']:g}, {g['duration_s']:g} | {_cm(a['peak_m'])} / {_cm(a['rms_m'])} "
            f"| {_cm(b['peak_m'])} / {_cm(b['rms_m'])} | {_cm(a['corners_peak_max_m'])} / "
            f"{_cm(b['corners_peak_max_m'])} | {better} |"
        )
    lines += [
        "",
        f"Dryden vertical turbulence (L = 10 m, V = 5 m/s, {d['turbulence_realisations']} realisations of 30 s; "
        "peak = largest \\|z - r\\| of one realisation):",
        "",
        "| sigma [m/s] | LQG RMS mean / peak mean / peak max | baseline RMS mean / peak mean / peak max |",
        "|---|---|---|",
    ]
    for row in d["turbulence"]:
        a, b = row["lqg_ltr"], row["baseline"]
        lines.append(
            f"| {row['sigma_mps']:g} | {_cm(a['rms_mean_m'])} / {_cm(a['peak_mean_m'])} / {_cm(a['peak_max_m'])} "
            f"| {_cm(b['rms_mean_m'])} / {_cm(b['peak_mean_m'])} / {_cm(b['peak_max_m'])} |"
        )
    return "\n".join(lines)


GUST_SET_LABELS = {
    "all": "every source fused", "barometer": "barometer alone", "slam": "SLAM alone",
    "gps+barometer": "GPS reference + barometer", "gps": "GPS alone", "px4": "PX4's estimate alone",
}


def render_fused_gusts(d: dict) -> str:
    first = d["sets"]["all"]
    lines = [
        f"The shipped default (`estimator: fused`, `evaluate`) through the same 1-cosine gusts as the paper's loop "
        f"(nominal plant hovering at 10 m, 1 N process noise per tick, peak deviation from the mean of the 2 s "
        f"before), and the worst of the 16 corners, beside the PX4-style cascade on the barometer and on SLAM; "
        f"means over {len(d['seeds'])} noise seeds. Judged against the cascade on the barometer for a set without "
        "a precise source, else the better of the two (ratio > 1: the default is pushed further off).",
        "",
        "| source set | calm command std nominal / worst corner | gust peak / cascade's, worst row: nominal | "
        "worst corner | 4 m/s, 2 s: peak nominal / worst corner | Dryden RMS sigma 0.5 / 1 / 2 m/s |",
        "|---|---|---|---|---|---|",
    ]
    for name, rep in d["sets"].items():
        rows = rep["gusts"]
        worst = max(rows, key=lambda r: r["peak_ratio"])
        worst_c = max(rows, key=lambda r: r["corners_peak_ratio"])
        g42 = next(r for r in rows if r["amplitude_mps"] == 4.0 and r["duration_s"] == 2.0)
        turb = " / ".join(_cm(t["rms_mean_m"]) for t in rep["turbulence"])
        c = rep["calm_command_std"]
        lines.append(
            f"| {GUST_SET_LABELS[name]} | {c[0]:.4f} / {c[1]:.4f} | {worst['peak_ratio']:.2f}x "
            f"({worst['amplitude_mps']:g} m/s, {worst['duration_s']:g} s) | {worst_c['corners_peak_ratio']:.2f}x "
            f"({worst_c['amplitude_mps']:g} m/s, {worst_c['duration_s']:g} s) | {_cm(g42['peak_m'])} / "
            f"{_cm(g42['corners_peak_max_m'])} | {turb} |"
        )
    base_std = first["baseline_calm_command_std"]
    lines += [
        "",
        f"The PX4-style cascade: calm command std {base_std['pressure'][0]:.4f} / {base_std['pressure'][1]:.4f} "
        f"(barometer), {base_std['slam'][0]:.4f} / {base_std['slam'][1]:.4f} (SLAM). Per gust, every source fused "
        "against the cascade:",
        "",
        "| gust A [m/s], d [s] | default peak / RMS, nominal | worst corner peak | cascade barometer peak / worst "
        "corner | cascade SLAM peak / worst corner |",
        "|---|---|---|---|---|",
    ]
    for r in first["gusts"]:
        bp, bs = r["baseline"]["pressure"], r["baseline"]["slam"]
        lines.append(
            f"| {r['amplitude_mps']:g}, {r['duration_s']:g} | {_cm(r['peak_m'])} / {_cm(r['rms_m'])} | "
            f"{_cm(r['corners_peak_max_m'])} | {_cm(bp['peak_m'])} / {_cm(bp['corners_peak_max_m'])} | "
            f"{_cm(bs['peak_m'])} / {_cm(bs['corners_peak_max_m'])} |"
        )
    turb_b = first["baseline_turbulence"]
    lines += [
        "",
        "Dryden turbulence (nominal plant, 20 realisations, RMS of z - r mean / peak mean), every source fused "
        "against the cascade:",
        "",
        "| sigma [m/s] | default | cascade barometer | cascade SLAM |",
        "|---|---|---|---|",
    ]
    for t, bp, bs in zip(first["turbulence"], turb_b["pressure"], turb_b["slam"], strict=True):
        lines.append(
            f"| {t['sigma_mps']:g} | {_cm(t['rms_mean_m'])} / {_cm(t['peak_mean_m'])} | {_cm(bp['rms_mean_m'])} / "
            f"{_cm(bp['peak_mean_m'])} | {_cm(bs['rms_mean_m'])} / {_cm(bs['peak_mean_m'])} |"
        )
    return "\n".join(lines)


def render_flight(d: dict) -> str:
    """The demo's flight flown offline by the default: the figures of its summary."""
    f = d["figures"]
    lines = [
        f"The demo's flight (`scripts/demo.sh` flies it over ROS) flown offline by the shipped default "
        f"(`estimator: {d['estimator']}`, {', '.join(d['sources'])} fused, seed {d['seed']}; nominal plant, no wind or "
        f"process noise; commands sampled at 100 Hz), drawn as `{FIGURE_DIR}/{FLIGHT_FIGURE}`:",
        "",
        "| manoeuvre | overshoot | rise 10-90 % | settling (10 cm band) | command while airborne: min / max |",
        "|---|---|---|---|---|",
    ]
    for name, label in (("takeoff", "take-off"), ("step", "step")):
        m = f[name]
        lines.append(
            f"| {label} {m['step_m']:g} m | {_v(m['overshoot_pct'], '.2f')} % | {_v(m['rise_time_s'], '.2f')} s | "
            f"{_v(m['settling_time_s'], '.2f')} s | {_v(m['u_min_airborne'], '.3f')} / "
            f"{_v(m['u_max_airborne'], '.3f')} |"
        )
    lines += [
        "",
        "| hover window | height reference | RMS about the setpoint | command std / largest step / above 10 Hz |",
        "|---|---|---|---|",
    ]
    for h in f["hover"]:
        lines.append(
            f"| {h['from_s']:g}-{h['to_s']:g} s | {h['source']} | {_cm(h['rms_m'])} | {_v(h['u_std'], '.4f')} / "
            f"{_v(h['u_step_max'], '.4f')} / {_pct(h['u_hf_fraction'])} |"
        )
    return "\n".join(lines)


def render_headline(data: dict) -> str:
    """The README's first table: the shipped default beside the paper's loop and the PX4-style cascade, from the
    committed sections (the long tables are in results.md)."""
    sets, gusts, mc = data["fused-gusts"]["sets"], data["gusts"]["gusts"], data["closed-loop"]
    draws = {m["case"]: m for m in data["fused"]["monte_carlo_draws"]}

    def g42(rows: list[dict]) -> dict:
        return next(r for r in rows if r["amplitude_mps"] == 4.0 and r["duration_s"] == 2.0)

    every, baro, paper = g42(sets["all"]["gusts"]), g42(sets["barometer"]["gusts"]), g42(gusts)
    calm = {k: sets[k]["calm_command_std"] for k in ("all", "barometer")}
    cascade_calm = sets["barometer"]["baseline_calm_command_std"]["pressure"]
    fused_all, fused_baro = draws["barometer reference, all fused"], draws["barometer alone"]
    n_seeds = len(data["fused-gusts"]["seeds"])
    return "\n".join(
        [
            "| | default (`estimator: fused`), every source fused | default, barometer alone "
            "| paper's LQG/LTR loop, barometer | PX4-style cascade, barometer |",
            "|---|---|---|---|---|",
            f"| 4 m/s, 2 s vertical gust at 10 m: peak, nominal / worst of 16 corners | {_cm(every['peak_m'])} / "
            f"{_cm(every['corners_peak_max_m'])} | {_cm(baro['peak_m'])} / {_cm(baro['corners_peak_max_m'])} | "
            f"{_cm(paper['lqg_ltr']['peak_m'])} / {_cm(paper['lqg_ltr']['corners_peak_max_m'])} | "
            f"{_cm(paper['baseline']['peak_m'])} / {_cm(paper['baseline']['corners_peak_max_m'])} |",
            f"| thrust command std in calm hover (sensor noise alone), nominal / worst corner | {calm['all'][0]:.4f} / "
            f"{calm['all'][1]:.4f} | {calm['barometer'][0]:.4f} / {calm['barometer'][1]:.4f} | (not measured) | "
            f"{cascade_calm[0]:.4f} / {cascade_calm[1]:.4f} |",
            f"| Table 1 Monte Carlo ({fused_all['draws']} plants): stable | {_pct(fused_all['stable_fraction'], 1)} | "
            f"{_pct(fused_baro['stable_fraction'], 1)} | {_pct(mc['lqg_ltr']['stable_fraction'], 1)} of "
            f"{mc['lqg_ltr']['draws']} | {_pct(mc['baseline']['stable_fraction'], 1)} of {mc['baseline']['draws']} |",
            "",
            f"The default's gust figures are means over {n_seeds} noise seeds (`evaluate`), the paper's loop's and the "
            "cascade's one seed (`evaluate --estimator ltr`); the default's Monte Carlo flies take-off, a 1 m step and "
            "the landing, the paper's its step test. Every table: [docs/results.md](docs/results.md).",
        ]
    )


README_BLOCKS = ("headline",)


def render_readme(data: dict) -> dict[str, str]:
    """The README's generated blocks (its headline; every section's table is in results.md)."""
    return {"headline": render_headline(data)}


RENDERERS: dict[str, Callable[[dict], str]] = {
    "design": render_design,
    "closed-loop": render_closed_loop,
    "steps": render_steps,
    "identification": render_identification,
    "gusts": render_gusts,
    "fused": render_fused,
    "fused-gusts": render_fused_gusts,
    "flight": render_flight,
}


def render(data: dict) -> dict[str, str]:
    """Markdown of every section present in ``data``."""
    return {name: RENDERERS[name](data[name]) for name in SECTIONS if name in data}


def render_markdown(data: dict) -> str:
    """All sections as one Markdown page (``results.md``)."""
    parts = ["# Results (generated by `altitude-lqg report`; do not edit)", ""]
    for name, text in render(data).items():
        parts += [f"## {name}", "", text, ""]
    return "\n".join(parts)


# --- README blocks ----------------------------------------------------------------------------------

_BLOCK = re.compile(r"(<!-- results:(?P<name>[a-z-]+) -->\n)(?P<body>.*?)\n?(<!-- /results:(?P=name) -->)", re.S)


def readme_blocks(text: str) -> dict[str, str]:
    """Name -> body of every generated block of a README."""
    return {m["name"]: m["body"] for m in _BLOCK.finditer(text)}


def update_readme(text: str, rendered: dict[str, str]) -> str:
    """``text`` with the body of every block whose section was rendered replaced by the render."""

    def sub(m: re.Match[str]) -> str:
        body = rendered.get(m["name"], m["body"])
        return m.group(1) + body + "\n" + m.group(4)

    return _BLOCK.sub(sub, text)


def figure_differences(figures_dir: Path, data: dict) -> list[str]:
    """One line per figure the results file has a section for whose PNG is missing or shows other figures."""
    if "flight" not in data:
        return []
    from PIL import Image

    path = figures_dir / FLIGHT_FIGURE
    try:
        with Image.open(path) as img:
            shown = img.text.get("Description")  # type: ignore[attr-defined]
    except OSError:
        return [f"{path} is missing or not a PNG"]
    return [] if shown == _figure_key(data["flight"]) else [f"{path} shows other figures than the JSON's flight"]


def readme_differences(text: str, rendered: dict[str, str]) -> list[str]:
    """One line per block that is missing from the README or differs from its render."""
    blocks = readme_blocks(text)
    out = []
    for name, body in rendered.items():
        if name not in blocks:
            out.append(f"block <!-- results:{name} --> is missing")
        elif blocks[name] != body:
            out.append(f"block <!-- results:{name} --> differs from the render of the JSON")
    return out
