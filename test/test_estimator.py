"""AltitudeEstimator (ROS-free): conversions, validation, gating, fallback, failsafe, bumpless switching."""

from __future__ import annotations

import math

import numpy as np
import pytest

from altitude_lqg.core.errors import UserError
from altitude_lqg.estimators.ltr import (
    AltitudeEstimator,
    EstimatorConfig,
    GpsConverter,
    PressureConverter,
    SlamConverter,
)
from altitude_lqg.plant.model import PlantParams
from altitude_lqg.plant.sensors import DEFAULT_SENSORS
from altitude_lqg.sim.vehicle import SimulatedVehicle
from altitude_lqg.synthesis.design import design

DT = 1e-3


@pytest.fixture(scope="module")
def gains():
    return design(PlantParams(), rate_hz=1000.0)


def make(gains, **cfg) -> AltitudeEstimator:
    return AltitudeEstimator(gains, EstimatorConfig(**cfg))


def feed(est: AltitudeEstimator, t0: float, t1: float, values: dict[str, float], u_out: list | None = None) -> float:
    """Tick from t0 to t1 with (nearly) constant altitudes per source at each source's rate; returns the
    time reached."""
    periods = {name: est.sources[name].settings.spec.period_s for name in values}
    next_t = dict.fromkeys(values, t0)
    t = t0
    for k in range(round((t1 - t0) / DT)):
        t = t0 + k * DT
        for name, y in values.items():
            if t + 1e-12 >= next_t[name]:
                next_t[name] += periods[name]
                # a micrometre of deterministic dither: a real sensor never repeats itself bit for bit
                # (identical values in a row are rejected as a stuck sensor)
                est.submit(name, y + 1e-6 * ((k * 7919) % 13 - 6), t, t)
        u = est.tick(t)
        if u_out is not None:
            u_out.append(u)
    return t + DT


# -- validation and counters ------------------------------------------------------------------------


def test_submit_rejections_counted_by_reason(gains):
    est = make(gains)
    s = est.sources["pressure"]
    assert est.submit("pressure", 0.1, 1.0, 1.0) is None
    assert est.submit("pressure", math.nan, 1.1, 1.1) == "non_finite"
    assert est.submit("pressure", 1e7, 1.1, 1.1) == "out_of_range"
    assert est.submit("pressure", 0.1, 5.0, 1.1) == "future_stamp"
    assert est.submit("pressure", 0.1, 0.1, 1.1) == "stale"
    assert est.submit("pressure", 0.1, 0.99, 1.1) == "out_of_order"
    assert est.submit("pressure", 0.1, 1.0, 1.1) == "duplicate"
    assert est.submit("pressure", "no_fix", 1.2, 1.2) == "no_fix"
    assert est.submit("pressure", 0.1, 0.0, 1.2) is None  # unstamped: stamp checks skipped
    assert {k: v for k, v in s.rejected.items() if v} == {
        "non_finite": 1,
        "out_of_range": 1,
        "future_stamp": 1,
        "stale": 1,
        "out_of_order": 1,
        "duplicate": 1,
        "no_fix": 1,
    }
    assert s.accepted == 2
    assert est.rejected_total() == 7


def test_config_validation():
    with pytest.raises(UserError, match="sonar"):
        EstimatorConfig(sensor_source="sonar")
    with pytest.raises(UserError, match="duplicates"):
        EstimatorConfig(source_priority=("gps", "gps"))
    with pytest.raises(UserError, match="below"):
        EstimatorConfig(min_altitude_m=5.0, max_altitude_m=1.0)
    with pytest.raises(UserError):
        EstimatorConfig(gate_sigma=0.0)


