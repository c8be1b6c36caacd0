"""The default fused design: the four bounds on the paper's design loop, the flown fused loops' margins on
every Table 1 corner, and the linear noise estimate against the simulated hover."""

from __future__ import annotations

import numpy as np
import pytest

from altitude_lqg.analysis.fused_loop import command_noise_std, corner_margins, flown_margins, fused_loop, gain_ratio
from altitude_lqg.analysis.robustness import analyse
from altitude_lqg.estimation.disturbance_adaptation import AdaptationSettings
from altitude_lqg.estimators.fused import FusedSettings
from altitude_lqg.evaluation.design_search import (
    COMMAND_STD_TARGETS,
    MIN_GAIN_MARGIN_DB,
    MIN_PHASE_MARGIN_DEG,
    analyse_flown,
    fused_model,
    search,
)
from altitude_lqg.plant.model import load_plant
from altitude_lqg.plant.sensors import DEFAULT_SENSORS
from altitude_lqg.sim.closed_loop import simulate_fused
from altitude_lqg.synthesis.design import FUSED_WEIGHTS, design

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


def test_every_flown_fused_loop_is_stable_on_all_corners_and_its_margins_are_as_measured(gains):
    flown = {f.name: f for f in analyse_flown(gains, BOX)}
    assert set(flown) == {"pressure", "slam", "gps+pressure", "all, pressure reference", "gps only"}
    for f in flown.values():
        assert f.stable, f.name
        assert f.gain_margin_upper_db >= MIN_GAIN_MARGIN_DB, (f.name, f.gain_margin_upper_db)
        assert f.gain_margin_lower_db <= -MIN_GAIN_MARGIN_DB, (f.name, f.gain_margin_lower_db)
    # measured with each source's latency (fused at its stamp: SLAM 30 ms, GPS 100 ms; fused_analysis):
    # barometer PM 36.45 deg, SLAM 28.84 (the precise class's stiff position loop, q_z 30), every source
    # 29.20, GPS with the barometer 38.29, GPS alone (its altitude and Doppler velocity) 57.80; without the
    # latency 36.45, 30.16, 30.74, 39.38, 64.03. SLAM alone and every source miss the 30 deg target by 1.2
    # and 0.8 deg (README); the gain margins are +8.5 dB or more (upper) everywhere
    measured = {"pressure": 36.45, "slam": 28.84, "gps+pressure": 38.29, "all, pressure reference": 29.20,
                "gps only": 57.80}
    for name, pm in measured.items():
        assert flown[name].phase_margin_deg == pytest.approx(pm, abs=0.05), name
    assert {n for n, f in flown.items() if f.phase_margin_deg < MIN_PHASE_MARGIN_DEG} == {
        "slam", "all, pressure reference"}
    # issue 10's hover noise targets, on the linear loop at the worst corner (measured 0.0100 / 0.0098); SLAM
    # alone 0.0108 against its 0.01: the stiff position loop that puts its gust peaks at the cascade's costs
    # 8 % over it (issue 24's trade-off, README), so its target is not met and the test says so
    for name, target in COMMAND_STD_TARGETS.items():
        if name == "slam":
            assert target < flown[name].command_std <= 0.0110 and not flown[name].meets
            continue
        assert flown[name].command_std <= target, (name, flown[name].command_std)
        assert flown[name].meets_margins == (name != "slam") and flown[name].meets == (name != "slam")


def test_gps_alone_without_its_velocity_keeps_the_margin_its_slow_trim_was_chosen_for(gains):
    """A receiver that reports no velocity (gps.velocity_noise_std_mps 0): the altitude alone. PM 23.55 deg with
    its 100 ms latency (24.7 without), below the 30 deg target: the GPS class's trim random walk (0.03
    N/sqrt(s)) was raised from 0.003 (PM 30.5 here without the latency) so that the heaviest corner learns
    its trim in flight (README: not met)."""
    no_velocity = {"gps": DEFAULT_SENSORS["gps"].with_(velocity_noise_std_mps=0.0)}
    (gps,) = analyse_flown(gains, BOX, sensors=no_velocity, loops=[("gps only", ("gps",), "gps")])
    print(f"\nGPS alone without its velocity: PM {gps.phase_margin_deg:.1f} deg")
    assert gps.stable and not gps.meets_margins and gps.phase_margin_deg == pytest.approx(23.55, abs=0.05)


