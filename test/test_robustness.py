"""Robustness analysis: bound arithmetic on known loops, the flown K(z), margins, corners, lifting."""

import math

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.signal
from lifted_loop import fly_lifted_period

from altitude_lqg.analysis.robustness import (
    _monodromy,
    analyse,
    analyse_multirate,
    continuous_loop,
    digital_controller_matrices,
    evaluate_bounds,
    frequency_grid,
    inverse_uncertainty,
    margins,
    response,
    sample_schedule,
)
from altitude_lqg.estimation.digital_controller import DigitalController
from altitude_lqg.plant.model import PlantBox, PlantParams, load_plant
from altitude_lqg.plant.sensors import DEFAULT_SENSORS, AltitudeSensorModel
from altitude_lqg.synthesis.design import design, design_continuous, sensor_observer_gain

# measured (README, `altitude-lqg report`): the paper's design, continuous loop, worst margin per bound [dB]
PAPER_BOUNDS_DB = {"14a": 16.80, "14b": 31.41, "15": -3.42, "19": -4.31}
PAPER_GAIN_MARGIN_DB = 6.7  # upper gain margin of the continuous loop
PAPER_PHASE_MARGIN_DEG = 41.4
BOUND_TOL_DB = 0.01  # README's two decimals


@pytest.fixture(scope="module")
def box() -> PlantBox:
    return load_plant()


@pytest.fixture(scope="module")
def gains(box):
    return design(box.nominal)


@pytest.fixture(scope="module")
def report(gains, box):
    return analyse(gains, box)


def test_bounds_on_an_integrator_loop():
    """L = 100/s: (14a) met by exactly 20 dB, (14b) fails by 14 dB, (15) met by 3 dB, (19) by 1/m."""
    w = frequency_grid("continuous", n=400)
    loop = 100.0 / (1j * w)
    inv_m = np.full(w.shape, 2.0)  # 1/m = 2 (+6 dB): |T| <= 1 everywhere for this loop
    b = evaluate_bounds(w, loop, inv_m)
    assert b["14a"].passed and b["14a"].margin_db == pytest.approx(20.0, abs=1e-9)
    assert not b["14b"].passed and b["14b"].margin_db == pytest.approx(20 * math.log10(0.2), abs=1e-9)
    assert b["15"].passed and b["15"].margin_db == pytest.approx(3.0, abs=1e-3)
    assert b["19"].passed and b["19"].margin_db == pytest.approx(20 * math.log10(2.0), abs=1e-3)


@pytest.mark.parametrize("dt", [None, 1e-3])
def test_uncertainty_of_a_pure_gain_variation(box, dt):
    """Only Tmax varies by +-5 %: G scales with Tmax, so m(w) = 0.05 at every frequency."""
    nom = box.nominal
    lo = PlantParams(m=nom.m, tau=nom.tau, zeta=nom.zeta, tmax=nom.tmax * 0.95)
    hi = PlantParams(m=nom.m, tau=nom.tau, zeta=nom.zeta, tmax=nom.tmax * 1.05)
    w = np.logspace(-2, 3, 50) if dt is None else np.logspace(-2, math.log10(math.pi / dt), 50)
    inv = inverse_uncertainty(PlantBox(nominal=nom, low=lo, high=hi), w, dt)
    np.testing.assert_allclose(inv, 1 / 0.05, rtol=1e-6)


def test_flown_controller_state_space_equals_digital_controller(gains):
    """K(z) from digital_controller_matrices against DigitalController in its linear range (r = 0)."""
    ak, bk, ck, dk = digital_controller_matrices(gains)
    rng = np.random.default_rng(7)
    ctl = DigitalController(gains)
    ctl.reset()
    x = np.zeros(4)
    for y in rng.normal(0.0, 1e-3, 500):  # small: u never saturates
        ctl.correct(float(y), gains.observer_every_tick)
        u = ctl.update(0.0)
        u_ss = -(ck @ x + dk[:, 0] * y).item()
        x = ak @ x + bk[:, 0] * y
        assert u - gains.u_trim == pytest.approx(u_ss, abs=1e-12)
        assert 0.0 < u < 1.0


def test_closed_loop_stable_on_all_16_corners(report):
    assert report.continuous.corners_stable and report.continuous.worst_corner_pole < 0
    assert report.sampled.corners_stable and report.sampled.worst_corner_pole < 1


