"""`altitude-lqg evaluate`: Monte Carlo, steps, gusts and turbulence for the shipped default (the fused
estimator) or the paper's LQG/LTR loop, beside the PX4-style baseline.

    evaluate [--source S] [--sources a,b,...] [--hover-s SECONDS] [--plant FILE] [--gains FILE] [--draws N]
             [--seed S] [--gust-seeds N] [--no-gusts] [--out DIR] [--json]
    evaluate --estimator ltr [--plant FILE] [--gains FILE] [--draws N] [--seed S] [--out DIR] [--json]
             [--source pressure|gps|slam] [--no-gusts]

Writes evaluation.md, evaluation.json and PNG figures into DIR (default ./evaluation); ``--json``
prints the JSON object on stdout, otherwise a short summary. Bad input: one line on stderr, exit 2.

The default (``--estimator fused``) flies the fused estimator with the flight controller (take-off from the
ground, hover, a 1 m step, landing; :mod:`altitude_lqg.evaluation.fused_loop`): ``--source`` is the height
reference, every source present and fused unless ``--sources`` names the ones present (``--sources gps``: GPS
alone); then, unless ``--no-gusts``, the 1-cosine gust grid on the nominal plant and the 16 corners
(``--gust-seeds`` noise seeds, means over them) and Dryden turbulence on the nominal plant, beside the
PX4-style cascade on the barometer and on SLAM (:mod:`altitude_lqg.evaluation.gusts`). It writes
fused_evaluation.json. The design is ``FUSED_WEIGHTS``. ``--hover-s``: instead, take-off and a hover of that
many seconds from 5 s after the take-off trajectory (RMS about its own mean, the frame error against the
frame-zero uncertainty the filter reports, drift: ``hover_monte_carlo``). ``--estimator ltr``: the paper's
loop (evaluation.md, evaluation.json). A gains file records the estimator it was designed for
(``gains.estimator``): ``--gains`` refuses one designed for the other estimator.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from altitude_lqg.core.cli_common import OneLineArgumentParser
from altitude_lqg.core.errors import UserError
from altitude_lqg.evaluation.ltr_loop import evaluate, to_markdown
from altitude_lqg.plant.model import load_plant
from altitude_lqg.plant.sensors import DEFAULT_SENSORS, ONBOARD_SOURCES
from altitude_lqg.synthesis.design import FUSED_WEIGHTS, design
from altitude_lqg.synthesis.gains_io import gains_file_estimator, load_gains_file

MAX_DRAWS = 100_000


_Parser = OneLineArgumentParser


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="altitude-lqg evaluate", description=__doc__.splitlines()[0])
    p.add_argument("--plant", help="plant file (config/plant.yaml layout); default: the package's Table 1")
    p.add_argument("--gains", help="gains file written by 'design'; default: design for the nominal plant")
    p.add_argument("--draws", default="1000", help="random draws in the Table 1 box besides the 16 corners")
    p.add_argument("--seed", default="0", help="seed of the plant draws and every noise stream")
    p.add_argument("--out", default="evaluation", help="output directory for Markdown, JSON and PNG")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--source", default="pressure", help="altitude sensor: " + ", ".join(DEFAULT_SENSORS))
    p.add_argument("--no-gusts", action="store_true", help="skip the gust and turbulence scenarios")
    p.add_argument("--estimator", default="fused", help="fused (the shipped default) or ltr (the paper's loop)")
    p.add_argument("--gust-seeds", default="5", help="fused: noise seeds of the gust grid (figures are means)")
    p.add_argument("--sources", default="", help="with --estimator fused: the sources present, comma-separated")
    p.add_argument(
        "--hover-s", default="", help="with --estimator fused: fly only a hover of this many seconds (e.g. 60)"
    )
    return p


def _sources(text: str, reference: str) -> tuple[str, ...]:
    if not text:  # the vehicle's sensors; PX4's estimate flies alone (it already contains them)
        return (reference,) if reference not in ONBOARD_SOURCES else ONBOARD_SOURCES
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in names if s not in DEFAULT_SENSORS]
    if bad or not names:
        raise UserError(f"--sources must name sources of {', '.join(DEFAULT_SENSORS)}, got {text!r}")
    if reference not in names:
        raise UserError(f"--sources {text!r} must include the reference --source {reference!r}")
    return names


MAX_HOVER_S = 3600.0


def _hover_s(text: str) -> float | None:
    if not text:
        return None
    try:
        value = float(text)
    except ValueError:
        raise UserError(f"--hover-s must be a number of seconds, got {text!r}") from None
    if not 10.0 <= value <= MAX_HOVER_S:  # NaN fails too
        raise UserError(f"--hover-s must be in [10, {MAX_HOVER_S:g}] s, got {text}")
    return value


def _gains(path: str | None, estimator: str):
    """The gains file's gains, refused if it was designed for the other estimator."""
    if not path:
        return None
    designed = gains_file_estimator(path)
    if designed is not None and designed != estimator:
        raise UserError(
            f"--gains {path} was designed for --estimator {designed}, not {estimator} "
            f"(`design{' --fused' if estimator == 'fused' else ''}` writes gains for it)"
        )
    return load_gains_file(path)


