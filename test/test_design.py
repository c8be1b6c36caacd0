"""LQG/LTR synthesis against an independent transcription of the paper's equations (no design.py code)."""

import math

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from altitude_lqg.analysis.robustness import digital_controller_ss, response
from altitude_lqg.core.errors import UserError
from altitude_lqg.plant.model import PlantParams, load_plant
from altitude_lqg.synthesis.design import DesignWeights, design, design_continuous, digital_gains, observer_gain

# Table 1 nominal, typed in again from the paper rather than taken from model.py
M, TAU, ZETA, TMAX = 1.7, 0.0487, 0.4286, 43.5417
Q_PAPER = np.diag([1.0, 0.1, 0.0, 0.5])
R_PAPER = 1e-2
MU_PAPER = 1e-2


def paper_matrices():
    """Eqs (7)-(9) in deviation coordinates, x = [z, z', T, x_I], u = Tc - u_trim."""
    a = np.array([[0, 1, 0], [0, -ZETA / M, 1 / M], [0, 0, -1 / TAU]], dtype=float)
    b = np.array([[0.0], [0.0], [TMAX / TAU]])
    c = np.array([[1.0, 0.0, 0.0]])
    aa = np.block([[a, np.zeros((3, 1))], [-c, np.zeros((1, 1))]])
    ba = np.vstack([b, [[0.0]]])
    return a, b, c, aa, ba


def independent_gains():
    a, b, c, aa, ba = paper_matrices()
    x = scipy.linalg.solve_continuous_are(aa, ba, Q_PAPER, np.array([[R_PAPER]]))
    k = (ba.T @ x / R_PAPER).ravel()
    qn = MU_PAPER**2 * np.eye(3) + b @ b.T
    rn = MU_PAPER**2 * 1.0
    p = scipy.linalg.solve_continuous_are(a.T, c.T, qn, np.array([[rn]]))
    kf = (p @ c.T / rn).ravel()
    return k, kf, x, p, qn, rn


@pytest.fixture(scope="module")
def paper_design():
    return design_continuous(PlantParams(m=M, tau=TAU, zeta=ZETA, tmax=TMAX), DesignWeights())


def test_gains_equal_an_independent_riccati_solution(paper_design):
    k, kf, _, _, _, _ = independent_gains()
    np.testing.assert_allclose(paper_design.k, k, rtol=1e-6)
    np.testing.assert_allclose(paper_design.kf, kf, rtol=1e-6)
    # the figures quoted in the common brief (3 significant digits)
    np.testing.assert_allclose(paper_design.k, [12.29, 3.576, 0.04937, -7.071], rtol=1e-3)
    np.testing.assert_allclose(paper_design.kf, [57.78, 1668.6, 30652], rtol=1e-3)


def test_riccati_residuals_are_small(paper_design):
    d = paper_design
    w = d.weights
    x = d.x_riccati
    ri = 1.0 / w.r
    res = d.a_aug.T @ x + x @ d.a_aug - ri * x @ d.b_aug @ d.b_aug.T @ x + w.q
    scale = np.linalg.norm(d.a_aug.T @ x) + np.linalg.norm(w.q)
    assert np.linalg.norm(res) / scale < 1e-9
    p = d.p_riccati
    res_f = d.a @ p + p @ d.a.T - p @ d.c.T @ d.c @ p / d.rn + d.qn
    scale_f = np.linalg.norm(d.a @ p) + np.linalg.norm(d.qn)
    assert np.linalg.norm(res_f) / scale_f < 1e-9
    # stabilising solutions: closed-loop matrices Hurwitz
    assert np.max(np.linalg.eigvals(d.a_aug - d.b_aug @ d.k[None, :]).real) < 0
    assert np.max(np.linalg.eigvals(d.a - d.kf[:, None] @ d.c).real) < 0


def test_discrete_lqr_gain_solves_the_discrete_riccati_equation():
    g = design(PlantParams())
    a, b, c, _, _ = paper_matrices()
    dt = 1e-3
    phi, gam, *_ = scipy.signal.cont2discrete((a, b, c, np.zeros((1, 1))), dt, method="zoh")
    phi_a = np.block([[phi, np.zeros((3, 1))], [-dt * c, np.ones((1, 1))]])
    gam_a = np.vstack([gam, [[0.0]]])
    q, r = Q_PAPER * dt, np.array([[R_PAPER * dt]])
    x = scipy.linalg.solve_discrete_are(phi_a, gam_a, q, r)
    kd = np.linalg.solve(r + gam_a.T @ x @ gam_a, gam_a.T @ x @ phi_a).ravel()
    np.testing.assert_allclose(g.kd, kd, rtol=1e-6)
    np.testing.assert_allclose(g.phi, phi, rtol=1e-12, atol=1e-15)
    # at 1 kHz the discrete gain is within a few percent of the continuous one (dt -> 0 limit)
    np.testing.assert_allclose(g.kd, g.k_continuous, rtol=0.05)


def test_every_tick_observer_is_the_discrete_equivalent_of_the_continuous_filter():
    """A Kalman filter sampled every dt with noise variance Rn/dt converges to the continuous one."""
    d = design_continuous(PlantParams())
    errors = []
    for dt in (1e-3, 1e-4):
        obs = observer_gain(d, dt, math.sqrt(d.rn / dt))
        rel = np.max(np.abs(np.asarray(obs.l) / dt / d.kf - 1.0))
        assert rel < 40 * dt  # about 3 % at 1 kHz
        errors.append(rel)
    assert errors[1] < errors[0] / 5  # converges (first order in dt)


def test_digital_controller_matches_the_continuous_one_at_low_frequency(paper_design):
    """K(z) (the flown controller) against K(s) for w <= 10 rad/s: magnitude and phase."""
    g = digital_gains(paper_design)
    w = np.logspace(-3, 1, 60)
    ks = response(paper_design.controller_ss(), w)
    kz = response(digital_controller_ss(g), w)
    ratio = kz / ks
    assert np.max(np.abs(np.abs(ratio) - 1.0)) < 0.01
    assert np.max(np.abs(np.angle(ratio, deg=True))) < 1.0
    # and both are integrating controllers: |K| grows like 1/w at low frequency
    assert abs(kz[0]) / abs(kz[5]) == pytest.approx(w[5] / w[0], rel=0.02)


def test_trim_and_design_plant_follow_the_plant_file(tmp_path):
    f = tmp_path / "plant.yaml"
    f.write_text(
        "plant:\n  nominal: {m: 2.0, tau: 0.05, zeta: 0.4, tmax: 40.0}\n"
        "  min: {m: 1.9, tau: 0.04, zeta: 0.3, tmax: 39.0}\n  max: {m: 2.1, tau: 0.06, zeta: 0.5, tmax: 41.0}\n"
    )
    box = load_plant(f)
    g = design(box.nominal)
    assert g.u_trim == pytest.approx(2.0 * 9.81 / 40.0)
    assert g.hover_thrust_n == pytest.approx(2.0 * 9.81)


@pytest.mark.parametrize(
    "kwargs",
    [{"r": 0.0}, {"r": -1.0}, {"mu": 0.0}, {"q_i": 0.0}, {"q_z": -1.0}, {"mu": math.nan}, {"r": math.inf}],
)
def test_bad_weights_are_user_errors(kwargs):
    with pytest.raises(UserError):
        DesignWeights(**kwargs)


def test_bad_rate_is_a_user_error():
    d = design_continuous(PlantParams())
    for rate in (0.0, -5.0, math.nan):
        with pytest.raises(UserError):
            digital_gains(d, rate)
