"""The command hold of a bridge (PX4 bridge at its rate_hz) in the lifted multirate analysis (issue 11).

Checks: without a hold (or at the controller's rate) the figures are exactly the analysis without the
option; the lifted hold against DigitalController flying the ZOH plant through a hold tick by tick;
the classical ZOH phase lag at the crossover; a nonlinear-plant flight that diverges at the rate the
analysis predicts; margins falling with the command rate.
"""

import itertools
import math

import numpy as np
import pytest
from lifted_loop import fly_lifted_period

from altitude_lqg.analysis.fused_loop import corner_margins, fused_controller_matrices, fused_loop
from altitude_lqg.analysis.robustness import (
    _monodromy,
    analyse,
    analyse_command_rate,
    analyse_multirate,
    digital_controller_matrices,
    frequency_grid,
    held_loop_monodromy,
    lifted_schedule,
    margins,
    margins_from_closed_loop,
    zoh_plant_ss,
)
from altitude_lqg.estimation.digital_controller import DigitalController
from altitude_lqg.estimators.ltr import DEFAULT_INTEGRATE_ESTIMATE
from altitude_lqg.evaluation.design_search import fused_model
from altitude_lqg.plant.model import NonlinearPlant, PlantBox, load_plant
from altitude_lqg.plant.sensors import DEFAULT_SENSORS
from altitude_lqg.synthesis.design import design, sensor_observer_gain

# measured (docs/px4.md): worst phase margin over the bridge's phases [deg], default design
MEASURED_PM_DEG = {
    ("pressure", 100.0): 29.40,
    ("pressure", 50.0): -math.inf,  # unstable at some phase
    ("slam", 100.0): 28.51,
    ("slam", 50.0): 22.83,
}
PM_TOL_DEG = 0.01  # the docs' two decimals


@pytest.fixture(scope="module")
def box() -> PlantBox:
    return load_plant()


@pytest.fixture(scope="module")
def gains(box):
    return design(box.nominal)


def _source(gains, name):
    spec = DEFAULT_SENSORS[name]
    obs = sensor_observer_gain(gains, spec.period_s, spec.noise_std_m, spec.input_noise_scale)
    return spec, obs, DEFAULT_INTEGRATE_ESTIMATE.get(name, False)


@pytest.mark.parametrize("name", ["pressure", "gps", "slam"])
def test_command_rate_equal_to_the_controller_rate_is_the_analysis_without_a_hold(gains, box, name):
    spec, obs, integrate = _source(gains, name)
    plain = analyse_multirate(gains, box, name, spec.rate_hz, obs, spec.latency_s, integrate).as_dict()
    at_rate = analyse_multirate(gains, box, name, spec.rate_hz, obs, spec.latency_s, integrate, gains.rate_hz)
    assert "command_rate_hz" not in plain  # the JSON without the option keeps today's keys
    d = at_rate.as_dict()
    assert d["command_rate_hz"] == gains.rate_hz and d["commands_per_period"] == d["period_ticks"]
    assert {k: d[k] for k in plain} == plain  # exactly, not approximately
    held = analyse_command_rate(gains, box, name, spec.rate_hz, obs, spec.latency_s, integrate, gains.rate_hz)
    assert held.offsets == 1
    assert (held.phase_margin_deg, held.gain_margin_upper_db, held.gain_margin_lower_db) == (
        plain["phase_margin_deg"],
        plain["gain_margin_upper_db"],
        plain["gain_margin_lower_db"],
    )
    assert held.corners_stable == plain["corners_stable"] and held.worst_corner_radius == plain["worst_corner_radius"]


@pytest.mark.parametrize(
    ("name", "rate", "offset"), [("pressure", 100.0, 3), ("slam", 50.0, 7), ("gps", 250.0, 1), ("pressure", 60.0, 4)]
)
def test_lifted_hold_matches_the_controller_flying_through_a_hold(gains, name, rate, offset):
    """The monodromy matrix with gain k = 0.8 at the plant input against DigitalController flying the
    linear ZOH plant for one lifted period, the plant fed by a bridge that passes k (u - u_trim) on at
    its ticks and holds it in between (60 Hz: a non-integer ratio, bridge ticks 16 or 17 ticks apart)."""
    spec, obs, integrate = _source(gains, name)
    period, samples, commands = lifted_schedule(gains.rate_hz, spec.rate_hz, rate, offset)
    assert commands is not None and len(commands) == round(period * rate / gains.rate_hz)
    lat = round(spec.latency_s / gains.dt)
    k = 0.8
    monodromy = _monodromy(gains, gains.plant, obs, period, samples, lat, integrate, commands)(k)
    state0, state1 = fly_lifted_period(gains, obs, period, samples, lat, integrate, commands, k)
    np.testing.assert_allclose(monodromy @ state0, state1, rtol=1e-9, atol=1e-13)


