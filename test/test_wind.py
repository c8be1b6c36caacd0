"""Wind model: 1-cosine gust shape, Dryden turbulence std and autocorrelation (statistical, fixed seed)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from altitude_lqg.core.errors import UserError
from altitude_lqg.plant.wind import Gust, WindConfig, WindModel, dryden_autocorrelation, dryden_vertical_ss


def test_gust_shape_peak_and_window() -> None:
    g = Gust(start_s=1.0, duration_s=2.0, amplitude_mps=3.0)
    t = np.linspace(0.0, 4.0, 4001)
    w = g.value(t)
    assert w.max() == pytest.approx(3.0, abs=1e-12)
    assert t[np.argmax(w)] == pytest.approx(2.0, abs=1e-3)  # peak at t0 + d/2
    assert np.all(w[(t < 1.0) | (t > 3.0)] == 0.0)
    inside = (t >= 1.0) & (t <= 3.0)
    assert np.mean(w[inside]) == pytest.approx(1.5, rel=1e-3)  # mean A/2 over the window
    assert g.value(1.5) == pytest.approx(1.5 * (1 - math.cos(math.pi / 2)))
    # symmetric about the peak
    assert g.value(1.7) == pytest.approx(g.value(2.3))


def test_wind_model_sums_steady_and_gusts_same_for_all_vehicles() -> None:
    cfg = WindConfig(steady_mps=0.5, gusts=(Gust(0.1, 0.2, 2.0), Gust(0.15, 0.1, -1.0)))
    model = WindModel(cfg, dt=0.001, n=3, seed=0)
    for k in range(400):
        t = k * 0.001
        w = model.step(t)
        assert w.shape == (3,)
        expected = 0.5 + Gust(0.1, 0.2, 2.0).value(t) + Gust(0.15, 0.1, -1.0).value(t)
        np.testing.assert_allclose(w, expected, atol=1e-12)


def test_calm_wind_is_zero() -> None:
    model = WindModel(WindConfig(), dt=0.001, n=4)
    assert WindConfig().is_calm
    assert np.all(model.step(0.0) == 0.0)


def test_discretisation_reproduces_the_continuous_autocorrelation_exactly() -> None:
    """Exact ZOH/Van Loan discretisation: C Ad^k P C' equals the analytic Dryden R(k dt)."""
    sigma, length, speed, dt = 1.2, 8.0, 4.0, 0.005
    model = WindModel(WindConfig(turbulence_sigma_mps=sigma, turbulence_length_m=length, airspeed_mps=speed), dt)
    a, b, c = dryden_vertical_ss(sigma, length / speed)
    p = scipy.linalg.solve_continuous_lyapunov(a, -b @ b.T)
    # the discrete noise keeps the stationary covariance stationary
    qd = model._qd_chol @ model._qd_chol.T
    np.testing.assert_allclose(model._ad @ p @ model._ad.T + qd, p, rtol=1e-9, atol=1e-12)
    assert model.stationary_std_mps == pytest.approx(sigma, rel=1e-12)
    for k in (0, 50, 200, 400, 800, 1200):
        rk = (c @ np.linalg.matrix_power(model._ad, k) @ p @ c.T)[0, 0]
        assert rk == pytest.approx(float(dryden_autocorrelation(k * dt, sigma, length / speed)), abs=1e-9)


