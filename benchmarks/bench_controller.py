"""Benchmark: DigitalController step cost against the 1 ms period, batch cost, and `design` wall time.

    python benchmarks/bench_controller.py [--skip-search]

Prints figures and ratios, asserts nothing (the machine is shared; timings vary with load).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as under `altitude-lqg design`

import argparse
import contextlib
import io
import tempfile
import time

import numpy as np

from altitude_lqg.cli import design as design_cli
from altitude_lqg.estimation.digital_controller import DigitalController
from altitude_lqg.plant.model import PlantParams
from altitude_lqg.synthesis.design import FUSED_WEIGHTS, design


def _best_of(fn, repeats: int = 5) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_scalar(gains, steps: int = 20000) -> float:
    """us per tick of correct() + update() for one vehicle (a measurement every tick: the worst case)."""
    ctl = DigitalController(gains)
    ctl.reset(z=1.0, thrust_n=gains.hover_thrust_n)
    obs = gains.observer_every_tick
    ys = (1.0 + 0.01 * np.random.default_rng(0).standard_normal(steps)).tolist()

    def run() -> None:
        for y in ys:
            ctl.correct(y, obs)
            ctl.update(1.0)

    return _best_of(run) / steps * 1e6


def bench_update_only(gains, steps: int = 20000) -> float:
    ctl = DigitalController(gains)
    ctl.reset(z=1.0, thrust_n=gains.hover_thrust_n)

    def run() -> None:
        for _ in range(steps):
            ctl.update(1.0)

    return _best_of(run) / steps * 1e6


def bench_batch(gains, n: int = 1000, steps: int = 2000) -> float:
    """us per tick for n vehicles (arrays of shape (n,))."""
    ctl = DigitalController(gains, batch=n)
    ctl.reset(z=1.0, thrust_n=gains.hover_thrust_n)
    obs = gains.observer_every_tick
    y = 1.0 + 0.01 * np.random.default_rng(0).standard_normal(n)

    def run() -> None:
        for _ in range(steps):
            ctl.correct(y, obs)
            ctl.update(1.0)

    return _best_of(run, 3) / steps * 1e6


def bench_fused_ticks(gains, seconds: float = 20.0) -> tuple[float, float, float]:
    """(p50, p99, max) us of FusedEstimator.submit + tick in hover with all three sources at their rates,
    GPS samples 100 ms late and SLAM 30 ms (the latency-compensated fusion included)."""
    from altitude_lqg.estimators.fused import FusedEstimator
    from altitude_lqg.estimators.ltr import EstimatorConfig

    est = FusedEstimator(gains, EstimatorConfig(sensor_source="pressure"), None)
    est.flight.start_airborne(2.0)
    rng = np.random.default_rng(0)
    dt = gains.dt
    times = []
    for k in range(round(seconds / dt)):
        t = k * dt
        t0 = time.perf_counter()
        if k % 20 == 0:
            est.submit("pressure", 2.0 + 0.05 * rng.standard_normal(), t, t)
        if k % 200 == 100:
            est.submit("gps", 2.0 + rng.standard_normal(), t - 0.1, t)
        if k % 33 == 0:
            est.submit("slam", 2.0 + 0.01 * rng.standard_normal(), max(t - 0.03, 1e-6), t)
        est.set_setpoint(2.0)
        est.tick(t)
        times.append(time.perf_counter() - t0)
    us = np.array(times[1000:]) * 1e6
    return float(np.percentile(us, 50)), float(np.percentile(us, 99)), float(us.max())


def bench_design(argv: list[str]) -> tuple[float, float]:
    """(wall, CPU) seconds of one in-process `altitude-lqg design` run."""
    with tempfile.TemporaryDirectory() as out:
        t0, c0 = time.perf_counter(), time.process_time()
        with contextlib.redirect_stdout(io.StringIO()):
            code = design_cli.main([*argv, "--out", out])
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if code != 0:
        raise SystemExit(f"design {' '.join(argv)} failed with status {code}")
    return wall, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-search", action="store_true", help="do not time `design --search`")
    args = parser.parse_args()
    gains = design(PlantParams())
    period_us = 1e6 / gains.rate_hz

    s = bench_scalar(gains)
    u = bench_update_only(gains)
    print(f"scalar correct+update: {s:6.2f} us/step = {s / period_us:.4f} of the {period_us:.0f} us period")
    print(f"scalar update only:    {u:6.2f} us/step = {u / period_us:.4f} of the period")
    n = 1000
    b = bench_batch(gains, n)
    print(f"batch n={n}: {b:8.1f} us/step = {b / n:.3f} us per vehicle ({s / (b / n):.1f}x cheaper than scalar)")

    fused = design(PlantParams(), FUSED_WEIGHTS)
    p50, p99, pmax = bench_fused_ticks(fused)
    print(
        f"fused estimator submit+tick (3 sources, GPS 100 ms late): p50 {p50:6.1f} us, p99 {p99:6.1f} us, "
        f"max {pmax:7.1f} us = {p50 / period_us:.3f} / {p99 / period_us:.3f} of the period (targets 50 / 300 us)"
    )

    t_fig, c_fig = bench_design(["--json"])
    t_nofig, c_nofig = bench_design(["--json", "--no-figures"])
    print(f"design, full robustness report + figures:   {t_fig:6.2f} s wall, {c_fig:6.2f} s CPU")
    print(f"design, full robustness report, no figures: {t_nofig:6.2f} s wall, {c_nofig:6.2f} s CPU")
    if not args.skip_search:
        t_s, c_s = bench_design(["--json", "--no-figures", "--search"])
        print(f"design --search (default grid), no figures: {t_s:6.2f} s wall, {c_s:6.2f} s CPU", end="")
        print(f" = {c_s / c_nofig:.1f}x the plain design's CPU time")


if __name__ == "__main__":
    main()
