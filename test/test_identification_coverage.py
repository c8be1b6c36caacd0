"""The 95 % intervals hold the truth about 95 % of the time in closed loop (issue 12, defect 2).

A CI-sized subset of ``benchmarks/bench_identify.py --plants 200``: plants from the Table 1 box,
60 s climb/descent flights flown on the source they are identified from (its noise drives the thrust
command: the usual case, where the plain sandwich intervals held tau in 91.5 % of 200 flights).
Deterministic (fixed seeds): the bounds are the counts measured here minus one, and the intervals
must stay narrow (median relative half-width), so that coverage cannot come from vacuous widths.
"""

from __future__ import annotations

import numpy as np
import pytest

from altitude_lqg.plant.model import load_plant
from altitude_lqg.testing.synthetic_bags import interval_coverage

PLANTS = 24
# source -> parameter -> (at least this many of PLANTS intervals hold the truth, median half-width at most)
# (measured: pressure 24, 24, 22 of 24 with half-widths 4.4 %, 0.017 %, 1.5 %; SLAM 22, 22, 24 with
# 1.1 %, 0.0048 %, 0.49 %; the 200-plant benchmark: pressure 98.0 / 96.5 / 95.5 %, SLAM 93.5 / 95.5 / 94.0 %)
EXPECTED = {
    "pressure": {"tau": (23, 0.050), "tmax_over_m": (23, 2.0e-4), "zeta_over_m": (21, 0.0175)},
    "slam": {"tau": (21, 0.0135), "tmax_over_m": (21, 6.0e-5), "zeta_over_m": (23, 0.006)},
}


@pytest.mark.parametrize("source", list(EXPECTED))
def test_intervals_cover_the_truth_in_closed_loop(source: str) -> None:
    plants = load_plant().sample(np.random.default_rng(12), PLANTS)
    rows = interval_coverage(plants, source, 60.0, seed=12)
    assert all(r["fit"] is not None for r in rows), [r.get("error") for r in rows]
    failures = []
    for name, (min_covered, max_half_width) in EXPECTED[source].items():
        covered = sum(r[name]["covered"] for r in rows)
        est = [getattr(r["fit"], name) for r in rows]
        half_width = float(np.median([(e.ci95[1] - e.ci95[0]) / 2 / e.value for e in est]))
        print(f"{source} {name}: {covered}/{PLANTS} covered, median relative half-width {half_width:.4g}")
        if covered < min_covered or half_width > max_half_width:
            failures.append((name, covered, half_width))
    assert not failures, failures