def run_fused(args: argparse.Namespace, draws: int, seed: int) -> int:
    from altitude_lqg.evaluation.fused_loop import hover_monte_carlo, monte_carlo

    sources = _sources(args.sources, args.source)
    hover_s = _hover_s(args.hover_s)
    gust_seeds = _int(args.gust_seeds, "gust-seeds", 1, 100)
    box = load_plant(args.plant)
    gains = _gains(args.gains, "fused") or design(box.nominal, FUSED_WEIGHTS)
    out = Path(args.out)
    t0, c0 = time.perf_counter(), time.process_time()
    if hover_s is None:
        result = monte_carlo(box, gains, sources, args.source, draws, seed)
        if not args.no_gusts:
            from altitude_lqg.evaluation.gusts import gust_report

            result["disturbances"] = gust_report(box, gains, (sources, args.source), range(seed, seed + gust_seeds))
    else:
        result = hover_monte_carlo(box, gains, sources, args.source, draws, seed, window_s=hover_s)
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    result.pop("per_draw")
    result["config"] = {
        "seed": seed,
        "random_draws": draws,
        "wall_time_s": round(elapsed, 2),
        "cpu_time_s": round(cpu, 2),
        "gains_plant": gains.plant.as_dict(),
    }
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / "fused_evaluation.json").write_text(json.dumps(result, indent=2) + "\n")
    except OSError as exc:
        raise UserError(f"cannot write results into {out}: {exc.strerror or exc}") from None
    if args.json:
        print(json.dumps(result))
        return 0
    s = result["summary"]
    if hover_s is not None:
        print(
            f"fused, reference {args.source}, sources {','.join(sources)}, {hover_s:g} s of hover: {s['draws']} "
            f"draws, stable {_fmt(s['stable_fraction'], 100, '%')}; RMS about its own mean max "
            f"{_fmt(s['own_rms_m_max'], 100, ' cm')} (99th percentile {_fmt(s['own_rms_m_p99'], 100, ' cm')}); "
            f"|z - setpoint| max {_fmt(s['error_abs_max_m'], 100, ' cm')}, within 1 m + the frame-zero std "
            f"({_fmt(s['frame_std_m_max'], 100, ' cm')}) {_fmt(s['within_error_bound_fraction'], 100, '%')}; "
            f"frame error within 2 std {_fmt(s['frame_within_2sigma_fraction'], 100, '%')}; drift max "
            f"{_fmt(s['drift_abs_max_m'], 100, ' cm')}"
        )
    else:
        print(
            f"fused, reference {args.source}, sources {','.join(sources)}: {s['draws']} draws, stable "
            f"{_fmt(s['stable_fraction'], 100, '%')}; hover RMS max {_fmt(s['hover_rms_m_max'], 100, ' cm')} "
            f"(about its mean {_fmt(s['hover_own_rms_m_max'], 100, ' cm')}); "
            f"command std max {_fmt(s['u_std_max'], 1, '')}, "
            f"step max {_fmt(s['u_step_max_max'], 1, '')}, above 10 Hz max {_fmt(s['u_hf_fraction_max'], 100, '%')}; "
            f"overshoot max {_fmt(s['overshoot_max'], 100, '%')}; landing max {_fmt(s['landing_s_max'], 1, ' s')}"
        )
    dist = result.get("disturbances")
    if dist is not None:
        worst = max(dist["gusts"], key=lambda r: r["peak_ratio"])
        corners = max(r["corners_peak_ratio"] for r in dist["gusts"])
        print(
            f"gusts ({len(dist['seeds'])} seeds): peak at most {_fmt(worst['peak_ratio'], 1, 'x')} the PX4-style "
            f"cascade's on the nominal plant ({worst['amplitude_mps']:g} m/s, {worst['duration_s']:g} s), "
            f"{_fmt(corners, 1, 'x')} on the worst corner; calm command std {_fmt(dist['calm_command_std'][0], 1, '')}"
            f" (worst corner {_fmt(dist['calm_command_std'][1], 1, '')})"
        )
    print(f"wrote {out / 'fused_evaluation.json'} in {elapsed:.1f} s (cpu {cpu:.1f} s)")
    return 0