def test_setpoint_limits_and_rate_limit(gains):
    est = make(gains, min_altitude_m=0.0, max_altitude_m=10.0, max_climb_rate_mps=1.0)
    assert est.set_setpoint(math.nan) == "non_finite" and est.setpoints_rejected == 1
    assert est.set_setpoint(50.0) == "clamped" and est.setpoint_m == 10.0
    assert est.set_setpoint(2.0) is None
    t = feed(est, 0.0, 0.5, {"pressure": 0.0})
    assert est.info.r_m == pytest.approx(0.5, abs=0.02)  # 1 m/s for 0.5 s after initialisation
    feed(est, t, 3.0, {"pressure": 0.0})
    assert est.info.r_m == pytest.approx(2.0)


# -- start-up, failsafe, fallback -------------------------------------------------------------------


def test_failsafe_before_first_measurement_and_with_no_source(gains):
    est = make(gains, failsafe_margin=0.01, failsafe_ramp_s=1.0)
    us = [est.tick(k * DT) for k in range(1500)]
    assert all(math.isfinite(u) and 0.0 <= u <= 1.0 for u in us)
    assert us[0] == pytest.approx(gains.u_trim, abs=1e-3)
    assert us[-1] == pytest.approx(gains.u_trim - 0.01)
    assert not est.initialised and est.info.failsafe
    # a source appears: the estimate starts from its first sample
    t = feed(est, 1.5, 1.5 + DT, {"pressure": 0.3})
    assert est.initialised and est.active == "pressure"
    assert est.ctl.z == pytest.approx(0.3, abs=1e-3)
    est.set_setpoint(0.3)
    t = feed(est, t, 2.0, {"pressure": 0.3})
    # every source goes silent: after the timeout, braking to a slow descent on the dead-reckoned
    # velocity for failsafe_dead_reckoning_s, then a ramp to the hover command minus the margin
    us = []
    feed(est, t, t + 6.0, {}, us)
    assert est.active is None and est.failsafe_entries == 1 and est.info.failsafe
    assert abs(est.u_hover - gains.u_trim) < 0.02  # the learnt hover command (nominal plant: trim)
    assert us[-1] == pytest.approx(est.u_hover - 0.01)
    assert all(math.isfinite(u) and 0.0 <= u <= 1.0 for u in us)
    assert math.isfinite(est.ctl.z) and math.isfinite(est.ctl.v)
    # a source returns 0.5 m away from the dead-reckoned estimate: re-synchronised, nothing blamed
    z_dr = est.ctl.z
    t = feed(est, t + 6.0, t + 6.0 + DT, {"pressure": z_dr + 0.5})
    assert est.active == "pressure" and est.resyncs == 1
    assert est.ctl.z == pytest.approx(z_dr + 0.5, abs=0.01)
    feed(est, t, t + 1.0, {"pressure": z_dr + 0.5})
    assert est.sources["pressure"].faults == 0 and est.sources["pressure"].rejected["gated"] == 0


def test_timeout_fallback_and_recovery(gains):
    est = make(gains, sensor_source="slam", source_priority=("slam", "pressure", "gps"), recovery_s=1.0)
    t = feed(est, 0.0, 2.0, {"slam": 0.0, "pressure": 0.0})
    assert est.active == "slam" and est.fallbacks == 0
    t = feed(est, t, 3.0, {"pressure": 0.0})  # SLAM silent for 1 s (timeout 0.3 s)
    assert est.active == "pressure" and est.fallbacks == 1
    st = est.status(t)
    assert st["fallback"] is True and st["slam.healthy"] is False
    t = feed(est, t, t + 0.5, {"slam": 0.0, "pressure": 0.0})
    assert est.active == "pressure"  # back for less than recovery_s
    feed(est, t, t + 1.0, {"slam": 0.0, "pressure": 0.0})
    assert est.active == "slam" and est.switches == 2