def test_the_search_finds_no_neighbour_of_the_default_that_meets_the_flown_margins_with_latency():
    """``design --fused-search``'s rule on the default and a neighbour in the grid (q_z 1 and 3). With each
    source's latency in the flown loops no point meets every requirement: SLAM alone flies the precise
    class's own position weight (q_z 30, fusion.DEFAULT_POSITION_WEIGHT) whatever the searched q_z, PM 28.84
    deg on both, 1.2 deg short of 30 (without the latency 30.2: the search chose the default). The bounds
    (+1.34 dB) and the gain margins (8.46 dB >= 6) are met; the rest is the lead's choice (README)."""
    grid = {"q_z": (1.0, 3.0), "q_v": (30.0,), "q_i": (0.01,), "r": (30.0,)}
    best, points = search(BOX, 1000.0, grid=grid)
    assert len(points) == 2 and best is None
    for p in points:
        assert p.bounds_margin_db == pytest.approx(1.34, abs=0.01) and p.worst_gain_margin_db >= MIN_GAIN_MARGIN_DB
        assert p.worst_phase_margin_deg == pytest.approx(28.84, abs=0.05) and not p.meets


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
    ((gm_up, gm_low, pm_eig),) = corner_margins(gains, model, ("pressure",), "pressure", [BOX.nominal], latency=False)
    assert pm == pytest.approx(pm_eig, abs=0.01)
    assert gm[1] == pytest.approx(gm_up, abs=0.01) and gm[0] == pytest.approx(gm_low, abs=0.01)
    # and the as-flown path (the barometer has no latency: the same loop, margins by frequency response)
    assert flown_margins(gains, model, ("pressure",), "pressure", BOX.nominal, ages={"pressure": 0}) == (
        pytest.approx((gm_up, gm_low, pm_eig), abs=1e-3))
    flown = {f.name: f for f in analyse_flown(gains, BOX, loops=[("pressure", ("pressure",), "pressure")])}
    # the analysed worst is over the corners; the nominal's own margin is larger
    assert pm > flown["pressure"].phase_margin_deg


def test_the_margins_with_latency_agree_with_the_eigenvalues_of_the_delay_states(gains):
    """``flown_margins`` (frequency response with the delays as z^-a, stability by the argument principle)
    against ``margins_from_closed_loop`` on the same loop with SLAM's 30 ms as 30 delay states (69 in all),
    on the heaviest slow-motor corner, and the stability test on both sides of each gain margin. Measured:
    +8.95 / -33.23 dB, 33.89 deg both ways (43.2 -> 41.6 deg on the nominal: the latency's cost)."""
    from altitude_lqg.analysis.fused_loop import _loop_function, _stable, frequency_grid_rad_s, sample_ages
    from altitude_lqg.analysis.robustness import loop_closed_matrix, margins_from_closed_loop

    model = fused_model(gains)
    ages = sample_ages(model, ("slam",))
    assert ages == {"slam": 30}
    plant = BOX.corners()[15]
    loop = fused_loop(gains, model, ("slam",), "slam", plant, ages=ages)
    assert loop.A.shape[0] == 69
    eig = margins_from_closed_loop(loop_closed_matrix(loop), True)
    freq = flown_margins(gains, model, ("slam",), "slam", plant, ages=ages)
    assert freq == pytest.approx(eig, abs=1e-3)
    assert freq == pytest.approx((8.95, -33.23, 33.89), abs=0.01)
    response = _loop_function(gains, model, ("slam",), "slam", plant, (None, 0.0), ages)
    w = frequency_grid_rad_s(gains.dt)
    for db in (freq[0] - 0.2, freq[0] + 0.2, freq[1] + 0.2, freq[1] - 0.2):
        k = 10 ** (db / 20)
        radius = np.max(np.abs(np.linalg.eigvals(loop_closed_matrix(loop)(k))))
        assert _stable(response, w, k) == (radius < 1.0) == (freq[1] < db < freq[0]), db
    # the analysis fuses each sample with the row and variance the filter uses at its age (FusedFilter)
    h = fused_loop(gains, model, ("slam",), "slam", plant, ages=ages)
    at = np.array([0.5, 5.0, 50.0])
    direct = np.array([complex(np.squeeze(h(np.exp(1j * x * gains.dt)))) for x in at])
    np.testing.assert_allclose(response(at), direct, rtol=1e-9)


