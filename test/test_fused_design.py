"""The default fused design: the four bounds on the paper's design loop, the flown fused loops' margins on
every Table 1 corner, and the linear noise estimate against the simulated hover."""

from __future__ import annotations

import numpy as np
import pytest

from altitude_lqg.design import FUSED_WEIGHTS, design
from altitude_lqg.fused_analysis import command_noise_std, fused_loop
from altitude_lqg.fused_design import MIN_GAIN_MARGIN_DB, MIN_PHASE_MARGIN_DEG, analyse_flown, fused_model
from altitude_lqg.model import load_plant
from altitude_lqg.robustness import analyse
from altitude_lqg.sensors import DEFAULT_SENSORS
from altitude_lqg.simulation import simulate_fused

BOX = load_plant()


@pytest.fixture(scope="module")
def gains():
    return design(BOX.nominal, FUSED_WEIGHTS)


def test_default_fused_design_meets_the_four_bounds_on_the_design_loop(gains):
    robust = analyse(gains, BOX, n_w=300)
    for loop in (robust.continuous, robust.sampled):
        margins = {k: b.margin_db for k, b in loop.bounds.items()}
        assert all(m > 0 for m in margins.values()), margins
        assert loop.worst_margin_db == pytest.approx(1.34, abs=0.02)  # the DC cap of (19)


def test_every_flown_fused_loop_holds_its_margins_on_all_corners(gains):
    flown = {f.name: f for f in analyse_flown(gains, BOX)}
    assert set(flown) == {"pressure", "slam", "gps+pressure", "all, pressure reference", "gps only"}
    for f in flown.values():
        assert f.stable, f.name
        assert f.phase_margin_deg >= MIN_PHASE_MARGIN_DEG, (f.name, f.phase_margin_deg)
        assert f.gain_margin_upper_db >= MIN_GAIN_MARGIN_DB, (f.name, f.gain_margin_upper_db)
        assert f.gain_margin_lower_db <= -MIN_GAIN_MARGIN_DB, (f.name, f.gain_margin_lower_db)
    # measured: barometer PM 36.0 deg, SLAM 37.2, GPS with the barometer 36.1, GPS alone 31.5
    assert flown["pressure"].phase_margin_deg == pytest.approx(36.0, abs=1.0)
    assert flown["gps only"].phase_margin_deg == pytest.approx(31.5, abs=1.0)


def test_the_loop_margin_agrees_with_the_frequency_response(gains):
    """An independent check of the eigenvalue-based margins: L(e^jwT) = C (zI - A)^-1 B + D evaluated
    directly, the phase margin read at the gain crossover."""
    loop = fused_loop(gains, fused_model(gains), ("pressure",), "pressure", BOX.nominal)
    a, b, c, d = (np.asarray(m) for m in (loop.A, loop.B, loop.C, loop.D))
    w = np.logspace(-1, 2, 3000)
    eye = np.eye(a.shape[0])
    h = np.array([(c @ np.linalg.solve(np.exp(1j * wi * gains.dt) * eye - a, b) + d)[0, 0] for wi in w])
    cross = np.flatnonzero((np.abs(h[:-1]) >= 1) & (np.abs(h[1:]) < 1))
    pm = 180.0 + np.degrees(np.angle(h[cross[-1]]))
    flown = {f.name: f for f in analyse_flown(gains, BOX, loops=[("pressure", ("pressure",), "pressure")])}
    # the analysed worst is over the corners; the nominal's own margin is larger
    assert pm > flown["pressure"].phase_margin_deg
    assert 40.0 < pm < 60.0


def test_linear_command_noise_matches_the_simulated_hover(gains):
    model = fused_model(gains)
    predicted = command_noise_std(gains, model, ("pressure",), "pressure", BOX.nominal, DEFAULT_SENSORS)
    res = simulate_fused([BOX.nominal], gains, 30.0, lambda t: 2.0, sources=("pressure",), reference="pressure",
                         seed=3, z0_m=2.0)
    measured = res.u[0, res.t >= 10.0].std()
    assert measured == pytest.approx(predicted, rel=0.25)  # measured 0.0121 against 0.0123
