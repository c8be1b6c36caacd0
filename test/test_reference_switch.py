"""Issue 9's reference-switch matrix: in hover, the height reference moved in all six directions between
the barometer, GPS and SLAM (every source present and fused), on the 16 Table 1 corners.

Each switched flight is compared with the same flight, same noise streams, without the switch: the
difference is what the switch does. Pinning another source's bias conditions the filter on what it
already estimates, so the estimate cannot jump (``fusion.py``).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from altitude_lqg.plant.model import load_plant
from altitude_lqg.sim.closed_loop import simulate_fused
from altitude_lqg.synthesis.design import FUSED_WEIGHTS, design

BOX = load_plant()
SOURCES = ("pressure", "gps", "slam")
T_SWITCH, END, HOVER_M = 17.0, 37.0, 2.0  # the take-off trajectory (at most 1.5 m/s^2) ends by 10 s


def _setpoint(t: float) -> float:
    return 0.0 if t < 1.0 else HOVER_M


@pytest.fixture(scope="module")
def flights() -> dict:
    gains = design(BOX.nominal, FUSED_WEIGHTS)
    runs = {}
    for a in SOURCES:
        runs[a, a] = simulate_fused(BOX.corners(), gains, END, _setpoint, reference=a, seed=5)
    for a, b in itertools.permutations(SOURCES, 2):
        runs[a, b] = simulate_fused(
            BOX.corners(), gains, END, _setpoint, reference=a, seed=5, reference_switches=[(T_SWITCH, b)]
        )
    return runs


@pytest.mark.parametrize("a, b", list(itertools.permutations(SOURCES, 2)))
def test_switching_the_reference_in_hover_moves_nothing(flights, a, b) -> None:
    sw, base = flights[a, b], flights[a, a]
    t = sw.t
    after = t >= T_SWITCH
    dz = sw.z[:, after] - base.z[:, after]
    shift = dz[:, t[after] >= END - 10.0].mean(axis=1)
    near = (t >= T_SWITCH - 0.5) & (t < T_SWITCH + 0.5)
    step = np.abs(np.diff(sw.u[:, near], axis=1)).max(axis=1)
    before = sw.z[:, (t >= T_SWITCH - 4.0) & (t < T_SWITCH)].mean(axis=1)
    rms = np.sqrt(np.mean((sw.z[:, after] - before[:, None]) ** 2, axis=1))
    print(
        f"\n{a} -> {b}, 16 corners: shift {np.abs(shift).max() * 100:.2f} cm, peak {np.abs(dz).max() * 100:.2f} cm "
        f"(against the same flight unswitched), thrust step {step.max():.4f}, RMS about before {rms.max() * 100:.2f} cm"
    )
    # issue 9's targets: mean shift <= 5 cm, peak <= 10 cm, thrust step <= 0.02; after a switch to GPS
    # 5 cm RMS about the hover before. Measured (seed 5, deterministic): the switch's own effect 0.00-0.49 cm
    # mean, 0.00-0.62 cm peak (a switch between GPS and SLAM: none); the largest step is the hover's own
    # (0.0023-0.0024 on the corners the precise class's stiff position loop flies); the RMS about the
    # hover before 0.45-0.54 cm
    assert np.abs(shift).max() <= 0.0052
    assert np.abs(dz).max() <= 0.0065
    assert step.max() <= 0.0025
    assert rms.max() <= 0.006