CALM_ONLY = FusedSettings(adaptation=AdaptationSettings(enabled=False))


@pytest.mark.parametrize("source, rel", [("pressure", 0.012), ("slam", 0.02)])
def test_linear_command_noise_and_trim_match_the_simulated_hover(gains, source, rel):
    """The linear estimate, with the source's latency (SLAM 30 ms, ``sample_ages``), against the simulated
    hover, on the nominal and on the corner the scheduled law scales most (heaviest, weakest motors: c =
    1.50); its hover command is m g / Tmax, the premise of the scheduling. Measured (seeded, offline: the
    same on every run): pressure 0.00663 / 0.00988 simulated against 0.00667 / 0.00997 predicted (-0.7 /
    -0.9 %), SLAM 0.00743 / 0.01133 against 0.00737 / 0.01116 (+0.8 / +1.5 %; without the latency the
    prediction is 0.00717 / 0.01084, +3.6 / +4.5 %); the mean command within 0.014 % of m g / Tmax."""
    from altitude_lqg.analysis.fused_loop import sample_ages

    model = fused_model(gains)
    heavy = max(BOX.corners(), key=lambda p: gain_ratio(gains, p))
    assert gain_ratio(gains, heavy) == pytest.approx(1.497, abs=0.002)
    for plant in (BOX.nominal, heavy):
        predicted = command_noise_std(gains, model, (source,), source, plant, DEFAULT_SENSORS,
                                      ages=sample_ages(model, (source,)))
        # the linear loop is the calm setting: the adaptation off (its rare rises add noise on top)
        res = simulate_fused([plant], gains, 30.0, lambda t: 2.0, sources=(source,), reference=source, seed=3,
                             z0_m=2.0, fused=CALM_ONLY)
        u = res.u[0, res.t >= 10.0]
        assert u.std() == pytest.approx(predicted, rel=rel)
        assert u.mean() == pytest.approx(plant.m * plant.g / plant.tmax, rel=3e-4)


def test_the_hover_command_is_m_g_over_tmax_on_every_corner(gains):
    """The premise of the trim's gain scheduling against its independent reference on nominal + all 16
    corners at once (barometer alone, calm setting, 20 s from 2 m, mean from 8 s): the hover command is
    m g / Tmax of each plant. Measured: within 0.060 % on every one (0.053 % with SLAM)."""
    plants = [BOX.nominal, *BOX.corners()]
    res = simulate_fused(plants, gains, 20.0, lambda t: 2.0, sources=("pressure",), reference="pressure", seed=3,
                         z0_m=2.0, fused=CALM_ONLY, record_every=10)
    u = res.u[:, res.t >= 8.0].mean(axis=1)
    np.testing.assert_allclose(u, [p.m * p.g / p.tmax for p in plants], rtol=0.001)