def test_innovation_gate_rejects_outliers_and_faults_a_jumping_source(gains):
    est = make(gains, sensor_source="pressure", gate_sigma=6.0, gate_max_consecutive=5)
    t = feed(est, 0.0, 3.0, {"pressure": 0.0, "slam": 0.0})
    z_before = est.ctl.z
    est.submit("pressure", 5.0, t, t)  # a 5 m outlier: far outside 6 sigma of about 5 cm
    est.tick(t)
    assert est.sources["pressure"].rejected["gated"] == 1
    assert abs(est.ctl.z - z_before) < 0.01
    # a lasting 3 m jump of the barometer: faulted after 5 gated samples, SLAM takes over
    t = feed(est, t + DT, t + 0.8, {"pressure": 3.0, "slam": 0.0})
    assert est.sources["pressure"].faults == 1
    assert est.active == "slam" and est.fallbacks == 1
    assert abs(est.ctl.z) < 0.1


# -- closed loop, ROS-free: the simulator's vehicle and the estimator at 1 kHz -------------------------


def fly(gains, schedule, duration_s, seed=1, source="pressure", sim_params=None):
    est = make(gains, sensor_source=source)
    veh = SimulatedVehicle(PlantParams(), DT, seed=seed, z0_m=2.0, home_altitude_m=350.0, **(sim_params or {}))
    conv = {"pressure": PressureConverter(), "gps": GpsConverter(), "slam": SlamConverter()}
    n = round(duration_s / DT)
    out = np.empty((n, 3))
    events = sorted(schedule)
    for k in range(n):
        t = veh.t
        while events and events[0][0] <= t + 1e-9:
            _, action, value = events.pop(0)
            if action == "setpoint":
                est.set_setpoint(value)
            else:
                est.request_source(value)
        for s in veh.samples():
            y = conv[s.source](0, s.value) if s.source == "gps" else conv[s.source](s.value)
            est.submit(s.source, y, s.stamp_s, t)
        u = est.tick(t)
        veh.step(u)
        out[k] = (veh.t, veh.z, u)
    return out, est


def win(rec, a, b, col=1):
    t = rec[:, 0]
    return rec[(t > a) & (t <= b), col]


def test_offline_step_pressure_meets_targets(gains):
    rec, est = fly(gains, [(3.0, "setpoint", 1.0)], 18.0)
    target = win(rec, 1.0, 3.0).mean() + 1.0
    overshoot = win(rec, 3.0, 18.0).max() - target
    late = np.abs(win(rec, 8.0, 18.0) - target).max()
    print(f"\noffline pressure step: overshoot {100 * overshoot:.1f} %, max error from 5 s on {late:.3f} m")
    assert overshoot <= 0.10 and late <= 0.10
    assert est.fallbacks == 0 and est.rejected_total() == 0


def test_offline_bumpless_switch_to_slam(gains):
    no_dropouts = {"sensors": {"slam": DEFAULT_SENSORS["slam"].with_(dropout_rate_hz=0.0)}}
    rec, est = fly(gains, [(15.0, "source", "slam")], 25.0, sim_params=no_dropouts)
    before, after = win(rec, 10.0, 15.0), win(rec, 15.0, 25.0)
    dz = after.mean() - before.mean()
    du = win(rec, 15.0, 25.0, 2).mean() - win(rec, 10.0, 15.0, 2).mean()
    dev = np.abs(after - before.mean()).max()
    print(
        f"\noffline switch to slam: mean shift {100 * dz:+.1f} cm, thrust {du:+.4f}, max deviation {100 * dev:.1f} cm"
    )
    assert est.active == "slam" and est.switches == 1
    assert abs(dz) <= 0.05 and abs(du) <= 0.02 and dev <= 0.05