def _int(text: str, name: str, lo: int, hi: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise UserError(f"--{name} must be an integer, got {text!r}") from None
    if not lo <= value <= hi:
        raise UserError(f"--{name} must be in [{lo}, {hi}], got {value}")
    return value


def _fmt(x: float | None, scale: float, unit: str) -> str:
    return "n/a" if x is None else f"{x * scale:.3g}{unit}"


def run(argv: list[str] | None) -> int:
    args = _parser().parse_args(argv)
    draws = _int(args.draws, "draws", 0, MAX_DRAWS)
    seed = _int(args.seed, "seed", 0, 2**63 - 1)
    if args.source not in DEFAULT_SENSORS:
        raise UserError(f"--source must be one of {', '.join(DEFAULT_SENSORS)}, got {args.source!r}")
    if args.estimator not in ("ltr", "fused"):
        raise UserError(f"--estimator must be ltr or fused, got {args.estimator!r}")
    if args.estimator == "fused":
        return run_fused(args, draws, seed)
    if args.sources:
        raise UserError("--sources needs --estimator fused (the LTR observer flies one source)")
    if args.hover_s:
        raise UserError("--hover-s needs --estimator fused")
    box = load_plant(args.plant)
    gains = _gains(args.gains, "ltr") or design(box.nominal)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output directory {out}: {exc.strerror or exc}") from None
    t0, c0 = time.perf_counter(), time.process_time()
    kwargs = {"gust_cases": (), "turbulence_sigmas": ()} if args.no_gusts else {}
    report = evaluate(box, gains, DEFAULT_SENSORS[args.source], draws=draws, seed=seed, **kwargs)
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    from altitude_lqg.evaluation.figures import write_figures

    try:
        figures = [p.name for p in write_figures(report, out)]
        data = report.to_json()
        data["config"]["wall_time_s"] = round(elapsed, 2)
        data["config"]["cpu_time_s"] = round(cpu, 2)  # the machine is shared: wall time varies with load
        (out / "evaluation.json").write_text(json.dumps(data, indent=2) + "\n")
        (out / "evaluation.md").write_text(to_markdown(report, figures))
    except OSError as exc:
        raise UserError(f"cannot write results into {out}: {exc.strerror or exc}") from None
    if args.json:
        print(json.dumps(data))
    else:
        for kind, key in (("LQG/LTR", "monte_carlo"), ("baseline", "baseline")):
            s = data[key]
            print(
                f"{kind:9s} {s['draws']} draws: stable {_fmt(s['stable_fraction'], 100, '%')}, overshoot max "
                f"{_fmt(s['overshoot_max'], 100, '%')} p95 {_fmt(s['overshoot_p95'], 100, '%')}, trimmed "
                f"{_fmt(s['trimmed_fraction'], 100, '%')} (max {_fmt(s['trim_time_max_trimmed_s'], 1, ' s')}), "
                f"hover RMS {_fmt(s['hover_rms_m'], 1, ' m')}"
            )
        print(
            f"wrote {out / 'evaluation.md'}, evaluation.json, {', '.join(figures)} in {elapsed:.1f} s (cpu {cpu:.1f} s)"
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    try:
        return run(argv)
    except UserError as exc:
        print(f"altitude-lqg evaluate: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