def test_the_linear_loop_with_latency_predicts_the_simulated_response_to_a_wind_step(gains):
    """The flown loop as analysed (``fused_controller_matrices`` with SLAM's 30 ms, the ZOH plant with its
    wind input zeta / m, closed), its step response by python-control, against ``simulate_fused``'s
    response to a 0.5 m/s updraught at 10 s (the same flight without it subtracted: the same noise), SLAM
    alone, calm setting, nominal and the heaviest slow-motor corner (the 3.5-4 cm it moves stays inside the
    5 cm hover leash). Measured: peaks 3.484 / 3.955 cm simulated against 3.475 / 3.945 cm predicted, RMS
    difference over 6 s 0.09 / 0.11 mm; without the latency 3.19 / 3.61 cm, 1.9 / 2.2 mm."""
    import control
    import scipy.signal

    from altitude_lqg.analysis.fused_loop import fused_controller_matrices, sample_ages
    from altitude_lqg.plant.model import linear_plant

    w0, t0, end = 0.5, 10.0, 16.0
    model = fused_model(gains)
    plants = [BOX.nominal, BOX.corners()[15]]
    kw = dict(sources=("slam",), reference="slam", seed=3, z0_m=2.0, fused=CALM_ONLY, record_every=1)
    gust = simulate_fused(plants, gains, end, lambda t: 2.0, wind=lambda t: w0 if t >= t0 else 0.0, **kw)
    calm = simulate_fused(plants, gains, end, lambda t: 2.0, **kw)
    steps = round((end - t0) / gains.dt)
    for i, plant in enumerate(plants):
        simulated = (gust.z[i] - calm.z[i])[gust.t > t0][:steps]
        a, b, c = linear_plant(plant)
        b_wind = np.array([[0.0], [plant.zeta / plant.m], [0.0]])
        pa, pg, *_ = scipy.signal.cont2discrete((a, np.hstack([b, b_wind]), c, np.zeros((1, 2))), gains.dt, "zoh")
        rms = {}
        for latency in (True, False):
            ak, bk, ck, dk = fused_controller_matrices(
                gains, model, ("slam",), "slam", gain_ratio(gains, plant), setting=("precise", 0.0),
                ages=sample_ages(model, ("slam",)) if latency else None)
            nk = ak.shape[0]
            acl = np.block([[pa - pg[:, :1] @ dk @ c, -pg[:, :1] @ ck], [bk @ c, ak]])
            loop = control.ss(acl, np.vstack([pg[:, 1:], np.zeros((nk, 1))]), np.hstack([c, np.zeros((1, nk))]), 0,
                              gains.dt)
            predicted = w0 * np.squeeze(control.step_response(loop, T=np.arange(simulated.size) * gains.dt).outputs)
            rms[latency] = float(np.sqrt(np.mean((simulated - predicted) ** 2)))
            if latency:
                assert simulated.max() == pytest.approx(predicted.max(), rel=0.005), i
        print(f"\nwind step, SLAM, plant {i}: peak {simulated.max() * 100:.3f} cm, RMS difference "
              f"{rms[True] * 1e3:.3f} mm with the latency, {rms[False] * 1e3:.3f} mm without")
        assert rms[True] < 0.0002 and rms[False] > 0.0015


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

    from altitude_lqg.evaluation.ltr_loop import GustBatch
    from altitude_lqg.plant.wind import Gust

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
# nominal + 16 corners, calm and fastest (the adaptation's level 0 and 1), with each source's latency
# (without it: 30.2 / 22.3, 30.4 / 22.8, 30.7 / 24.5, 36.5 / 26.2, 39.4 / 34.0, 64.0 / 64.0)
SCHEDULED_LOOPS = {
    "SLAM alone": (("slam",), "slam", "precise", 28.84, 20.84),
    "px4 alone": (("px4",), "px4", "precise", 30.42, 22.78),
    "every source": (("pressure", "gps", "slam"), "pressure", "precise", 29.20, 18.87),
    "barometer alone": (("pressure",), "pressure", "barometer", 36.45, 26.22),
    "GPS reference + barometer": (("gps", "pressure"), "gps", "barometer", 38.29, 25.03),
    "GPS alone": (("gps",), "gps", "gps", 57.80, 57.80),
}
# the phase-margin targets these miss as flown (by 1.2 and 0.8 deg calm, 1.1 deg fastest; README)
MISSED = {("SLAM alone", 0.0), ("every source", 0.0), ("every source", 1.0)}


@pytest.mark.parametrize("name", list(SCHEDULED_LOOPS))
def test_every_scheduled_loop_is_stable_and_its_margins_are_as_measured_calm_and_fastest(gains, name) -> None:
    """Issue 24: every loop the schedule and the adaptation can fly is stable on the 16 corners with GM >= 6 dB
    calm and >= 4 dB fastest (measured >= 8.5 and >= 4.3 dB); the targets PM >= 30 deg calm and >= 20 deg
    fastest are met except where ``MISSED`` says (SLAM's 30 ms latency)."""
    sources, reference, cls, pm_calm, pm_fast = SCHEDULED_LOOPS[name]
    model = fused_model(gains)
    plants = [BOX.nominal, *BOX.corners()]
    for level, pm_min, gm_min, measured in ((0.0, 30.0, 6.0, pm_calm), (1.0, 20.0, 4.0, pm_fast)):
        m = np.array(corner_margins(gains, model, sources, reference, plants, setting=(cls, level)))
        pm, gm = m[:, 2].min(), min(m[:, 0].min(), -m[:, 1].max())
        assert pm > 0 and gm >= gm_min, (name, level, pm, gm)
        assert (pm >= pm_min) == ((name, level) not in MISSED), (name, level, pm)
        assert pm == pytest.approx(measured, abs=0.05), (name, level, pm)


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
