"""The fused height filter: frame zero on the ground, bumpless reference switch, latency, batch = scalar,
and a closed loop with the flight controller on the nominal plant."""

import math

import numpy as np
import pytest

from altitude_lqg.estimation.fusion_filter import FusedFilter, FusionModel
from altitude_lqg.flight.controller import FLIGHT, LANDED
from altitude_lqg.plant.model import PlantParams
from altitude_lqg.plant.sensors import DEFAULT_SENSORS
from altitude_lqg.sim.closed_loop import default_fusion_noise, simulate_fused
from altitude_lqg.synthesis.design import DesignWeights, design

DT = 1e-3
SEARCH_WEIGHTS = DesignWeights(q_z=1, q_v=1e-3, q_t=2.4e-5, q_i=0.255, r=1, mu=1e-4)


@pytest.fixture(scope="module")
def model() -> FusionModel:
    return FusionModel(PlantParams(), DT, default_fusion_noise())


def test_frame_zero_is_the_ground_average_with_its_uncertainty(model: FusionModel) -> None:
    rng = np.random.default_rng(3)
    f = FusedFilter(model, "gps")
    samples = 7.0 + rng.normal(0.0, 1.0, 40)  # GPS altitude on the ground, 1 m noise
    for k in range(40 * 200):  # 5 Hz for 40 samples, on the ground
        if k % 200 == 0:
            f.correct("gps", samples[k // 200])
        f.predict(0.0)
    assert f.bias_m("gps") == pytest.approx(samples.mean(), abs=0.02)
    assert f.frame_std_m() == pytest.approx(1.0 / math.sqrt(40), rel=0.1)
    assert f.z == 0.0 and f.v == 0.0


@pytest.mark.parametrize("gps_only", [True, False], ids=["gps_alone", "with_precise_sources"])
def test_lift_off_on_gps_alone_moves_the_frame_to_the_home(model: FusionModel, gps_only: bool) -> None:
    """At lift-off the reference's bias is pinned and no estimate moves. With GPS alone the frame becomes
    its home as estimated: z takes the home's uncertainty, and the barometer's bias (known against the
    ground) is then relative to that frame. With precise sources the ground's z = 0 stays exact."""
    rng = np.random.default_rng(5)
    f = FusedFilter(model, "gps")
    for k in range(20 * 200):
        if k % 200 == 0:
            f.correct("gps", rng.normal(0.0, 1.0))
        if k % 20 == 0:
            f.correct("pressure", 3.0 + rng.normal(0.0, 0.05))
        f.predict(0.0)
    home_var, baro_var = f.bias_std_m("gps") ** 2, f.bias_std_m("pressure") ** 2
    before = f.x.copy()
    f.set_landed(False, gps_home=gps_only)
    assert np.array_equal(f.x, before) and f.bias_std_m("gps") == 0.0
    assert np.all(np.linalg.eigvalsh(f.covariance()) > -1e-12)
    if gps_only:
        assert f.z_std_m() ** 2 == pytest.approx(home_var, rel=1e-9)
        assert f.bias_std_m("pressure") ** 2 == pytest.approx(baro_var + home_var, rel=1e-9)
    else:
        assert f.z_std_m() == 0.0 and f.bias_std_m("pressure") ** 2 == pytest.approx(baro_var, rel=1e-9)


def test_switching_the_reference_moves_no_estimate(model: FusionModel) -> None:
    rng = np.random.default_rng(4)
    f = FusedFilter(model, "pressure")
    f.set_landed(False)
    for k in range(3000):
        if k % 20 == 0:
            f.correct("pressure", rng.normal(0.0, 0.05))
        if k % 200 == 0:
            f.correct("gps", 3.0 + rng.normal(0.0, 1.0))
        if k % 33 == 0:
            f.correct("slam", -1.0 + rng.normal(0.0, 0.01))
        f.predict(0.0)
    before = f.x.copy()
    for ref in ("gps", "slam", "pressure", "slam", "gps"):
        f.set_reference(ref)
        assert np.array_equal(f.x, before)
        assert f.bias_std_m(ref) == 0.0
        assert np.all(np.linalg.eigvalsh(f.covariance()) > -1e-12)


def test_a_late_sample_fused_at_its_stamp_beats_one_fused_as_new(model: FusionModel) -> None:
    """Climbing at 1 m/s, a 100 ms old SLAM sample is 10 cm behind: fused at its stamp, the estimate
    keeps up (the drag the model knows is taken up by d); fused as new, it lags (here the lag even goes
    into SLAM's frame offset at its first sample, so the error stays small but is there)."""
    errors = {}
    for age in (0, 100):
        f = FusedFilter(model, "slam")
        f.set_landed(False)
        f.x[:, 1] = 1.0
        for k in range(4000):
            if k % 33 == 0 and k >= 100:
                f.correct("slam", (k - 100) * DT, age_ticks=age)
            f.predict(0.0)
        errors[age] = abs(float(f.z) - 4000 * DT)
    assert errors[100] < 1e-3
    assert errors[100] < 0.5 * errors[0]


def test_batch_filter_equals_the_single_one(model: FusionModel) -> None:
    rng = np.random.default_rng(5)
    ys = rng.normal(0.0, 0.05, (300, 3))
    batch = FusedFilter(model, "pressure", n=3)
    single = [FusedFilter(model, "pressure") for _ in range(3)]
    for fl in [batch, *single]:
        fl.set_landed(False)
    for k in range(6000):
        du = 0.001 * math.sin(k * DT)
        if k % 20 == 0:
            batch.correct("pressure", ys[k // 20], age_ticks=5)
            for i, fl in enumerate(single):
                fl.correct("pressure", float(ys[k // 20, i]), age_ticks=5)
        batch.predict(np.full(3, du))
        for fl in single:
            fl.predict(du)
    assert np.allclose(batch.x, np.array([fl.x[0] for fl in single]), atol=1e-12)


def test_nominal_take_off_hover_and_step_on_the_barometer() -> None:
    """Take-off at 1 s to 2 m, a 1 m step at 20 s, on the barometer alone (nominal plant)."""
    gains = design(PlantParams(), SEARCH_WEIGHTS)
    res = simulate_fused(
        [PlantParams()], gains, 32.0, lambda t: 0.0 if t < 1.0 else (2.0 if t < 20.0 else 3.0),
        sources=("pressure",), reference="pressure", seed=1,
    )
    t, z, u, phase = res.t, res.z[0], res.u[0], res.extra["phase"][0]
    before = t < 1.0
    assert np.all(phase[before] == LANDED) and np.all(u[before] == pytest.approx(0.10))
    assert np.all(z[before] == 0.0)  # idling on the ground: no hop
    hover = (t >= 10.0) & (t < 20.0)
    assert np.all(phase[hover] == FLIGHT)
    assert u[hover].std() < 0.016  # measured 0.0128
    assert np.sqrt(np.mean((z[hover] - 2.0) ** 2)) < 0.02  # measured 0.012 m
    overshoot = z[t >= 20.0].max() - 3.0
    assert overshoot < 0.06  # measured 3.9 %
    airborne = phase == FLIGHT
    assert u[airborne].min() > 0.12 and u[airborne].max() < 0.9


def test_a_sample_with_its_own_variance_gets_the_kalman_weight_of_that_variance(model: FusionModel) -> None:
    """px4's samples carry PX4's epv: the update uses that variance instead of the source's."""
    moves = {}
    for r in (None, 0.3**2):
        f = FusedFilter(model, "px4")
        f.set_landed(False)
        for k in range(500):
            if k % 10 == 0:
                f.correct("px4", 0.0)
            f.predict(0.0)
        e, std, h = f.innovation("px4", 0.05, 0, r)
        assert std**2 == pytest.approx(float(h @ f.covariance() @ h) + (model.r["px4"] if r is None else r), rel=1e-9)
        expected = float((f.covariance() @ h)[0]) * float(e) / std**2
        z0 = float(f.z)
        f.update(e, std, h)
        moves[r] = float(f.z) - z0
        assert moves[r] == pytest.approx(expected, rel=1e-12)
    assert 0 < moves[0.3**2] < 0.2 * moves[None]



def test_a_late_velocity_sample_is_compared_with_the_estimate_at_its_stamp(model: FusionModel) -> None:
    """A velocity sample ``age`` ticks old meets the estimate of then, extrapolated back over the commands
    applied since (its innovation is zero if it reads what the estimate was), and fusing true speeds
    converges on them."""
    from altitude_lqg.core.errors import UserError

    f = FusedFilter(model, "gps")
    f.set_landed(False)
    f.x[:, 1] = 1.0
    then = []
    for k in range(300):
        then.append(float(f.v))
        f.predict(0.05 * math.sin(k / 20.0))
    for age in (0, 40, 120, 250):
        e, std, _ = f.velocity_innovation("gps", then[-1 - age + 1] if age else float(f.v), age)
        assert abs(float(e)) < 1e-9 * max(1.0, std), age
    for _ in range(50):  # 10 s of 5 Hz samples of a 0.5 m/s climb, each 0.1 s late
        for _ in range(200):
            f.predict(0.0)
        f.correct_velocity("gps", 0.5, 100)
    assert float(f.v) == pytest.approx(0.5, abs=0.05)
    with pytest.raises(UserError, match="no velocity noise"):
        f.correct_velocity("pressure", 0.0)


def test_gps_alone_in_flight_knows_z_to_what_its_fix_and_doppler_give(model: FusionModel) -> None:
    """GPS alone (1 m fixes and 0.1 m/s Doppler at 5 Hz): the Doppler's dead reckoning walks with
    sigma_v^2 T against fixes worth sigma_z^2 T, so the steady z variance cannot fall much below
    sigma_v sigma_z T (0.141 m std); the filter's own is that (the README's GPS-alone minute: its hover
    wanders by this much about its own mean, 13.7 cm in the median over the draws)."""
    f = FusedFilter(model, "gps")
    f.use_class("gps")
    f.correct("gps", 0.0)
    f.set_landed(False, gps_home=True)
    for k in range(60_000):  # a minute in flight
        if k % 200 == 0:
            f.correct("gps", 0.0)
            f.correct_velocity("gps", 0.0)
        f.predict(0.0)
    gps = DEFAULT_SENSORS["gps"]
    bound = math.sqrt(gps.velocity_noise_std_mps * gps.noise_std_m * gps.period_s)
    print(f"\nGPS alone in flight: z std {f.z_std_m():.4f} m, bound sigma_v sigma_z T {bound:.4f} m")
    assert bound * 0.95 <= f.z_std_m() <= bound * 1.05  # measured 0.140


def test_the_filters_covariance_converges_to_scipys_discrete_riccati_solution() -> None:
    """An independent reference for the runtime filter's P: the barometer alone in the air, 50 Hz samples at
    1 kHz ticks, calm barometer class. Just before each sample the motion block's P is the prior of the
    20-tick lifted system's filtering DARE (Phi^20, the process noise summed over the 20 ticks, H = [1 0 0 0],
    R the barometer's), solved by scipy. Measured: within 3e-14 (relative to sqrt(P_ii P_jj)) after 1500
    samples (4e-5 after 500: the trim state's slow convergence)."""
    import scipy.linalg

    from altitude_lqg.estimation.fusion_filter import MOTION
    from altitude_lqg.synthesis.design import FUSED_WEIGHTS

    gains = design(PlantParams(), FUSED_WEIGHTS, 1000.0)
    model = FusionModel(gains.plant, gains.dt, default_fusion_noise())
    f = FusedFilter(model, "pressure")
    f.set_landed(False)
    f.use_class("barometer")
    n = round(1000.0 / DEFAULT_SENSORS["pressure"].rate_hz)
    phi, qd = model.phi[:MOTION, :MOTION], model.qd("barometer")[:MOTION, :MOTION]
    phi_n, q_n, power = np.linalg.matrix_power(phi, n), np.zeros((MOTION, MOTION)), np.eye(MOTION)
    for _ in range(n):
        q_n += power @ qd @ power.T
        power = phi @ power
    prior = scipy.linalg.solve_discrete_are(phi_n.T, np.eye(MOTION)[:1].T, q_n, np.array([[model.r["pressure"]]]))
    for _ in range(1500):
        for _ in range(n):
            f.predict(0.0)
        p = f.covariance()[:MOTION, :MOTION]
        f.correct("pressure", 0.0)
    scale = np.sqrt(np.outer(np.diag(prior), np.diag(prior)))
    assert np.max(np.abs(p - prior) / scale) < 1e-9
