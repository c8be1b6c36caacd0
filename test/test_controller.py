"""DigitalController: the fast scalar form against a direct matrix transcription, batch = scalar, physics."""

import dataclasses

import numpy as np
import pytest

from altitude_lqg.estimation.digital_controller import DigitalController
from altitude_lqg.plant.model import NonlinearPlant, PlantParams, load_plant
from altitude_lqg.synthesis.design import DigitalGains, design


@pytest.fixture(scope="module")
def gains() -> DigitalGains:
    return design(PlantParams())


class MatrixController:
    """Fig. 8 written with matrices, straight from the DigitalGains docstring: the tested reference."""

    def __init__(self, g: DigitalGains, ref_time_constant_s: float = 0.0) -> None:
        self.g = g
        self.x = np.zeros(3)  # [z, z', T - m g]
        self.x_i = 0.0
        self.y_last = 0.0
        self.rf = None
        self.alpha = 1.0 if ref_time_constant_s == 0 else 1.0 - np.exp(-g.dt / ref_time_constant_s)

    def reset(self, z: float, v: float, thrust_n: float, x_i: float) -> None:
        self.x = np.array([z, v, thrust_n - self.g.hover_thrust_n])
        self.x_i = x_i
        self.y_last = z

    def correct(self, y: float, l: np.ndarray) -> None:
        self.x = self.x + l * (y - np.array([1.0, 0.0, 0.0]) @ self.x)
        self.y_last = y

    def update(self, r: float) -> float:
        g = self.g
        self.rf = r if self.rf is None else self.rf + self.alpha * (r - self.rf)
        e = np.array([self.x[0] - self.rf, self.x[1], self.x[2], self.x_i])
        u_cmd = g.u_trim - g.kd @ e
        u = min(max(u_cmd, 0.0), 1.0)
        self.x_i = self.x_i + g.dt * ((self.rf - self.y_last) + g.anti_windup_gain * (u - u_cmd))
        self.x = g.phi @ self.x + g.gamma * (u - g.u_trim)
        return u


def _random_run(gains, seed: int, ref_tc: float, steps: int = 400):
    """Random initial states, measurements on random ticks, random references (some saturating)."""
    rng = np.random.default_rng(seed)
    z, v, t_n, x_i = rng.normal(0, 1.0), rng.normal(0, 0.5), gains.hover_thrust_n + rng.normal(0, 3), rng.normal(0, 0.2)
    obs = gains.observer_every_tick
    ys = rng.normal(z, 0.5, steps)
    has_y = rng.random(steps) < 0.3
    rs = np.where(rng.random(steps) < 0.1, rng.normal(0, 5.0, steps), rng.normal(0, 0.3, steps))
    return (z, v, t_n, x_i), obs, ys, has_y, rs


@pytest.mark.parametrize("ref_tc", [0.0, 0.3])
@pytest.mark.parametrize("seed", range(6))
def test_scalar_controller_equals_matrix_transcription(gains, seed, ref_tc):
    init, obs, ys, has_y, rs = _random_run(gains, seed, ref_tc)
    fast = DigitalController(gains, ref_time_constant_s=ref_tc)
    fast.reset(*init)
    ref = MatrixController(gains, ref_tc)
    ref.reset(*init)
    l = np.asarray(obs.l)
    saturated = 0
    for y, hy, r in zip(ys, has_y, rs, strict=True):
        if hy:
            fast.correct(float(y), obs)
            ref.correct(float(y), l)
        u_fast = fast.update(float(r))
        u_ref = ref.update(float(r))
        saturated += u_ref in (0.0, 1.0)
        assert u_fast == pytest.approx(u_ref, abs=1e-12)
        np.testing.assert_allclose([fast.z, fast.v, fast.dt_n], ref.x, rtol=1e-12, atol=1e-12)
        assert fast.x_i == pytest.approx(ref.x_i, rel=1e-12, abs=1e-12)
    assert saturated > 0  # the runs exercise the clip and the anti-windup path too