def test_every_corner_stable_checked_directly(gains, box):
    """Independent of analyse(): eigenvalues of feedback(K G_corner) for each corner, both loops."""
    cont = design_continuous(box.nominal, gains.weights)
    for p in box.corners():
        assert np.max(control.feedback(continuous_loop(cont, p), 1).poles().real) < 0
        gd = control.c2d(control.ss(*_plant_matrices(p), 0), gains.dt, method="zoh")
        kz = control.ss(*digital_controller_matrices(gains), gains.dt)
        assert np.max(np.abs(control.feedback(kz * gd, 1).poles())) < 1


def _plant_matrices(p: PlantParams):
    a = np.array([[0, 1, 0], [0, -p.zeta / p.m, 1 / p.m], [0, 0, -1 / p.tau]])
    b = np.array([[0], [0], [p.tmax / p.tau]])
    return a, b, np.array([[1.0, 0, 0]])


def test_sampled_loop_is_close_to_continuous_at_1khz(report):
    for name, b in report.continuous.bounds.items():
        assert report.sampled.bounds[name].margin_db == pytest.approx(b.margin_db, abs=0.1), name
    mc, ms = report.continuous.margins, report.sampled.margins
    assert ms.phase_margin_deg == pytest.approx(mc.phase_margin_deg, abs=1.0)
    assert ms.gain_margin_upper_db == pytest.approx(mc.gain_margin_upper_db, abs=0.2)


def test_eigenvalue_margins_agree_with_python_control(gains):
    loop = continuous_loop(design_continuous(gains.plant, gains.weights))
    m = margins(loop, frequency_grid("continuous"))
    gm, pm, *_ = control.stability_margins(loop, returnall=True)
    gm_db = 20 * np.log10(np.asarray(gm))
    assert m.gain_margin_upper_db == pytest.approx(gm_db[gm_db > 0].min(), abs=1e-3)
    assert m.gain_margin_lower_db == pytest.approx(gm_db[gm_db < 0].max(), abs=1e-3)
    assert m.phase_margin_deg == pytest.approx(np.min(np.abs(pm)), abs=1e-3)
    # a disk margin is never larger than the classical margins it implies
    assert m.disk_gain_margin_db <= m.gain_margin_upper_db + 1e-9
    assert m.disk_phase_margin_deg <= m.phase_margin_deg + 1e-9


def test_paper_design_figures_are_reported_honestly(report):
    """The paper's weights: low- and high-frequency bounds met, (15) and (19) missed, by the README's margins."""
    for loop in (report.continuous, report.sampled):
        assert loop.bounds["14a"].passed and loop.bounds["14b"].passed
        assert not loop.bounds["15"].passed and not loop.bounds["19"].passed
    for name, want in PAPER_BOUNDS_DB.items():
        assert report.continuous.bounds[name].margin_db == pytest.approx(want, abs=BOUND_TOL_DB), name
    assert report.continuous.margins.gain_margin_upper_db == pytest.approx(PAPER_GAIN_MARGIN_DB, abs=0.05)
    assert report.continuous.margins.phase_margin_deg == pytest.approx(PAPER_PHASE_MARGIN_DEG, abs=0.05)


def _independent_loop(p: PlantParams, weights) -> tuple[np.ndarray, ...]:
    """L(s) = K(s) G(s) of the paper's LQG/LTR, from scratch with scipy: Riccati solutions, controller
    [x_hat, x_I] with x_I' = r - y, loop broken at the plant input; returns (A, B, C, D) of L."""
    a, b, c = _plant_matrices(p)
    aa = np.block([[a, np.zeros((3, 1))], [-c, np.zeros((1, 1))]])
    ba = np.vstack([b, [[0.0]]])
    x = scipy.linalg.solve_continuous_are(aa, ba, np.diag([weights.q_z, weights.q_v, weights.q_t, weights.q_i]),
                                          np.array([[weights.r]]))
    k = (ba.T @ x) / weights.r  # (1, 4)
    qn = weights.mu**2 * np.eye(3) + b @ b.T
    rn = weights.mu**2 * weights.rn0
    pf = scipy.linalg.solve_continuous_are(a.T, c.T, qn, np.array([[rn]]))
    kf = pf @ c.T / rn  # (3, 1)
    ak = np.block([[a - b @ k[:, :3] - kf @ c, -b * k[0, 3]], [np.zeros((1, 4))]])
    bk = np.vstack([kf, [[-1.0]]])
    ck = k
    # series: G then K (u -> y -> K y); L = K G
    al = np.block([[a, np.zeros((3, 4))], [bk @ c, ak]])
    bl = np.vstack([b, np.zeros((4, 1))])
    cl = np.hstack([np.zeros((1, 3)), ck])
    return al, bl, cl, np.zeros((1, 1))