def test_gps_offset_is_a_running_mean(gains):
    est = make(gains, sensor_source="pressure")
    rng = np.random.default_rng(0)
    ys = 2.0 + rng.normal(0.0, 1.0, 50)
    for k in range(10000):  # 10 s at 1 kHz: barometer at 50 Hz, GPS at 5 Hz
        t = k * DT
        if k % 20 == 0:
            est.submit("pressure", 1e-6 * ((k * 7919) % 13 - 6), t, t)
        if k % 200 == 100:
            est.submit("gps", float(ys[k // 200]), t, t)
        est.tick(t)
    s = est.sources["gps"]
    assert est.active == "pressure" and s.offset_n == 50
    # 50 samples are well inside the 60 s window: the offset is their plain mean (z_hat stays near 0)
    assert s.offset_m == pytest.approx(ys.mean(), abs=0.01)


def test_gains_file_given_as_params_file_overrides(gains):
    """The controller node flies a gains file passed with --params-file (its flattened parameter overrides)."""
    from altitude_lqg.nodes.controller_config import gains_from_overrides, load_gains
    from altitude_lqg.synthesis.gains_io import gains_to_dict

    def flatten(d, prefix=""):
        out = {}
        for k, v in d.items():
            out.update(flatten(v, f"{prefix}{k}.") if isinstance(v, dict) else {prefix + k: v})
        return out

    overrides = flatten(gains_to_dict(gains)["/**"]["ros__parameters"])
    back = gains_from_overrides(overrides)
    assert back is not None
    np.testing.assert_allclose(back.kd, gains.kd, rtol=1e-12)
    np.testing.assert_allclose(back.phi, gains.phi, rtol=1e-12)
    assert gains_from_overrides({"sensor_source": "gps"}) is None
    with pytest.raises(UserError, match="for 1000 Hz but rate_hz is 500"):
        load_gains("", "", 500.0, overrides)
    del overrides["gains.kd"]
    with pytest.raises(UserError, match="kd"):
        gains_from_overrides(overrides)


def test_stuck_sensor_rejected_as_frozen(gains):
    est = make(gains, sensor_source="slam")
    n = est.sources["gps"].settings.freeze_samples
    assert n == 5 and est.sources["pressure"].settings.freeze_samples == 0
    reasons = [est.submit("gps", 1.25, 0.1 * (k + 1), 0.1 * (k + 1)) for k in range(8)]
    assert reasons == [None] * (n - 1) + ["frozen"] * (8 - n + 1)
    assert est.submit("gps", 1.26, 0.9, 0.9) is None  # moving again
    assert est.sources["gps"].rejected["frozen"] == 4


def test_gains_file_prefilter_is_flown_unless_overridden():
    """reference_time_constant_s = -1 (default) flies the prefilter `design --search` stored in the gains."""
    import dataclasses

    from altitude_lqg.estimators.ltr import AltitudeEstimator, EstimatorConfig

    gains = dataclasses.replace(design(PlantParams()), ref_time_constant_s=1.0)
    dt = gains.dt
    assert AltitudeEstimator(gains).ctl._ref_alpha == pytest.approx(1.0 - math.exp(-dt / 1.0))
    plain = AltitudeEstimator(gains, EstimatorConfig(reference_time_constant_s=0.0))
    assert plain.ctl._ref_alpha == 1.0
    with pytest.raises(UserError):
        EstimatorConfig(reference_time_constant_s=-2.0)


@pytest.mark.parametrize("z0, setpoint", [(0.0, 2.0), (2.0, 5.0)])
def test_heavy_corner_climbs_without_blaming_its_sensors(gains, z0, setpoint):
    """The heaviest Table 1 corner flown with the nominal design: at full thrust it accelerates 8 m/s^2
    less than the observer's model and starts below its trim, so innovations reach 0.6-0.8 m (15 sigma).
    Every sensor sees that alike, so the cross-check must keep healthy sensors from being faulted (before
    it: 4-11 fallbacks, the vehicle landed or flew 1.4 m off its frame)."""
    from altitude_lqg.estimators.ltr import AltitudeEstimator, EstimatorConfig

    heavy = PlantParams(m=2.45, tau=0.1192, zeta=0.6176, tmax=41.9049)
    est = AltitudeEstimator(gains, EstimatorConfig(sensor_source="pressure"))
    veh = SimulatedVehicle(heavy, DT, seed=4, z0_m=z0, home_altitude_m=350.0)
    conv = {"pressure": PressureConverter(), "gps": GpsConverter(), "slam": SlamConverter()}
    est.set_setpoint(0.0)
    z = np.empty(15000)
    for k in range(z.size):
        t = veh.t
        if k == 1000:
            est.set_setpoint(setpoint)
        for s in veh.samples():
            y = conv[s.source](0, s.value) if s.source == "gps" else conv[s.source](s.value)
            est.submit(s.source, y, s.stamp_s, t)
        veh.step(est.tick(t))
        z[k] = veh.z
    print(f"\nheavy corner {z0} -> +{setpoint} m: final {z[-1]:.3f} m, model accepts {est.model_accepts}")
    assert est.model_accepts > 0  # the situation really arose
    assert est.fallbacks == 0 and all(s.faults == 0 for s in est.sources.values())
    assert abs(z[-2000:].mean() - (z0 + setpoint)) < 0.15


def test_frame_returns_after_flying_on_gps(gains):
    """Barometer -> GPS (30 s) -> barometer. On GPS the estimate wanders with 1 m of noise; the
    barometer's offset is kept from before (not re-learnt against that estimate), and the frame error
    taken over at the switch back returns within OFFSET_SLEW_S. Before: the barometer inherited the
    GPS-phase error for good (0.4-1 m in soaks)."""
    schedule = [(10.0, "source", "gps"), (40.0, "source", "pressure")]
    rec, est = fly(gains, schedule, 80.0, seed=3)
    on_gps = win(rec, 20.0, 40.0) - 2.0
    back = win(rec, 70.0, 80.0) - 2.0
    print(
        f"\nframe after GPS: on GPS mean {on_gps.mean():+.3f} m (peak {np.abs(on_gps).max():.2f}); "
        f"back on the barometer 30-40 s later mean {back.mean():+.3f} m; events {est.events[-3:]}"
    )
    assert est.active == "pressure" and est.switches == 2
    assert abs(back.mean()) < 0.1


def test_a_heavy_vehicle_on_one_precise_source_takes_off_and_keeps_its_estimate(gains) -> None:
    """Table 1's heaviest corner from the ground on SLAM alone, the paper's observer: the model climbs
    away from the vehicle still on the ground and every sample leaves the gate. With no other source the
    estimate is re-synchronised to the measurement (accepting one sample again left it 8.6 m up while
    the vehicle sat on the ground). The paper's slow observer still lets it drift: measured, each
    resync moves it by 0.3-0.7 m, which is issue 9's case for the fused estimator."""
    from altitude_lqg.plant.model import NonlinearPlant, load_plant
    from altitude_lqg.plant.sensors import AltitudeSensorModel

    heavy = load_plant().corners()[12]
    est = make(gains, sensor_source="slam", source_priority=("slam",))
    plant = NonlinearPlant([heavy], DT)
    sensor = AltitudeSensorModel(DEFAULT_SENSORS["slam"], 1, np.random.default_rng(1), DT)
    z, z_hat = [], []
    for k in range(8000):
        t = k * DT
        y = sensor.step(t, plant.state[:, 0])
        if y is not None:
            est.submit("slam", float(y[0]), max(t - 0.03, 1e-9), t)
        est.set_setpoint(0.0 if t < 1.0 else 2.0)
        plant.step(np.array([est.tick(t)]))
        z.append(float(plant.state[0, 0]))
        z_hat.append(est.state_vector()[0])
    z, z_hat = np.array(z), np.array(z_hat)
    print(f"\nLTR heavy, SLAM alone: {est.forced_accepts} resyncs, |z_hat - z| max {np.abs(z_hat - z).max():.2f} m, "
          f"z 4-8 s {z[4000:].min():.2f}..{z[4000:].max():.2f} m")
    assert est.forced_accepts >= 1
    assert z[4000:].min() > 1.0  # airborne near the setpoint (measured 1.5-2.0 m)
    assert np.abs(z_hat - z).max() < 0.8  # measured 0.74 m
