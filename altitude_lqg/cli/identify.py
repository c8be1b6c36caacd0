"""`altitude-lqg identify LOG [LOG ...]`: plant parameters with uncertainty from recorded flights.

A LOG is a rosbag2 bag of the package's own topics, a bag recorded from a PX4 vehicle through the
uXRCE-DDS bridge (px4_msgs types, recognised by themselves) or a PX4 ULog file (see
:mod:`altitude_lqg.px4.logs`).

Per bag: thrust command and altitude are read, the airborne part is fitted (see
:mod:`altitude_lqg.identification.identify`), and tau, Tmax/m, zeta/m with standard errors and 95 % intervals
are reported, scaled to m, Tmax, zeta by the mass (``--mass`` or the plant file's nominal m). Several
bags give a Table 1 style summary (nominal = median, min, max) that ``--out`` writes as a plant file
``design --plant FILE`` reads. Progress and warnings go to stderr; bad input exits 2 with one line.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import yaml

from altitude_lqg.core.cli_common import OneLineArgumentParser, json_safe
from altitude_lqg.core.errors import UserError
from altitude_lqg.identification.identify import (
    SOURCE_TOPICS,
    STAMPED_THRUST_TOPIC,
    THRUST_TOPIC,
    FlightFit,
    fit_flight,
    load_flight,
    plant_box,
    plot_fit,
    summarize,
)
from altitude_lqg.plant.model import load_plant
from altitude_lqg.plant.sensors import SOURCES
from altitude_lqg.px4.logs import PX4_SOURCES, fit_px4_flight, is_px4_bag, is_ulog, read_px4

PROG = "identify"


def _finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return value


def _mass(text: str) -> float:
    value = _finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"mass must be positive, got {text!r}")
    return value


def _unit_interval(text: str) -> float:
    value = _finite_float(text)
    if value > 1:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = OneLineArgumentParser(
        prog=PROG,
        description="Identify tau, Tmax/m, zeta/m (and m, Tmax, zeta from the mass) from rosbag2 bags, "
        "PX4 bags or PX4 ULog files.",
    )
    p.add_argument(
        "bags",
        nargs="+",
        metavar="LOG",
        help="rosbag2 bag directories (sqlite3 or mcap; the package's topics or a PX4 bridge recording) "
        "or PX4 ULog files (.ulg)",
    )
    p.add_argument("--mass", type=_mass, help="vehicle mass [kg] (default: nominal m of the plant file)")
    p.add_argument("--plant", help="plant file for the default mass and g (default: config/plant.yaml)")
    p.add_argument(
        "--thrust-topic",
        help=f"thrust command topic (default {STAMPED_THRUST_TOPIC} when recorded, its stamps are the ticks' "
        f"times, else {THRUST_TOPIC}; PX4: the VehicleThrustSetpoint topic, else the "
        "VehicleAttitudeSetpoint one)",
    )
    p.add_argument(
        "--altitude-topic",
        help="altitude topic (default: the source's topic, e.g. sensors/pressure; PX4: by its px4_msgs type)",
    )
    p.add_argument("--attitude-topic", help="PX4 only: the VehicleAttitude topic for the tilt (default: by type)")
    p.add_argument(
        "--source",
        choices=(*SOURCES, *PX4_SOURCES),
        help="altitude source (default: from the altitude topic's type, else pressure; PX4: local_position); "
        + ", ".join(f"{k}: {v}" for k, v in SOURCE_TOPICS.items())
        + "; PX4: local_position (vehicle_local_position.z), air_data (vehicle_air_data.baro_alt_meter), "
        "sensor_baro (sensor_baro.pressure)",
    )
    p.add_argument(
        "--thrust-model-factor",
        type=_unit_interval,
        metavar="F",
        help="PX4 only: the residual thrust curvature F in [0, 1] left after PX4's THR_MDL_FAC linearisation "
        "(thrust ~ (1 - F) c + F c^2 of PX4's setpoint c; the bridge's thrust_model_factor); default: estimated "
        "where the flight's thrust spans enough, else 0 (said in the report)",
    )
    p.add_argument(
        "--alpha1",
        type=_finite_float,
        default=0.0,
        help="weight of z' in J, eq. (10) (default 0: on the source the controller flew on, the derivative "
        "terms bias tau; the paper's 1 for a source that was not in the loop, see"
        " altitude_lqg.identification.identify)",
    )
    p.add_argument(
        "--alpha2", type=_finite_float, default=0.0, help="weight of z'' in J, eq. (10) (default 0; the paper's 0.5)"
    )
    p.add_argument("--out", help="write the Table 1 style summary as a plant file (config/plant.yaml layout)")
    p.add_argument("--plot", metavar="DIR", help="write a Fig. 4 style PNG per flight into DIR")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    return p


def _fmt(fit: FlightFit, name: str, digits: int) -> str:
    e = getattr(fit, name)
    return f"{e.value:.{digits}f} ± {e.std:.{digits}f} [{e.ci95[0]:.{digits}f}, {e.ci95[1]:.{digits}f}]"


def _report(fits: list[FlightFit], summary: dict) -> str:
    lines = []
    for f in fits:
        lines.append(f"{f.bag} ({f.source}, {f.windows} windows of {f.window_s:.1f} s, {f.airborne_s:.0f} s airborne)")
        if "format" in f.info:
            lines.append(
                f"  {f.info['format']}: thrust {f.info['thrust_topic']}, altitude {f.info['altitude_topic']}, tilt "
                f"{f.info['attitude_topic'] or 'none'}; windows where {f.info['windows_from']}; {f.info['clock']}"
            )
            lines.append(
                f"  residual thrust curvature (thrust_model_factor) r = {f.info['thrust_model_factor']:.3f} "
                f"({f.info['thrust_model_from']})"
            )
            if f.info.get("thr_mdl_fac_note"):
                lines.append(f"  {f.info['thr_mdl_fac_note']}")
            if "hover_thrust_estimate" in f.info:
                lines.append(
                    f"  PX4's hover thrust estimate {f.info['hover_thrust_estimate']:.3f}: g / thrust = "
                    f"{f.info['tmax_over_m_from_hover_thrust']:.3f} m/s^2 ({100 * f.info['hover_thrust_check']:+.1f} %)"
                )
        elif f.info:
            lines.append(f"  thrust {f.info['thrust_topic']} (command times: {f.info['command_times']})")
        if f.short_flight:
            lines.append("  SHORT FLIGHT: one window; intervals from that window alone")
        lines.append(f"  tau      {_fmt(f, 'tau', 4)} s{'   POORLY DETERMINED' if f.tau_poorly_determined else ''}")
        lines.append(f"  Tmax/m   {_fmt(f, 'tmax_over_m', 3)} m/s^2")
        lines.append(f"  zeta/m   {_fmt(f, 'zeta_over_m', 4)} 1/s")
        lines.append(
            f"  m {f.m.value:.3f} kg ({f.mass_from}), Tmax {_fmt(f, 'tmax', 2)} N, zeta {_fmt(f, 'zeta', 4)} kg/s"
        )
        lines.append(f"  model vs measurement: RMS {100 * f.rms_z_m:.1f} cm in z, {100 * f.rms_v_mps:.1f} cm/s in z'")
    lines.append(f"combined over {summary['flights']} flight(s) (min/max: {summary['box_from']}):")
    lines.append(f"  {'':8}{'nominal':>10}{'min':>10}{'max':>10}")
    for name, unit in (("m", "kg"), ("tau", "s"), ("zeta", "kg/s"), ("tmax", "N")):
        row = [summary[k][name] for k in ("nominal", "min", "max")]
        lines.append(f"  {name:8}" + "".join(f"{v:10.4f}" for v in row) + f"  {unit}")
    return "\n".join(lines)


def _write_plant(path: Path, summary: dict, g: float, bags: list[str]) -> None:
    box = plant_box(summary, g)
    header = (
        "# Plant identified by `altitude-lqg identify` (SI units, config/plant.yaml layout).\n"
        f"# nominal: median over {summary['flights']} flight(s); min/max: {summary['box_from']}.\n"
        f"# bags: {', '.join(bags)}\n"
    )
    if summary.get("tau_poorly_determined"):
        header += "# tau was poorly determined by the data (see the identify report).\n"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(header + yaml.safe_dump(box.to_yaml_dict(), sort_keys=False))
    except OSError as exc:
        raise UserError(f"cannot write plant file {path}: {exc.strerror or exc}") from None
    load_plant(path)  # what `design --plant` will do; fails loudly here rather than there


def run(args: argparse.Namespace) -> int:
    plant_file = load_plant(args.plant)
    mass = args.mass if args.mass is not None else plant_file.nominal.m
    mass_from = "--mass" if args.mass is not None else f"plant file nominal m ({args.plant or 'config/plant.yaml'})"
    g = plant_file.nominal.g
    plot_dir = Path(args.plot) if args.plot else None
    if plot_dir is not None:
        try:
            plot_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"cannot create plot directory {plot_dir}: {exc.strerror or exc}") from None
    fits: list[FlightFit] = []
    n = len(args.bags)
    # progress for jobs of several bags (a single bag takes well under a second)
    progress = n > 1

    def say(text: str) -> None:
        if progress:
            print(f"{PROG}: {text}", file=sys.stderr, flush=True)

    for i, bag in enumerate(args.bags, 1):
        say(f"[{i}/{n}] {bag}: reading")
        fit_kw = dict(
            mass_from=mass_from,
            alpha1=args.alpha1,
            alpha2=args.alpha2,
            prior=plant_file.nominal,
            keep_trace=plot_dir is not None,
        )
        if is_ulog(bag) or is_px4_bag(bag):
            sig = read_px4(bag, args.source, args.thrust_topic, args.altitude_topic, args.attitude_topic)
            say(f"[{i}/{n}] {bag}: fitting {sig.source} altitude and the thrust curvature")
            fit = fit_px4_flight(sig, mass, args.thrust_model_factor, g=g, **fit_kw)
        else:
            if args.source in PX4_SOURCES or args.attitude_topic or args.thrust_model_factor is not None:
                raise UserError(
                    f"{bag} is not a PX4 log; --source {'/'.join(PX4_SOURCES)}, --attitude-topic and "
                    "--thrust-model-factor apply to PX4 logs only"
                )
            data = load_flight(bag, args.source, args.thrust_topic, args.altitude_topic)
            say(f"[{i}/{n}] {bag}: fitting {data.source} altitude")
            fit = fit_flight(data, mass, g=g, **fit_kw)  # type: ignore[arg-type]
        for w in fit.warnings:
            print(f"{PROG}: warning: {bag}: {w}", file=sys.stderr)
        if plot_dir is not None:
            png = plot_dir / f"{Path(bag).name or 'bag'}_fit.png"
            if any(png.name == f"{Path(b).name}_fit.png" for b in args.bags[: i - 1]):
                png = plot_dir / f"{i:02d}_{Path(bag).name}_fit.png"
            plot_fit(fit, png)
            fit.trace = None
            say(f"[{i}/{n}] wrote {png}")
        fits.append(fit)
    summary = summarize(fits)
    if args.out:
        _write_plant(Path(args.out), summary, g, list(args.bags))
        print(f"{PROG}: wrote plant file {args.out}", file=sys.stderr)
    if args.json:
        out = {"flights": [f.to_json() for f in fits], "combined": summary}
        print(json.dumps(json_safe(out), indent=2, allow_nan=False))
    else:
        print(_report(fits, summary))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        return run(args)
    except UserError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