@pytest.mark.parametrize("n", [1, 3])
def test_fast_update_equals_the_matrix_form(n: int) -> None:
    """The elementwise/scalar update reproduces x[k+1] = Ad x[k] + chol(Qd) e[k], w = C x[k] + gusts."""
    cfg = WindConfig(steady_mps=0.2, gusts=(Gust(0.5, 1.0, 2.0),), turbulence_sigma_mps=0.8, turbulence_length_m=6.0)
    dt, seed, steps = 0.002, 11, 2500  # more than one noise chunk
    model = WindModel(cfg, dt, n=n, seed=seed)
    a, b, c = dryden_vertical_ss(0.8, 6.0 / cfg.airspeed_mps)
    p = scipy.linalg.solve_continuous_lyapunov(a, -b @ b.T)
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, 2)) @ np.linalg.cholesky(p).T
    noise = np.empty((0, 2, n))
    for k in range(steps):
        t = k * dt
        w = model.step(t)
        assert w.shape == (n,)
        np.testing.assert_allclose(w, x @ c[0] + 0.2 + Gust(0.5, 1.0, 2.0).value(t), rtol=0, atol=1e-12)
        if k % 1024 == 0:
            noise = rng.standard_normal((1024, 2, n))
        x = x @ model._ad.T + noise[k % 1024].T @ model._qd_chol.T


def test_turbulence_std_and_correlation_time_statistically() -> None:
    """Sample std and autocorrelation of 300 independent series agree with theory within 4 standard errors.

    The standard error of each estimate is measured from the spread of the per-series estimates
    (the series are independent), so the tolerance follows the data, not a guess.
    """
    sigma, length, speed, dt = 1.5, 10.0, 5.0, 0.01  # T = 2 s
    big_t = length / speed
    n, steps = 300, 2000  # 20 s = 10 T per series
    model = WindModel(
        WindConfig(turbulence_sigma_mps=sigma, turbulence_length_m=length, airspeed_mps=speed), dt, n=n, seed=42
    )
    w = np.array([model.step(k * dt) for k in range(steps)])  # (steps, n)
    var_each = np.mean(w**2, axis=0)  # zero-mean process
    se = np.std(var_each, ddof=1) / math.sqrt(n)
    assert abs(var_each.mean() - sigma**2) < 4 * se
    assert se < 0.05 * sigma**2  # the check is tight enough to mean something
    for tau in (0.5 * big_t, big_t, 1.5 * big_t, 2.0 * big_t):
        lag = round(tau / dt)
        r_each = np.mean(w[lag:] * w[:-lag], axis=0)
        se_r = np.std(r_each, ddof=1) / math.sqrt(n)
        expected = float(dryden_autocorrelation(tau, sigma, big_t))
        assert abs(r_each.mean() - expected) < 4 * se_r, (tau, r_each.mean(), expected, se_r)
    # the correlation time: R drops to sigma^2 / 2 between T/4 and T/2 (analytically at about 0.44 T)
    r_quarter = np.mean(w[round(0.25 * big_t / dt) :] * w[: -round(0.25 * big_t / dt)])
    r_half = np.mean(w[round(0.5 * big_t / dt) :] * w[: -round(0.5 * big_t / dt)])
    assert r_half < 0.5 * sigma**2 < r_quarter


def test_seed_reproduces_and_vehicles_are_independent() -> None:
    cfg = WindConfig(turbulence_sigma_mps=1.0)
    a = WindModel(cfg, 0.01, n=2, seed=7)
    b = WindModel(cfg, 0.01, n=2, seed=7)
    wa = np.array([a.step(k * 0.01) for k in range(50)])
    wb = np.array([b.step(k * 0.01) for k in range(50)])
    np.testing.assert_array_equal(wa, wb)
    assert not np.allclose(wa[:, 0], wa[:, 1])


@pytest.mark.parametrize(
    "make",
    [
        lambda: Gust(0.0, 0.0, 1.0),
        lambda: Gust(0.0, 1.0, float("nan")),
        lambda: WindConfig(turbulence_sigma_mps=-1.0),
        lambda: WindConfig(turbulence_length_m=0.0),
        lambda: WindConfig(airspeed_mps=float("inf")),
        lambda: WindConfig(gusts=((1.0, 1.0, 1.0),)),
        lambda: WindModel(WindConfig(), dt=0.0),
        lambda: WindModel(WindConfig(), dt=0.01, n=0),
    ],
)
def test_bad_wind_input_is_a_user_error(make) -> None:
    with pytest.raises(UserError):
        make()