def test_hold_adds_the_zero_order_hold_phase_lag_at_the_crossover(gains, box):
    """Every-tick correction (an LTI loop but for the hold): holding N ticks instead of one delays the
    plant input by (N - 1) dt / 2 on average, w_c (N - 1) dt / 2 of phase at the crossover w_c. First
    order only: the hold's gain (a sinc) also lowers the crossover a little, an error growing like
    (w_c N dt)^2 (measured 0.7 % at 500 Hz to 2.6 % at 50 Hz, hence 3 %)."""
    m = analyse(gains, box).sampled.margins
    for rate in (500.0, 250.0, 100.0, 50.0):
        held = analyse_command_rate(gains, box, "tick", gains.rate_hz, gains.observer_every_tick, 0.0, False, rate)
        assert held.offsets == 1  # a sensor every tick: the bridge's phase does not matter
        lag = math.degrees(m.gain_crossover_rad_s * (gains.rate_hz / rate - 1) * gains.dt / 2)
        assert m.phase_margin_deg - held.phase_margin_deg == pytest.approx(lag, rel=0.03), rate


def test_nonlinear_flight_through_a_hold_diverges_as_the_analysis_predicts(gains, box):
    """GPS only, 100 Hz bridge: the analysis finds the loop stable when the bridge passes the command on
    within 4 ticks of the correction, unstable from 5 (a real mode outside the unit circle). The package's
    nonlinear plant flown by DigitalController through such holds: the first settles, the second drifts
    off at the predicted rate ln(radius) / period (measured 0.1871/s over 10-15 s, 0.1869/s predicted)."""
    spec, obs, integrate = _source(gains, "gps")
    assert integrate
    lat = round(spec.latency_s / gains.dt)
    offsets = (0, 9)
    schedules = [lifted_schedule(gains.rate_hz, spec.rate_hz, 100.0, off) for off in offsets]
    period, samples = schedules[0][:2]
    radius = []
    for _, s, c in schedules:
        ev = np.linalg.eigvals(_monodromy(gains, gains.plant, obs, period, s, lat, True, c)(1.0))
        radius.append(float(np.max(np.abs(ev))))
    assert radius[0] < 1.0 < radius[1]
    predicted = math.log(radius[1]) / (period * gains.dt)
    plant = NonlinearPlant([gains.plant, gains.plant], gains.dt)
    plant.reset(z=2.0, thrust_n=np.full(2, gains.plant.hover_thrust_n))
    ctl = DigitalController(gains, batch=2)
    ctl.reset(z=2.01, thrust_n=gains.hover_thrust_n)  # a 1 cm estimate error
    held = np.full(2, gains.u_trim)
    bridge = np.array([[j in set(c) for j in range(period)] for _, _, c in schedules])
    sample = np.full(2, 2.0)
    err = {}
    for k in range(15_000):
        j = k % period
        if j == (samples[0] + lat) % period:
            ctl.correct(sample, obs)
            ctl.y_last = ctl.z.copy()  # integrate_estimate, as Estimator does for GPS
        if j == samples[0]:
            sample = plant.state[:, 0].copy()
        u = ctl.update(2.0)
        held = np.where(bridge[:, j], u, held)
        z = plant.step(held)[:, 0]
        if (k + 1) % 5000 == 0:
            err[(k + 1) // 1000] = np.abs(z - 2.0)
    assert err[15][0] < 1e-3  # settled (measured 0.56 mm)
    growth = math.log(err[15][1] / err[10][1]) / 5.0
    assert growth == pytest.approx(predicted, rel=0.01)
    assert err[15][1] > 0.05  # and it is large by then, not a numerical artefact


@pytest.mark.parametrize("name", ["pressure", "slam", "tick"])
def test_margins_fall_as_the_command_rate_falls(gains, box, name):
    if name == "tick":
        args = (name, gains.rate_hz, gains.observer_every_tick, 0.0, False)
    else:
        spec, obs, integrate = _source(gains, name)
        args = (name, spec.rate_hz, obs, spec.latency_s, integrate)
    rows = [analyse_command_rate(gains, box, *args, rate) for rate in (1000.0, 250.0, 100.0, 50.0)]
    pm = [r.phase_margin_deg for r in rows]
    gm = [r.gain_margin_upper_db for r in rows]
    assert all(a > b for a, b in itertools.pairwise(pm)), pm
    assert all(a > b for a, b in itertools.pairwise(gm)), gm
    for rate, r in zip((1000.0, 250.0, 100.0, 50.0), rows, strict=True):
        if (name, rate) in MEASURED_PM_DEG:
            assert r.phase_margin_deg == pytest.approx(MEASURED_PM_DEG[(name, rate)], abs=PM_TOL_DEG)


def test_the_bridge_phase_matters_and_the_worst_is_reported(gains, box):
    """Barometer, 100 Hz bridge: PM 29.4 deg when the bridge passes the command on at the correction's
    tick, 59.5 deg 9 ticks later (the correction's kick never reaches the plant); the report is the worst."""
    spec, obs, integrate = _source(gains, "pressure")
    per_phase = [
        analyse_multirate(gains, box, "pressure", spec.rate_hz, obs, spec.latency_s, integrate, 100.0, off)
        for off in range(10)
    ]
    held = analyse_command_rate(gains, box, "pressure", spec.rate_hz, obs, spec.latency_s, integrate, 100.0)
    assert held.offsets == 10
    assert held.phase_margin_deg == min(r.phase_margin_deg for r in per_phase)
    assert held.best_phase_margin_deg == max(r.phase_margin_deg for r in per_phase)
    assert held.best_phase_margin_deg - held.phase_margin_deg > 25.0  # measured 30.05
    assert held.worst_offset_ticks == int(np.argmin([r.phase_margin_deg for r in per_phase]))


@pytest.mark.parametrize("rate", [0.0, -10.0, 1500.0, math.nan, 1e-3])
def test_bad_command_rates_are_refused(gains, rate):
    with pytest.raises(ValueError, match="command rate"):
        lifted_schedule(gains.rate_hz, 50.0, rate)


# ---------------------------------------------------------------------------------------------------
# The hold on an LTI controller (the fused loops' steady-state filter)
# ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("rate", [100.0, 60.0])
def test_held_lti_loop_agrees_with_the_lifted_multirate_loop(gains, box, rate):
    """Two constructions of the same loop: the every-tick controller's (Ak, Bk, Ck, Dk) through
    held_loop_monodromy and the multirate lifting with a sensor sample every tick."""
    lti = held_loop_monodromy(digital_controller_matrices(gains), zoh_plant_ss(gains.plant, gains.dt), 1e3, rate)
    up, low, pm = margins_from_closed_loop(lti, True)
    lifted = analyse_command_rate(gains, box, "tick", gains.rate_hz, gains.observer_every_tick, 0.0, False, rate)
    assert up == pytest.approx(lifted.gain_margin_upper_db, abs=1e-6)
    assert low == pytest.approx(lifted.gain_margin_lower_db, abs=1e-6)
    assert pm == pytest.approx(lifted.phase_margin_deg, abs=1e-6)


def test_fused_held_loop_matches_a_tick_by_tick_simulation(gains):
    """The fused pressure controller (steady-state gain) and the ZOH plant, stepped tick by tick with a
    60 Hz hold (gaps of 16 and 17 ticks) and k = 0.8 at the plant input, against the monodromy matrix."""
    model = fused_model(gains)
    a, b, c, d = fused_controller_matrices(gains, model, ("pressure",), "pressure")
    b, d = b.sum(axis=1, keepdims=True), d.sum(axis=1, keepdims=True)
    gd = zoh_plant_ss(gains.plant, gains.dt)
    k, rate = 0.8, 60.0
    mono = held_loop_monodromy((a, b, c, d), gd, gains.rate_hz, rate)(k)
    rng = np.random.default_rng(5)
    xp = rng.normal(0, 1e-2, 3)
    xk = rng.normal(0, 1e-2, a.shape[0])
    u_held = 1e-2
    x0 = np.array([*xp, *xk, u_held])
    bridge = {math.ceil(n * 50 / 3 - 1e-9) for n in range(3)}  # 1000/60 = 50/3 ticks
    for j in range(50):
        y = float(np.asarray(gd.C)[0] @ xp)
        u = -float(c[0] @ xk + d[0, 0] * y)
        xk = a @ xk + b[:, 0] * y
        if j in bridge:
            u_held = k * u
        xp = np.asarray(gd.A) @ xp + np.asarray(gd.B)[:, 0] * u_held
    np.testing.assert_allclose(mono @ x0, [*xp, *xk, u_held], rtol=1e-9, atol=1e-14)


@pytest.mark.parametrize("source", ["pressure", "slam"])
def test_fused_loop_hold_costs_the_zero_order_hold_lag(gains, box, source):
    """The fused loop is LTI (no sensor schedule): the hold's phase cost is w_c (N - 1) dt / 2 at its
    crossover (measured within 0.6 %, 1 % allowed); at the controller's rate nothing changes."""
    model = fused_model(gains)
    src = (source,)
    m = margins(fused_loop(gains, model, src, source, box.nominal), frequency_grid("sampled", gains.dt))
    assert corner_margins(gains, model, src, source, [box.nominal], gains.rate_hz) == corner_margins(
        gains, model, src, source, [box.nominal]
    )
    for rate in (250.0, 100.0, 50.0):
        ((_, _, pm),) = corner_margins(gains, model, src, source, [box.nominal], rate)
        lag = math.degrees(m.gain_crossover_rad_s * (gains.rate_hz / rate - 1) * gains.dt / 2)
        assert m.phase_margin_deg - pm == pytest.approx(lag, rel=0.01), rate
