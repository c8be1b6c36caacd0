"""PX4-style baseline: the control law term by term, anti-windup, limits, estimator, closed-loop trim."""

from __future__ import annotations

import numpy as np
import pytest

from altitude_lqg.evaluation.baseline import PX4AltitudeController, PX4Params, estimator_gain
from altitude_lqg.plant.model import GRAVITY, PlantParams, load_plant
from altitude_lqg.plant.sensors import SensorSpec
from altitude_lqg.sim.closed_loop import simulate
from altitude_lqg.synthesis.design import design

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
    """The heaviest Table 1 corner (trim 0.57 vs the guess 0.38) reaches its setpoint through the integrator
    (the hover-thrust estimator off: MPC_USE_HTE 0)."""
    box = load_plant()
    g = design(box.nominal)
    heavy = PlantParams(m=box.high.m, tau=box.high.tau, zeta=box.low.zeta, tmax=box.low.tmax)
    quiet = SensorSpec("quiet", rate_hz=50.0, noise_std_m=1e-4)
    ctl = PX4AltitudeController(g.u_trim, g.dt, 2, PX4Params(use_hte=False))
    res = simulate([box.nominal, heavy], g, 15.0, lambda t: 1.0, sensor=quiet, controller=ctl, record_every=10)
    late = res.t >= 13.0
    np.testing.assert_allclose(res.z[:, late].mean(axis=1), 1.0, atol=0.02)
    assert np.all(res.u >= PX4Params().mpc_thr_min - 1e-12) and np.all(res.u <= 1.0)
    # the velocity integrator holds the trim difference: a = g (u_true / u_hover - 1)
    a_needed = GRAVITY * (heavy.u_trim / g.u_trim - 1.0)
    assert ctl.vel_int[1] == pytest.approx(a_needed, rel=0.05)


def test_hover_thrust_estimator_learns_m_g_over_tmax_on_every_corner():
    """PX4's hover-thrust estimator in hover at 2 m with 1 N process noise and the barometer: after 30 s its
    estimate approaches each corner's true hover thrust m g / Tmax from the guess 0.383 (measured: within 0.002
    on the light corners, 0.025 short on the heavy ones, whose trim error the stand-in acceleration a_hat
    learns through the filter's bias first), valid on every corner, and the command is scaled by it; the
    hover is no worse than with the integrator alone."""
    box = load_plant()
    g = design(box.nominal)
    plants = box.corners()
    truth = np.array([p.m * p.g / p.tmax for p in plants])
    rms = {}
    for use in (False, True):
        ctl = PX4AltitudeController(g.u_trim, g.dt, len(plants), PX4Params(use_hte=use), g=g.plant.g)
        ctl.reset(z=2.0)
        res = simulate(
            plants, g, 30.0, lambda t: 2.0, sensor=SensorSpec("baro", rate_hz=50.0, noise_std_m=0.05), z0_m=2.0,
            controller=ctl, record_every=10, process_noise_n=1.0, noise_seeds=[[0, i] for i in range(len(plants))],
        )
        rms[use] = np.sqrt(np.mean((res.z[:, res.t > 10.0] - 2.0) ** 2))
        if use:
            assert ctl.hte is not None and ctl.hte.valid.all()
            np.testing.assert_array_equal(ctl.u_ff, ctl.hte.h)
            light = truth < 0.4
            np.testing.assert_allclose(ctl.hte.h[light], truth[light], atol=0.003)
            np.testing.assert_allclose(ctl.hte.h[~light], truth[~light], atol=0.03)
            assert np.all(ctl.hte.h[~light] < truth[~light])  # from below: the guess is lighter
        else:
            assert ctl.hte is None and np.all(ctl.u_ff == g.u_trim)
    assert rms[True] <= rms[False] * 1.05


def test_taking_the_hover_thrust_estimate_does_not_move_the_command():
    """PX4's updateHoverThrust: the velocity integrator absorbs the new hover thrust, u_ff (1 + a_sp / g) stays."""
    c = _ctl(3)
    c.reset(z=np.array([2.0, 2.5, 3.0]), v=np.array([0.0, 0.3, -0.2]))
    for _ in range(50):
        c.update(2.2)
    assert c.hte is not None
    c.hte.in_air[:] = True
    a_other = c.params.mpc_z_vel_p_acc * (np.clip(c.params.mpc_z_p * (2.2 - c.z), -1.5, 3.0) - c.v)
    before = c.u_ff * (1.0 + (a_other + c.vel_int) / GRAVITY)
    c.hte.h[:] = [0.30, 0.42, 0.45]
    c.hte.var[:] = 1e-4
    c.hte.valid[:] = True
    c.hte.update = lambda *args: None  # keep the forced estimate
    c._follow_hover_thrust(np.zeros(3), a_other)
    np.testing.assert_allclose(c.u_ff, [0.30, 0.42, 0.45])
    np.testing.assert_allclose(c.u_ff * (1.0 + (a_other + c.vel_int) / GRAVITY), before, rtol=1e-12)


def test_hover_thrust_estimator_waits_for_the_air():
    """On the ground (below 1 m: PX4's dist_bottom test) the estimate stays the guess however the thrust reads."""
    c = _ctl(2)
    c.reset(z=0.0)
    for _ in range(3000):
        c.update(0.0)
    assert c.hte is not None and not c.hte.in_air.any() and not c.hte.valid.any()
    np.testing.assert_array_equal(c.u_ff, U_HOVER)


def test_bad_construction_raises():
    with pytest.raises(ValueError):
        PX4AltitudeController(1.2, DT, 1)
    with pytest.raises(ValueError):
        PX4AltitudeController(0.4, 0.0, 1)
