"""PX4-style baseline: the control law term by term, anti-windup, limits, estimator, closed-loop trim."""

from __future__ import annotations

import numpy as np
import pytest

from altitude_lqg.baseline import PX4AltitudeController, PX4Params, estimator_gain
from altitude_lqg.design import design
from altitude_lqg.model import GRAVITY, PlantParams, load_plant
from altitude_lqg.sensors import SensorSpec
from altitude_lqg.simulation import simulate

U_HOVER = 0.383
DT = 1e-3


def _ctl(n: int = 1) -> PX4AltitudeController:
    return PX4AltitudeController(U_HOVER, DT, n)


def test_hover_at_setpoint_commands_hover_thrust():
    c = _ctl(3)
    c.reset(z=2.0)
    u = c.update(2.0)
    np.testing.assert_allclose(u, U_HOVER, rtol=1e-12)
    np.testing.assert_allclose(c.vel_int, 0.0)


def test_cascade_terms_match_the_px4_formulas():
    """v_sp = Kp_z (r - z); a = Kp_v (v_sp - v) + i; T = u_hover (1 + a / g); i += Ki_v e_v dt."""
    p = PX4Params()
    c = _ctl(2)
    c.reset(z=np.array([1.0, 1.0]), v=np.array([0.2, -0.1]))
    c.vel_int = np.array([0.3, -0.2])
    r = np.array([1.5, 0.8])
    u = c.update(r)
    v_sp = p.mpc_z_p * (r - 1.0)
    e_v = v_sp - np.array([0.2, -0.1])
    a = p.mpc_z_vel_p_acc * e_v + np.array([0.3, -0.2])
    np.testing.assert_allclose(u, U_HOVER * (1.0 + a / GRAVITY), rtol=1e-12)
    np.testing.assert_allclose(c.vel_int, np.array([0.3, -0.2]) + p.mpc_z_vel_i_acc * e_v * DT, rtol=1e-12)


def test_climb_rate_setpoint_limits():
    p = PX4Params()
    c = _ctl(2)
    c.reset(z=np.array([0.0, 50.0]))
    u = c.update(np.array([20.0, 0.0]))  # far below / far above the setpoint
    expected = U_HOVER * (1.0 + p.mpc_z_vel_p_acc * np.array([p.mpc_z_vel_max_up, -p.mpc_z_vel_max_dn]) / GRAVITY)
    np.testing.assert_allclose(u, expected, rtol=1e-12)


def test_thrust_limits_and_integrator_freeze_at_saturation():
    p = PX4Params()
    c = _ctl(4)
    # climbing hard with a big integrator: saturated at max, e_v > 0 -> frozen; e_v < 0 -> integrates
    c.reset(z=np.array([0.0, 0.0, 10.0, 10.0]), v=np.array([0.0, 5.0, 0.0, -5.0]))
    c.vel_int = np.array([9.0, 9.0, -9.0, -9.0])
    before = c.vel_int.copy()
    u = c.update(np.array([20.0, 20.0, 0.0, 0.0]))
    assert u[0] == p.mpc_thr_max and c.u_cmd[0] > p.mpc_thr_max
    assert c.vel_int[0] == before[0]  # at max thrust, wants more: frozen
    assert c.vel_int[1] < before[1]  # v = 5 > v_sp = 3: e_v < 0 unwinds even when saturated
    assert u[2] == p.mpc_thr_min and c.vel_int[2] == before[2]  # at min thrust, wants less: frozen
    assert c.vel_int[3] > before[3]
    # the integrator never exceeds 1 g (upwards; -1 g would command zero thrust and freeze first)
    c = PX4AltitudeController(0.1, DT, 1)  # low hover thrust: +1 g of integrator does not saturate
    c.vel_int = np.array([9.8])
    for _ in range(200):
        c.z, c.v = np.zeros(1), np.array([-1.0])  # keep a climb-rate error of +1 m/s
        c.update(0.0)
    assert c.u[0] < p.mpc_thr_max
    assert c.vel_int[0] == pytest.approx(GRAVITY, abs=1e-12)


def test_nan_command_is_never_flown():
    c = _ctl(1)
    c.vel_int = np.array([np.nan])
    u = c.update(1.0)
    assert u[0] == PX4Params().mpc_thr_min


def test_estimator_gain_is_stable_and_prediction_is_kinematic():
    h, noise = 0.02, 0.05
    l = np.array(estimator_gain(h, noise, PX4Params()))
    phi = np.array([[1.0, h, h * h / 2], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
    c = np.array([[1.0, 0.0, 0.0]])
    err = (np.eye(3) - l[:, None] @ c) @ phi
    assert np.max(np.abs(np.linalg.eigvals(err))) < 1.0
    assert 0 < l[0] < 1
    # a larger noise gives a smaller gain (slower filter)
    assert estimator_gain(h, 1.0, PX4Params())[0] < l[0]
    # prediction: constant acceleration integrates exactly over a tick
    ctl = _ctl(1)
    ctl.reset(z=1.0, v=0.5)
    ctl.b = np.array([0.3])
    z0, v0 = ctl.z.copy(), ctl.v.copy()
    u = ctl.update(1.0 + 0.5)  # any command; the prediction uses the applied one
    acc = GRAVITY * (u / U_HOVER - 1.0) + 0.3
    np.testing.assert_allclose(ctl.z, z0 + v0 * DT + 0.5 * DT * DT * acc, rtol=1e-12)
    np.testing.assert_allclose(ctl.v, v0 + DT * acc, rtol=1e-12)


def test_closed_loop_trims_a_heavy_plant_and_holds_hover():
    """The heaviest Table 1 corner (trim 0.57 vs the guess 0.38) reaches its setpoint through the integrator."""
    box = load_plant()
    g = design(box.nominal)
    heavy = PlantParams(m=box.high.m, tau=box.high.tau, zeta=box.low.zeta, tmax=box.low.tmax)
    quiet = SensorSpec("quiet", rate_hz=50.0, noise_std_m=1e-4)
    ctl = PX4AltitudeController(g.u_trim, g.dt, 2)
    res = simulate([box.nominal, heavy], g, 15.0, lambda t: 1.0, sensor=quiet, controller=ctl, record_every=10)
    late = res.t >= 13.0
    np.testing.assert_allclose(res.z[:, late].mean(axis=1), 1.0, atol=0.02)
    assert np.all(res.u >= PX4Params().mpc_thr_min - 1e-12) and np.all(res.u <= 1.0)
    # the velocity integrator holds the trim difference: a = g (u_true / u_hover - 1)
    a_needed = GRAVITY * (heavy.u_trim / g.u_trim - 1.0)
    assert ctl.vel_int[1] == pytest.approx(a_needed, rel=0.05)


def test_bad_construction_raises():
    with pytest.raises(ValueError):
        PX4AltitudeController(1.2, DT, 1)
    with pytest.raises(ValueError):
        PX4AltitudeController(0.4, 0.0, 1)