def test_batch_controller_equals_scalar_controllers(gains):
    n = 5
    runs = [_random_run(gains, 100 + i, 0.2) for i in range(n)]
    batch = DigitalController(gains, batch=n, ref_time_constant_s=0.2)
    batch.reset(*(np.array(c) for c in zip(*(r[0] for r in runs), strict=True)))
    scalars = []
    for init, *_ in runs:
        c = DigitalController(gains, ref_time_constant_s=0.2)
        c.reset(*init)
        scalars.append(c)
    obs = gains.observer_every_tick
    for k in range(400):
        # the batch gets a measurement for every vehicle on the ticks where vehicle 0 has one
        if runs[0][3][k]:
            y = np.array([r[2][k] for r in runs])
            batch.correct(y, obs)
            for c, yi in zip(scalars, y, strict=True):
                c.correct(float(yi), obs)
        r = np.array([run[4][k] for run in runs])
        u = batch.update(r)
        u_s = [c.update(float(ri)) for c, ri in zip(scalars, r, strict=True)]
        np.testing.assert_allclose(u, u_s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(batch.x_i, [c.x_i for c in scalars], rtol=1e-12, atol=1e-12)


def test_trim_holds_hover(gains):
    """Physical sanity: in hover at 1 m with exact measurements, the command stays at trim and z at 1 m."""
    p = gains.plant
    plant = NonlinearPlant(p, gains.dt)
    plant.reset(z=1.0, thrust_n=p.hover_thrust_n)
    ctl = DigitalController(gains)
    ctl.reset(z=1.0, thrust_n=p.hover_thrust_n)
    obs = gains.observer_every_tick
    for _ in range(3000):
        ctl.correct(float(plant.state[0, 0]), obs)
        u = ctl.update(1.0)
        assert u == pytest.approx(p.u_trim, abs=1e-9)
        plant.step(u)
    assert plant.state[0, 0] == pytest.approx(1.0, abs=1e-9)
    assert plant.state[0, 1] == pytest.approx(0.0, abs=1e-9)


def test_integrator_trims_a_heavy_plant(gains):
    """Eq. (9) integrates r - y: a plant 44 % heavier than the design still hovers at the setpoint."""
    heavy = load_plant().high
    plant = NonlinearPlant(heavy, gains.dt)
    plant.reset(z=1.0, thrust_n=heavy.hover_thrust_n)
    ctl = DigitalController(gains)
    ctl.reset(z=1.0, thrust_n=gains.hover_thrust_n)
    obs = gains.observer_every_tick
    for _ in range(15000):
        ctl.correct(float(plant.state[0, 0]), obs)
        plant.step(ctl.update(1.0))
    assert plant.state[0, 0] == pytest.approx(1.0, abs=0.01)


def _climb(gains: DigitalGains, seconds: float) -> tuple[float, float]:
    """Command 30 m from hover at 1 m: Tc saturates; returns (max |x_I|, overshoot [m]) over the flight."""
    p = gains.plant
    plant = NonlinearPlant(p, gains.dt)
    plant.reset(z=1.0, thrust_n=p.hover_thrust_n)
    ctl = DigitalController(gains)
    ctl.reset(z=1.0, thrust_n=p.hover_thrust_n)
    obs = gains.observer_every_tick
    x_i_max, z_max = 0.0, 0.0
    for _ in range(round(seconds / gains.dt)):
        ctl.correct(float(plant.state[0, 0]), obs)
        u = ctl.update(31.0)
        z = plant.step(u)[0, 0]
        x_i_max = max(x_i_max, abs(ctl.x_i))
        z_max = max(z_max, z)
    return x_i_max, z_max - 31.0


def test_anti_windup_limits_integrator_growth_under_saturation(gains):
    with_aw = _climb(gains, 12.0)
    without = _climb(dataclasses.replace(gains, anti_windup_gain=0.0), 12.0)
    print(f"max |x_I|: {with_aw[0]:.2f} with anti-windup, {without[0]:.2f} without")
    print(f"overshoot: {with_aw[1]:.2f} m with, {without[1]:.2f} m without")
    assert with_aw[0] < 0.4 * without[0]
    assert with_aw[1] < without[1]


def test_nan_command_is_never_flown(gains):
    ctl = DigitalController(gains)
    ctl.correct(float("nan"), gains.observer_every_tick)
    u = ctl.update(1.0)
    assert 0.0 <= u <= 1.0
    batch = DigitalController(gains, batch=3)
    batch.correct(np.array([0.0, np.nan, 0.0]), gains.observer_every_tick)
    u = batch.update(1.0)
    assert np.all(np.isfinite(u)) and np.all((u >= 0) & (u <= 1))


def test_prefilter_comes_from_the_gains_unless_given(gains):
    g = dataclasses.replace(gains, ref_time_constant_s=0.5)
    a, b = DigitalController(g), DigitalController(g, ref_time_constant_s=0.0)
    a.update(0.0)
    b.update(0.0)
    a.update(1.0)
    b.update(1.0)
    assert b.r_filtered == 1.0
    assert a.r_filtered == pytest.approx(1.0 - np.exp(-g.dt / 0.5))