def test_bounds_agree_with_an_independent_scipy_computation(gains, box):
    """The continuous bounds from scipy's freqresp on a separately built loop, corners included, on a grid
    of its own (dense, so its worst cases are the true ones to the README's two decimals)."""
    w = np.unique(np.concatenate([np.logspace(-3, 4, 20000), [1.0, 200.0]]))
    _, loop = scipy.signal.freqresp(scipy.signal.StateSpace(*_independent_loop(box.nominal, gains.weights)), w)
    g = lambda p: scipy.signal.freqresp(scipy.signal.StateSpace(*_plant_matrices(p), 0.0), w)[1]  # noqa: E731
    g0 = g(box.nominal)
    inv_m = np.min([np.abs(g0) / np.abs(g(p) - g0) for p in box.corners()], axis=0)
    db = lambda x: 20 * np.log10(np.abs(x))  # noqa: E731
    t = loop / (1 + loop)
    got = {
        "14a": np.min(db(loop[w <= 1]) - db(10 / w[w <= 1])),
        "14b": np.min(db(20 / w[w >= 200]) - db(loop[w >= 200])),
        "15": np.min(db(1 + loop)) + 3.0,
        "19": np.min(db(inv_m) - db(t)),
    }
    for name, want in PAPER_BOUNDS_DB.items():
        assert got[name] == pytest.approx(want, abs=BOUND_TOL_DB), name
    # the phase margin at the gain crossover of the independent loop
    i = np.flatnonzero(np.diff(np.sign(np.abs(loop) - 1)))[-1]
    pm = 180.0 - abs(np.degrees(np.angle(loop[i])))
    assert pm == pytest.approx(PAPER_PHASE_MARGIN_DEG, abs=0.1)


def test_lifted_loop_with_every_tick_correction_equals_the_lti_analysis(gains, box, report):
    mr = analyse_multirate(gains, box, "tick", gains.rate_hz, gains.observer_every_tick)
    assert mr.period_ticks == 1
    m = report.sampled.margins
    assert mr.gain_margin_upper_db == pytest.approx(m.gain_margin_upper_db, abs=1e-6)
    assert mr.gain_margin_lower_db == pytest.approx(m.gain_margin_lower_db, abs=1e-6)
    assert mr.phase_margin_deg == pytest.approx(m.phase_margin_deg, abs=1e-6)
    assert mr.corners_stable


@pytest.mark.parametrize(("source", "integrate"), [("pressure", False), ("slam", False), ("gps", True)])
def test_lifted_loop_matches_a_simulation_of_the_flown_controller(gains, box, source, integrate):
    """The monodromy matrix against DigitalController flying the linear ZOH plant for periods of the
    sensor schedule (SLAM: 3 samples per 100 ticks, each corrected 30 ticks after it was taken; GPS with
    the estimator's integrate_estimate: the integrator holds z_hat after each correction)."""
    spec = DEFAULT_SENSORS[source]
    obs = sensor_observer_gain(gains, spec.period_s, spec.noise_std_m, spec.input_noise_scale)
    period, samples = sample_schedule(gains.rate_hz, spec.rate_hz)
    lat = round(spec.latency_s / gains.dt)
    monodromy = _monodromy(gains, gains.plant, obs, period, samples, lat, integrate)(1.0)
    state0, state1 = fly_lifted_period(gains, obs, period, samples, lat, integrate)
    np.testing.assert_allclose(monodromy @ state0, state1, rtol=1e-9, atol=1e-13)
    mr = analyse_multirate(gains, box, source, spec.rate_hz, obs, spec.latency_s, integrate)
    assert mr.corners_stable and mr.nominal_radius < 1.0
    assert mr.gain_margin_upper_db > 0 and mr.phase_margin_deg > 0


def test_sample_schedule_matches_the_sensor_model():
    for rate in (50.0, 30.0, 5.0):
        period, ticks = sample_schedule(1000.0, rate)
        model = AltitudeSensorModel(
            DEFAULT_SENSORS["pressure"].with_(rate_hz=rate, noise_std_m=0.01), 1, np.random.default_rng(0), 1e-3
        )
        seen = [k for k in range(3 * period) if model.step(k * 1e-3, np.zeros(1)) is not None]
        expected = [k + j * period for j in range(3) for k in ticks]
        assert seen == expected, rate


def test_response_uses_the_unit_circle_for_discrete_systems(gains):
    g = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], gains.dt)
    w = np.array([1.0, 100.0])
    np.testing.assert_allclose(response(g, w), 1.0 / (np.exp(1j * w * gains.dt) - 0.5))
