"""The default fused design: the four bounds on the paper's design loop, the flown fused loops' margins on
every Table 1 corner, and the linear noise estimate against the simulated hover."""

from __future__ import annotations

import numpy as np
import pytest

from altitude_lqg.design import FUSED_WEIGHTS, design
from altitude_lqg.disturbance_adaptation import AdaptationSettings
from altitude_lqg.fused_analysis import command_noise_std, corner_margins, fused_loop, gain_ratio
from altitude_lqg.fused_design import (
    COMMAND_STD_TARGETS,
    MIN_GAIN_MARGIN_DB,
    MIN_PHASE_MARGIN_DEG,
    analyse_flown,
    fused_model,
    search,
)
from altitude_lqg.fused_estimator import FusedSettings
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
    # measured: barometer PM 36.5 deg, SLAM 30.2 (the precise class's stiff position loop, q_z 30), every
    # source 30.7, GPS with the barometer 39.4, GPS alone (its altitude and Doppler velocity) 64.0
    assert flown["pressure"].phase_margin_deg == pytest.approx(36.5, abs=1.0)
    assert flown["slam"].phase_margin_deg == pytest.approx(30.2, abs=1.0)
    assert flown["gps+pressure"].phase_margin_deg == pytest.approx(39.4, abs=1.0)
    assert flown["gps only"].phase_margin_deg == pytest.approx(64.0, abs=1.0)
    # issue 10's hover noise targets, on the linear loop at the worst corner (measured 0.0100 / 0.0098); SLAM
    # alone 0.0108 against its 0.01: the stiff position loop that puts its gust peaks at the cascade's costs
    # 8 % over it (issue 24's trade-off, README), so its target is not met and the test says so
    for name, target in COMMAND_STD_TARGETS.items():
        if name == "slam":
            assert target < flown[name].command_std <= 0.0110 and not flown[name].meets
            continue
        assert flown[name].command_std <= target, (name, flown[name].command_std)
        assert flown[name].meets


def test_gps_alone_without_its_velocity_keeps_the_margin_its_slow_trim_was_chosen_for(gains):
    """A receiver that reports no velocity (gps.velocity_noise_std_mps 0): the altitude alone. PM 24.7 deg, below
    the 30 deg target: the GPS class's trim random walk (0.03 N/sqrt(s)) was raised from 0.003 (PM 30.5 here)
    so that the heaviest corner learns its trim in flight (README: not met)."""
    no_velocity = {"gps": DEFAULT_SENSORS["gps"].with_(velocity_noise_std_mps=0.0)}
    (gps,) = analyse_flown(gains, BOX, sensors=no_velocity, loops=[("gps only", ("gps",), "gps")])
    print(f"\nGPS alone without its velocity: PM {gps.phase_margin_deg:.1f} deg")
    assert gps.stable and not gps.meets_margins and gps.phase_margin_deg == pytest.approx(24.7, abs=1.0)


def test_the_search_re_derives_the_default_from_its_neighbours():
    """``design --fused-search``'s rule on the default and its neighbours in the grid: the default is the
    point that meets everything with the fastest slowest mode (the full grid: 72 points, 75 s)."""
    grid = {"q_z": (1.0, 3.0, 10.0), "q_v": (30.0,), "q_i": (0.01,), "r": (30.0,)}
    best, points = search(BOX, 1000.0, grid=grid)
    assert len(points) == 3
    assert best is not None and best.weights == FUSED_WEIGHTS


