"""The variances the estimators report for altitude_estimate (no ROS): the LTR design's steady-state error
covariance of the observer it flies, the fused filter's P."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from altitude_lqg.estimation.fusion_filter import V, Z
from altitude_lqg.estimators.fused import FusedEstimator, FusedSettings
from altitude_lqg.estimators.ltr import AltitudeEstimator, EstimatorConfig
from altitude_lqg.plant.model import PlantParams
from altitude_lqg.synthesis.design import FUSED_WEIGHTS, _van_loan, design, design_continuous

GAINS = design(PlantParams(), rate_hz=1000.0)


def _fly(est, source: str, seconds: float, period_s: float, t0: float = 0.0) -> float:
    """Samples of ``source`` (a hover at 0 with 1 mm of noise: a noiseless sensor would be taken as frozen)."""
    rng = np.random.default_rng(0)
    t = t0
    for k in range(round(seconds * 1000)):
        t = t0 + k * 1e-3
        if k % round(period_s * 1000) == 0:
            est.submit(source, float(rng.normal(0.0, 1e-3)), t, t)
        est.tick(t)
    return t


@pytest.mark.parametrize("source", ["pressure", "slam", "gps"])
def test_ltr_variances_are_the_design_covariance_of_the_flown_observer(source: str) -> None:
    est = AltitudeEstimator(GAINS, EstimatorConfig(sensor_source=source, source_priority=(source,)))
    assert est.estimate_variances() == (math.inf, math.inf)  # before the first sample: nothing to vouch for
    spec = est.config.sources[source].spec
    _fly(est, source, 3.0, spec.period_s)
    assert est.active == source and est.initialised
    var_z, var_v = est.estimate_variances()
    # the filtering DARE of the design's noise model (what observer_gain solves for this sensor)
    d = design_continuous(GAINS.plant, GAINS.weights)
    phi, qd = _van_loan(d.a, d.weights.mu**2 * d.weights.qn + spec.input_noise_scale * (d.b @ d.b.T), spec.period_s)
    p = scipy.linalg.solve_discrete_are(phi.T, d.c.T, qd, np.array([[spec.noise_std_m**2]]))
    assert var_z == pytest.approx(p[0, 0], rel=1e-6) and var_v == pytest.approx(p[1, 1], rel=1e-6)
    # and what the flown gain does with that noise, simulated: the error's spread just before each correction
    rng = np.random.default_rng(1)
    gain = np.array(est.sources[source].gain.l)
    w = rng.multivariate_normal(np.zeros(3), qd, size=40000, method="eigh")
    v = rng.normal(0.0, spec.noise_std_m, size=40000)
    e, errors = np.zeros(3), []
    for k in range(40000):
        e = phi @ (e - gain * (d.c @ e + v[k])) + w[k]
        errors.append(e)
    spread = np.var(np.array(errors[2000:]), axis=0)
    assert spread[0] == pytest.approx(var_z, rel=0.1) and spread[1] == pytest.approx(var_v, rel=0.1)


def test_ltr_variances_follow_the_active_source_and_its_settings() -> None:
    est = AltitudeEstimator(GAINS, EstimatorConfig(sensor_source="slam", source_priority=("slam",)))
    _fly(est, "slam", 2.0, 1 / 30)
    slam = est.estimate_variances()
    assert est.estimate_variances() is slam  # cached for the gain it flies
    noisier = est.config.sources["slam"]
    from dataclasses import replace

    cfg = replace(est.config, sources={**est.config.sources, "slam": replace(noisier, spec=replace(
        noisier.spec, noise_std_m=10 * noisier.spec.noise_std_m))})
    est.reconfigure(cfg)
    assert est.estimate_variances()[0] > 3 * slam[0]  # a new gain, a new covariance
    # no source left: the observer dead-reckons, the design covariance no longer holds
    t = 2.0
    for k in range(1000):
        est.tick(t + k * 1e-3)
    assert est.active is None and est.estimate_variances() == (math.inf, math.inf)


def test_fused_variances_are_p_and_grow_while_dead_reckoning() -> None:
    gains = design(PlantParams(), FUSED_WEIGHTS, 1000.0)
    est = FusedEstimator(gains, EstimatorConfig(), FusedSettings(initial_altitude_m=2.0))
    t = _fly(est, "pressure", 3.0, 0.02)
    var_z, var_v = est.estimate_variances()
    assert (var_z, var_v) == tuple(est.filter.covariance()[[Z, V], [Z, V]])
    assert var_z == pytest.approx(est.status(t)["z_std_m"] ** 2)
    assert 0 < var_z < 0.05**2 and var_v > 0
    for k in range(1, 1500):  # no sample for 1.5 s: the filter predicts, its P grows
        est.tick(t + k * 1e-3)
    assert est.estimate_variances()[0] > 4 * var_z
