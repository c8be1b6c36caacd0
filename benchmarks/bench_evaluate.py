"""Benchmark: the vectorised Monte Carlo (corners + N draws x 20 s at 1 kHz) for both controllers.

    python benchmarks/bench_evaluate.py [--draws 1000] [--duration 20] [--profile]

Prints the wall time per controller and the ratio draw-seconds simulated per wall second (the
issue's target: 1000 draws x 20 s in about 30 s, i.e. about 670 draw-s/s). Figures, not assertions:
the machine is shared, so the numbers vary with load (the CPU time is printed next to the wall time).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

from altitude_lqg.evaluation.fused_loop import FusedScenario
from altitude_lqg.evaluation.fused_loop import monte_carlo as fused_mc
from altitude_lqg.evaluation.ltr_loop import CONTROLLERS, StepScenario, monte_carlo
from altitude_lqg.plant.model import load_plant
from altitude_lqg.plant.sensors import DEFAULT_SENSORS
from altitude_lqg.synthesis.design import FUSED_WEIGHTS, design


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=1000)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--profile", action="store_true", help="print the 12 most expensive functions")
    args = ap.parse_args()
    box = load_plant()
    gains = design(box.nominal)
    d = args.duration
    sc = StepScenario(duration_s=d, step_time_s=d / 2, hover_window_s=(0.3 * d, 0.5 * d), stable_window_s=0.2 * d)
    cpu_of: dict[str, float] = {}
    for kind in CONTROLLERS:
        prof = cProfile.Profile() if args.profile else None
        w0, c0 = time.perf_counter(), time.process_time()
        if prof:
            prof.enable()
        mc = monte_carlo(box, gains, kind, DEFAULT_SENSORS["pressure"], args.draws, seed=0, scenario=sc)
        if prof:
            prof.disable()
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        cpu_of[kind] = cpu
        n = len(mc.plants)
        ticks = round(args.duration * gains.rate_hz)
        print(
            f"{kind:8s}: {n} vehicles x {args.duration:g} s at {gains.rate_hz:g} Hz: wall {wall:.1f} s "
            f"(cpu {cpu:.1f} s), {n * args.duration / wall:.0f} draw-s per wall s, "
            f"{wall / ticks * 1e6:.0f} us per tick for the batch, stable {mc.summary['stable_fraction']:.3f}"
        )
        if prof:
            pstats.Stats(prof).sort_stats("tottime").print_stats(12)
    # the fused estimator with the flight controller, every source present (GPS the reference), the same
    # vehicles and duration: take-off at 1 s, a step at half time, no landing within the run
    fused = design(box.nominal, FUSED_WEIGHTS)
    fsc = FusedScenario(step_s=d / 2, land_s=d + 1.0, duration_s=d, record_every=10)
    w0, c0 = time.perf_counter(), time.process_time()
    res = fused_mc(box, fused, ("pressure", "gps", "slam"), "gps", args.draws, 0, fsc)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    n = res["summary"]["draws"]
    ticks = round(args.duration * fused.rate_hz)
    print(
        f"fused   : {n} vehicles x {args.duration:g} s at {fused.rate_hz:g} Hz: wall {wall:.1f} s "
        f"(cpu {cpu:.1f} s), {n * args.duration / wall:.0f} draw-s per wall s, "
        f"{wall / ticks * 1e6:.0f} us per tick for the batch"
    )
    ltr = cpu_of[CONTROLLERS[0]]
    print(f"fused / {CONTROLLERS[0]} CPU time in this run: {cpu / ltr:.2f}x (issue 29's target: at most 1.2x)")


if __name__ == "__main__":
    main()