def test_the_loop_margin_agrees_with_the_frequency_response(gains):
    """An independent check of the eigenvalue-based margins (``corner_margins``): L(e^jwT) = C (zI - A)^-1 B + D
    evaluated directly on the nominal, the phase margin read at the gain crossover and the two gain margins
    where L crosses the negative real axis (the loop is conditionally stable: a lower margin too).
    Measured: 47.42 deg, +17.99 / -27.12 dB both ways, within 1e-4 (the grid's interpolation)."""
    model = fused_model(gains)
    loop = fused_loop(gains, model, ("pressure",), "pressure", BOX.nominal)
    a, b, c, d = (np.asarray(m) for m in (loop.A, loop.B, loop.C, loop.D))
    w = np.logspace(-1, 2, 3000)
    eye = np.eye(a.shape[0])
    h = np.array([(c @ np.linalg.solve(np.exp(1j * wi * gains.dt) * eye - a, b) + d)[0, 0] for wi in w])

    def between(x0, x1, y0, y1, at=0.0):  # linear interpolation between grid points
        return y0 + (y1 - y0) * (at - x0) / (x1 - x0)

    mag_db = 20 * np.log10(np.abs(h))
    (i,) = np.flatnonzero((mag_db[:-1] >= 0) & (mag_db[1:] < 0))  # one gain crossover
    pm = 180.0 + between(mag_db[i], mag_db[i + 1], *np.degrees(np.angle(h[i : i + 2])))
    real_axis = [j for j in np.flatnonzero(np.sign(h.imag[:-1]) != np.sign(h.imag[1:])) if h.real[j] < 0]
    gm = sorted(-20 * np.log10(-between(h.imag[j], h.imag[j + 1], h.real[j], h.real[j + 1])) for j in real_axis)
    assert len(gm) == 2  # one crossing below -1 (lower margin) and one inside the unit circle (upper)
    ((gm_up, gm_low, pm_eig),) = corner_margins(gains, model, ("pressure",), "pressure", [BOX.nominal])
    assert pm == pytest.approx(pm_eig, abs=0.01)
    assert gm[1] == pytest.approx(gm_up, abs=0.01) and gm[0] == pytest.approx(gm_low, abs=0.01)
    flown = {f.name: f for f in analyse_flown(gains, BOX, loops=[("pressure", ("pressure",), "pressure")])}
    # the analysed worst is over the corners; the nominal's own margin is larger
    assert pm > flown["pressure"].phase_margin_deg


CALM_ONLY = FusedSettings(adaptation=AdaptationSettings(enabled=False))


@pytest.mark.parametrize("source", ["pressure", "slam"])
def test_linear_command_noise_and_trim_match_the_simulated_hover(gains, source):
    """The linear estimate against the simulated hover, on the nominal and on the corner the scheduled law
    scales most (heaviest, weakest motors: c = 1.50); its hover command is m g / Tmax, the premise of the
    scheduling. Measured: pressure 0.0067 / 0.0099 simulated against 0.0067 / 0.0100 predicted, SLAM
    0.0057 / 0.0087 against 0.0056 / 0.0085."""
    model = fused_model(gains)
    heavy = max(BOX.corners(), key=lambda p: gain_ratio(gains, p))
    assert gain_ratio(gains, heavy) == pytest.approx(1.497, abs=0.002)
    for plant in (BOX.nominal, heavy):
        predicted = command_noise_std(gains, model, (source,), source, plant, DEFAULT_SENSORS)
        # the linear loop is the calm setting: the adaptation off (its rare rises add noise on top)
        res = simulate_fused([plant], gains, 30.0, lambda t: 2.0, sources=(source,), reference=source, seed=3,
                             z0_m=2.0, fused=CALM_ONLY)
        u = res.u[0, res.t >= 10.0]
        assert u.std() == pytest.approx(predicted, rel=0.06)
        assert u.mean() == pytest.approx(plant.m * plant.g / plant.tmax, rel=0.002)


def test_a_batch_started_in_the_air_flies_each_vehicle_as_alone(gains):
    """``z0_m`` > 0 with several vehicles (a batch's trajectory once held one scalar state and could not
    step with them): each vehicle of the batch flies as it does alone with its noise streams."""
    plants = [BOX.nominal, *BOX.corners()[11:13]]
    kw = dict(sources=("slam",), reference="slam", z0_m=2.0)
    batch = simulate_fused(plants, gains, 3.0, lambda t: 2.0, noise_seeds=[[4, i] for i in range(3)], **kw)
    for i, plant in enumerate(plants):
        alone = simulate_fused([plant], gains, 3.0, lambda t: 2.0, noise_seeds=[[4, i]], **kw)
        np.testing.assert_allclose(batch.z[i], alone.z[0], rtol=0, atol=1e-9)
    assert np.all(batch.z[:, -1] > 1.0)


