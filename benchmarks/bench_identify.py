"""Benchmark: time to identify 10 flights of 60 s each (issue 4 target: under 10 s on 2 cores), and
the coverage of the 95 % intervals over many plants (issue 12, defect 2).

Speed (default): simulates 10 closed-loop climb/descent flights of plants drawn from the Table 1 box
(one batch), writes them as rosbag2 bags (not timed), then times `identify` over all 10 bags end to
end (bag reading, conversion, fit, intervals, summary) and prints the per-flight errors.

Coverage (``--plants N``, N >= 200 for a figure that tells 95 % from 85 %): N plants from the box,
each flown in closed loop on the source it is identified from (the usual case), 60 s each, fitted
in memory (no bags); prints per source and parameter how many 95 % intervals hold the truth, with
the binomial 95 % range of that fraction.

    python benchmarks/bench_identify.py [--source pressure|gps|slam] [--storage sqlite3|mcap] [--bags DIR]
    python benchmarks/bench_identify.py --plants 200 [--sources pressure,slam,gps]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from altitude_lqg.cli import identify as identification_cli
from altitude_lqg.plant.model import load_plant
from altitude_lqg.plant.sensors import ONBOARD_SOURCES as SOURCES
from altitude_lqg.testing.synthetic_bags import STORAGES, simulate_flights, write_flight_bag

TARGET_S = 10.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", choices=SOURCES, default="pressure", help="altitude source identified from")
    ap.add_argument("--storage", choices=list(STORAGES), default="sqlite3")
    ap.add_argument("--flights", type=int, default=10)
    ap.add_argument("--duration", type=float, default=60.0, help="seconds per flight")
    ap.add_argument("--bags", help="directory to keep the bags in (default: a temporary one)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--alpha1", default="0", help="passed to identify (default 0, identify's; the paper's 1)")
    ap.add_argument("--alpha2", default="0", help="passed to identify (default 0, identify's; the paper's 0.5)")
    ap.add_argument("--plants", type=int, help="coverage mode: this many plants per source")
    ap.add_argument("--sources", default=",".join(SOURCES), help="coverage mode: sources, comma separated")
    args = ap.parse_args()
    if args.plants:
        return coverage(args)

    box = load_plant()
    plants = box.sample(np.random.default_rng(args.seed), args.flights)
    t0 = time.perf_counter()
    flights = simulate_flights(plants, args.duration, "pressure", seed=args.seed)
    t_sim = time.perf_counter() - t0
    with contextlib.ExitStack() as stack:
        root = Path(args.bags) if args.bags else Path(stack.enter_context(tempfile.TemporaryDirectory()))
        root.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        bags = []
        for i, f in enumerate(flights):
            path = root / f"flight_{i:02d}"
            if not path.exists():
                write_flight_bag(path, f, args.storage)
            bags.append(str(path))
        t_write = time.perf_counter() - t0
        size_mb = sum(p.stat().st_size for b in bags for p in Path(b).iterdir()) / 1e6
        print(
            f"setup: simulated {args.flights} x {args.duration:.0f} s in {t_sim:.1f} s, "
            f"wrote {args.storage} bags ({size_mb:.0f} MB) in {t_write:.1f} s (not timed below)"
        )

        out, err = io.StringIO(), io.StringIO()
        cpu0 = resource.getrusage(resource.RUSAGE_SELF)
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = identification_cli.main(
                [*bags, "--source", args.source, "--alpha1", args.alpha1, "--alpha2", args.alpha2, "--json"]
            )
        wall = time.perf_counter() - t0
        cpu1 = resource.getrusage(resource.RUSAGE_SELF)
        if rc != 0:
            print(err.getvalue(), file=sys.stderr)
            return rc
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    doc = json.loads(out.getvalue())
    print(f"\n{'flight':<10}{'tau true':>9}{'est':>8}{'95 % CI':>18}{'err':>8}  {'Tmax/m err':>10}  {'zeta/m err':>10}")
    errs = {"tau": [], "a": [], "b": []}
    for f, p in zip(doc["flights"], plants, strict=True):
        e_tau = f["tau"] / p.tau - 1
        e_a = f["tmax_over_m"] / (p.tmax / p.m) - 1
        e_b = f["zeta_over_m"] / (p.zeta / p.m) - 1
        errs["tau"].append(e_tau)
        errs["a"].append(e_a)
        errs["b"].append(e_b)
        lo, hi = f["tau_ci95"]
        flag = " poor" if f["tau_poorly_determined"] else ""
        print(
            f"{Path(f['bag']).name:<10}{p.tau:9.4f}{f['tau']:8.4f}   [{lo:.4f}, {hi:.4f}]{100 * e_tau:+7.1f}%"
            f"  {100 * e_a:+9.3f}%  {100 * e_b:+9.2f}%{flag}"
        )
    worst = {k: 100 * float(np.max(np.abs(v))) for k, v in errs.items()}
    print(f"\nmax |error|: tau {worst['tau']:.1f} %, Tmax/m {worst['a']:.3f} %, zeta/m {worst['b']:.2f} %")
    print(
        f"identify {args.flights} flights x {args.duration:.0f} s ({args.source}, {args.storage}): "
        f"{wall:.2f} s wall, {cpu:.2f} s CPU, {wall / args.flights:.2f} s per flight; "
        f"target {TARGET_S:.0f} s -> {wall / TARGET_S:.2f} of the budget "
        f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)"
    )
    return 0


def coverage(args: argparse.Namespace) -> int:
    import scipy.stats

    from altitude_lqg.testing.synthetic_bags import interval_coverage

    plants = load_plant().sample(np.random.default_rng(args.seed), args.plants)
    print(
        f"coverage of the 95 % intervals: {args.plants} plants from the Table 1 box, {args.duration:.0f} s each, "
        f"flown on the source identified from, alpha1 {args.alpha1}, alpha2 {args.alpha2}"
    )
    head = f"{'source':<10}{'parameter':<13}{'covered':>9}{'fraction':>10}{'binomial 95 %':>17}"
    print(head + f"{'flagged':>9}{'median |err|':>14}")
    t0 = time.perf_counter()
    for source in args.sources.split(","):
        rows = interval_coverage(
            plants, source, args.duration, seed=args.seed, alpha1=float(args.alpha1), alpha2=float(args.alpha2)
        )
        failed = [r for r in rows if r["fit"] is None]
        rows = [r for r in rows if r["fit"] is not None]
        if failed:
            print(f"{source:<10}{len(failed)} of {args.plants} flights not identified, e.g.: {failed[0]['error']}")
        for name, flag in (("tau", "tau_flagged"), ("tmax_over_m", None), ("zeta_over_m", "zeta_flagged")):
            k = sum(r[name]["covered"] for r in rows)
            n = len(rows)
            lo = scipy.stats.beta.ppf(0.025, k, n - k + 1) if k else 0.0
            hi = scipy.stats.beta.ppf(0.975, k + 1, n - k) if k < n else 1.0
            flagged = sum(r[flag] for r in rows) if flag else 0
            err = float(np.median([abs(r[name]["error"]) for r in rows]))
            print(
                f"{source:<10}{name:<13}{k:>5}/{n:<3}{100 * k / n:>9.1f}%   [{100 * lo:5.1f}, {100 * hi:5.1f}] %"
                f"{flagged:>9}{100 * err:>13.2f}%"
            )
    print(f"({time.perf_counter() - t0:.0f} s; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