def test_the_precise_position_weight_trades_command_noise_for_gust_peaks(gains) -> None:
    """``precise_position_weight`` moves the default along its front (docs/nodes.md): on SLAM alone a stiffer
    position loop is pushed less far by the 4 m/s, 2 s gust and its calm command is noisier (nominal plant;
    measured: q_z 3 12.6 cm, std 0.0058; q_z 30 11.6 cm, 0.0072: in a strong gust the adaptation's fast setting
    does most of the work, the weight matters most for the small gusts, docs/nodes.md)."""
    import dataclasses

    from altitude_lqg.evaluation import GustBatch
    from altitude_lqg.wind import Gust

    figures = {}
    for q in (3.0, 30.0):
        fs = dataclasses.replace(FusedSettings(), position_weight={"precise": q, "barometer": 0.0, "gps": 0.0})
        calm = simulate_fused([BOX.nominal], gains, 20.0, lambda t: 10.0, sources=("slam",), reference="slam",
                              seed=3, z0_m=10.0, fused=fs)
        gust = simulate_fused([BOX.nominal], gains, 20.0, lambda t: 10.0, sources=("slam",), reference="slam",
                              seed=3, z0_m=10.0, fused=fs, wind=GustBatch([Gust(12.0, 2.0, 4.0)]).step)
        before = gust.z[0, (gust.t >= 10.0) & (gust.t < 12.0)].mean()
        figures[q] = (float(np.abs(gust.z[0, gust.t >= 12.0] - before).max()), float(calm.u[0, calm.t >= 10.0].std()))
    print(f"\nSLAM alone: q_z 3 peak {figures[3.0][0] * 100:.1f} cm, std {figures[3.0][1]:.4f}; q_z 30 peak "
          f"{figures[30.0][0] * 100:.1f} cm, std {figures[30.0][1]:.4f}")
    assert figures[30.0][0] < 0.95 * figures[3.0][0]
    assert figures[30.0][1] > 1.15 * figures[3.0][1]


# every linear loop the default can fly: (sources, reference, schedule class) -> measured worst PM [deg] over
# nominal + 16 corners, calm and fastest (the adaptation's level 0 and 1)
SCHEDULED_LOOPS = {
    "SLAM alone": (("slam",), "slam", "precise", 30.2, 22.3),
    "px4 alone": (("px4",), "px4", "precise", 30.4, 22.8),
    "every source": (("pressure", "gps", "slam"), "pressure", "precise", 30.7, 24.5),
    "barometer alone": (("pressure",), "pressure", "barometer", 36.5, 26.2),
    "GPS reference + barometer": (("gps", "pressure"), "gps", "barometer", 39.4, 34.0),
    "GPS alone": (("gps",), "gps", "gps", 64.0, 64.0),
}


@pytest.mark.parametrize("name", list(SCHEDULED_LOOPS))
def test_every_scheduled_loop_holds_its_margins_calm_and_fastest(gains, name) -> None:
    """Issue 24: every loop the schedule and the adaptation can fly is stable on the 16 corners; the calm one
    with PM >= 30 deg and GM >= 6 dB, the fastest with PM >= 20 deg and GM >= 4 dB."""
    from altitude_lqg.fused_analysis import corner_margins

    sources, reference, cls, pm_calm, pm_fast = SCHEDULED_LOOPS[name]
    model = fused_model(gains)
    plants = [BOX.nominal, *BOX.corners()]
    for level, pm_min, gm_min, measured in ((0.0, 30.0, 6.0, pm_calm), (1.0, 20.0, 4.0, pm_fast)):
        m = np.array(corner_margins(gains, model, sources, reference, plants, setting=(cls, level)))
        pm, gm = m[:, 2].min(), min(m[:, 0].min(), -m[:, 1].max())
        assert pm >= pm_min and gm >= gm_min, (name, level, pm, gm)
        assert pm == pytest.approx(measured, abs=0.5), (name, level, pm)


def test_the_adaptation_does_not_chatter_in_calm_air() -> None:
    """Calm hover with sensor noise, 70 s, nominal + 16 corners, every source fused: at most one rise per
    vehicle (the start in the air with the nominal trim guess: the corners' trim is learnt), and from 20 s on
    the level sits at the calm setting (above 0.05 at most 1 % of the time)."""
    gains = design(BOX.nominal, FUSED_WEIGHTS)
    res = simulate_fused([BOX.nominal, *BOX.corners()], gains, 70.0, lambda t: 2.0, seed=4, z0_m=2.0,
                         record_every=10)
    w = res.extra["w"][:, res.t >= 20.0]
    rises = res.extra["count_adaptation_rises"]
    print(f"\ncalm air: rises per vehicle {rises.astype(int).tolist()}, level > 0.05 at most "
          f"{(w > 0.05).mean(axis=1).max() * 100:.2f} % of the time")
    assert rises.max() <= 1 and (w > 0.05).mean(axis=1).max() <= 0.01
