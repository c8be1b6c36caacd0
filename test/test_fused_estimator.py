"""FusedEstimator (ROS-free): every source fused, the reference switchable in flight on Table 1 corners,
validation, gating and re-anchoring, failsafe, take-off after the frame zero."""

from __future__ import annotations

import math

import numpy as np
import pytest

from altitude_lqg.estimators.fused import FusedEstimator
from altitude_lqg.estimators.ltr import EstimatorConfig
from altitude_lqg.plant.model import NonlinearPlant, PlantParams, load_plant
from altitude_lqg.plant.sensors import DEFAULT_SENSORS, AltitudeSensorModel
from altitude_lqg.synthesis.design import FUSED_WEIGHTS, design

DT = 1e-3
WEIGHTS = FUSED_WEIGHTS
BOX = load_plant()
HEAVY = BOX.corners()[12]  # m 2.45, tau 0.1192, zeta 0.2395, tmax 41.9: the heaviest and slowest
LIGHT = BOX.corners()[1]  # m 1.65, tau 0.01, zeta 0.2395, tmax 45.2: the lightest and fastest


@pytest.fixture(scope="module")
def gains():
    return design(BOX.nominal, WEIGHTS)


class Flight:
    """One vehicle, its three sensors (stamped at the sample time, released after their latency), the estimator."""

    def __init__(self, plant: PlantParams, est: FusedEstimator, seed: int = 0, sources=("pressure", "gps", "slam")):
        self.plant = NonlinearPlant([plant], DT)
        self.est = est
        rng = np.random.default_rng(seed)
        vrng = np.random.default_rng([seed, 7])  # the GPS fix's Doppler velocity
        self.sensors = {s: AltitudeSensorModel(DEFAULT_SENSORS[s], 1, rng, DT, velocity_rng=vrng) for s in sources}
        self.t = 0.0
        self.log: dict[str, list[float]] = {"t": [], "z": [], "u": [], "z_hat": []}
        self.gaps: dict[str, float] = {}

    def run(self, until_s: float, setpoint: float | None, drop: dict[str, float] | None = None) -> None:
        rng = np.random.default_rng(int(self.t * 1000) + 7)
        while self.t < until_s - 1e-9:
            for name, sens in self.sensors.items():
                y = sens.step(self.t, self.plant.state[:, 0], self.plant.state[:, 1])
                if y is not None and not (drop and rng.random() < drop.get(name, 0.0)):
                    stamp = self.t - sens.spec.latency_s
                    self.est.submit(name, float(y[0]), max(stamp, 1e-9), self.t)
                    if sens.velocity is not None:
                        self.est.submit_velocity(name, float(sens.velocity[0]), max(stamp, 1e-9), self.t)
            if setpoint is not None:
                self.est.set_setpoint(setpoint)
            u = self.est.tick(self.t)
            self.plant.step(np.array([u]))
            for key, v in (("t", self.t), ("z", self.plant.state[0, 0]), ("u", u), ("z_hat", float(self.est.filter.z))):
                self.log[key].append(float(v))
            self.t += DT

    def window(self, key: str, t0: float, t1: float) -> np.ndarray:
        t = np.array(self.log["t"])
        return np.array(self.log[key])[(t >= t0) & (t < t1)]


def test_idles_on_the_ground_until_the_frame_zero_is_averaged(gains):
    f = Flight(BOX.nominal, FusedEstimator(gains, EstimatorConfig(sensor_source="gps")))
    f.run(1.0, 2.0)  # 5 GPS fixes: not yet the 10 of the frame zero
    assert f.est.phase == "landed" and np.all(f.window("u", 0.0, 1.0) == pytest.approx(0.10))
    f.run(4.0, 2.0)
    assert f.est.phase == "flight"
    assert f.est.status(f.t)["frame_std_m"] == pytest.approx(1.0 / math.sqrt(10), rel=0.25)


def test_a_start_in_the_air_hovers_there_until_a_setpoint_arrives(gains):
    """initial_altitude_m: in flight from the first tick, at that altitude, with no setpoint (0 would land)."""
    from altitude_lqg.estimators.fused import FusedSettings

    est = FusedEstimator(gains, EstimatorConfig(sensor_source="pressure"), FusedSettings(initial_altitude_m=2.0))
    f = Flight(BOX.nominal, est)
    f.plant.reset(z=2.0)
    f.run(6.0, None)
    z = f.window("z", 1.0, 6.0)
    print(f"\nstarted at 2 m, no setpoint: z {z.min():.3f} to {z.max():.3f} m")
    assert est.phase == "flight" and est.setpoint_m == 2.0
    assert np.abs(z - 2.0).max() < 0.1
    f.run(10.0, 3.0)
    assert abs(f.window("z", 9.0, 10.0).mean() - 3.0) < 0.05


def test_a_start_in_the_air_waits_for_its_first_sample_without_moving_the_frame(gains):
    """Real time: the controller may tick for seconds before the simulator's first sample arrives (the
    two-host flight). Nothing is lost yet, so no failsafe: the state and the hover command are held, and the
    first samples anchor the frame where the vehicle is (a dead-reckoned descent meanwhile put the frame
    0.9 m off)."""
    from altitude_lqg.estimators.fused import FusedSettings

    est = FusedEstimator(gains, EstimatorConfig(sensor_source="pressure"), FusedSettings(initial_altitude_m=2.0))
    for k in range(3000):  # 3 s without any sample
        u = est.tick(k * DT)
    st = est.status(3.0)
    assert u == pytest.approx(gains.u_trim) and float(est.filter.z) == 2.0
    assert not st["failsafe"] and st["failsafe_entries"] == 0
    f = Flight(BOX.nominal, est)
    f.t = 3.0
    f.plant.reset(z=2.0)
    f.run(10.0, None)
    z = f.window("z", 6.0, 10.0)
    print(f"\nfirst sample 3 s after the start: hover {z.mean():.3f} m")
    assert abs(z.mean() - 2.0) < 0.03 and est.status(f.t)["failsafe_entries"] == 0


@pytest.mark.parametrize("plant", [HEAVY, LIGHT], ids=["heavy", "light"])
def test_gps_alone_with_its_velocity_takes_off_and_hovers_on_the_corners(gains, plant):
    """Issue 9's GPS-alone case through the estimator core (arrival checks, latency, the velocity path):
    take-off to 2 m on GPS's altitude and Doppler velocity only, then 25 s of hover."""
    f = Flight(plant, FusedEstimator(gains, EstimatorConfig(sensor_source="gps")), seed=3, sources=("gps",))
    f.run(45.0, 2.0)
    z = f.window("z", 20.0, 45.0)
    st = f.est.status(f.t)
    print(f"\nGPS alone, {plant}: hover {z.mean():.3f} m, within {np.abs(z - 2.0).max():.3f} m of 2 m, RMS about "
          f"its mean {z.std():.3f} m; velocity samples fused {st['gps.velocity_applied']}")
    assert f.est.phase == "flight" and st["gps.velocity_applied"] > 150
    assert np.abs(z - 2.0).max() < 1.0 and z.std() < 0.3  # issue 9's targets: 1 m, 0.3 m RMS


def test_gps_velocity_samples_are_checked_and_counted(gains):
    est = FusedEstimator(gains, EstimatorConfig(sensor_source="gps"))
    assert est.fuses_velocity("gps") and not est.fuses_velocity("pressure")
    assert est.submit_velocity("pressure", 0.0, 1.0, 1.0) == "ignored"
    assert est.submit_velocity("gps", float("nan"), 1.0, 1.0) == "non_finite"
    assert est.submit_velocity("gps", 500.0, 1.0, 1.0) == "out_of_range"
    assert est.submit_velocity("gps", 0.1, 1.0, 1.0) is None
    assert est.submit_velocity("gps", 0.1, 0.5, 1.0) == "out_of_order"
    st = est.status(1.0)
    assert (st["gps.velocity_rejected.non_finite"], st["gps.velocity_rejected.out_of_range"]) == (1, 1)
    assert "pressure.velocity_applied" not in st
    est.tick(1.0)  # landed: the sample is fused (z' = 0 known there), nothing moves, nothing breaks
    assert math.isfinite(est.u) and float(est.filter.v) == 0.0


@pytest.mark.parametrize("plant", [BOX.nominal, HEAVY, LIGHT], ids=["nominal", "heavy", "light"])
def test_switch_to_gps_in_hover_holds_altitude_on_the_corners(gains, plant):
    """The failure of the LTR estimator (issue 9): take off on pressure, hover at 2 m, reference -> GPS."""
    f = Flight(plant, FusedEstimator(gains, EstimatorConfig(sensor_source="pressure")), seed=2)
    f.run(14.0, 2.0)
    before = f.window("z", 10.0, 14.0).mean()
    f.est.request_source("gps")
    f.run(34.0, 2.0)
    assert f.est.active == "gps" and f.est.switches == 1
    z = f.window("z", 14.0, 34.0)
    assert np.abs(z - before).max() < 0.10
    assert np.sqrt(np.mean((z - before) ** 2)) < 0.05
    assert abs(z.mean() - 2.0) < 0.3


def test_lossy_barometer_is_a_slower_sensor_not_a_fault(gains):
    f = Flight(BOX.nominal, FusedEstimator(gains, EstimatorConfig(sensor_source="pressure")), seed=3,
               sources=("pressure",))
    f.run(20.0, 2.0, drop={"pressure": 0.3})
    st = f.est.status(f.t)
    assert st["failsafe_entries"] == 0 and st["fallbacks"] == 0 and st["pressure.faults"] == 0
    assert np.sqrt(np.mean((f.window("z", 12.0, 20.0) - 2.0) ** 2)) < 0.05


def test_a_slam_jump_is_gated_and_re_anchored(gains):
    f = Flight(BOX.nominal, FusedEstimator(gains, EstimatorConfig(sensor_source="slam")), seed=4)
    f.run(12.0, 2.0)
    f.sensors["slam"].bias += 3.0  # the SLAM map jumped by 3 m
    f.run(22.0, 2.0)
    st = f.est.status(f.t)
    # the jump is a fault from its first min_samples (3) gated samples, against the barometer and GPS
    assert st["slam.faults"] == 1 and st["slam.rejected.gated"] >= 3
    assert np.abs(f.window("z", 12.0, 22.0) - 2.0).max() < 0.15  # flown on the barometer meanwhile
    assert st["active_source"] == "slam"  # back on SLAM, re-anchored
    assert abs(st["slam.offset_m"] - 3.0) < 0.1


def test_losing_every_source_in_flight_brakes_to_a_descent(gains):
    f = Flight(BOX.nominal, FusedEstimator(gains, EstimatorConfig(sensor_source="pressure")), seed=5,
               sources=("pressure",))
    f.run(10.0, 2.0)
    f.sensors["pressure"].enabled = False
    f.run(13.0, 2.0)
    assert f.est.info.failsafe and f.est.failsafe_entries == 1
    v = np.diff(f.window("z", 11.5, 13.0)) / DT
    assert -1.0 < v.mean() < 0.0  # descending slowly, not climbing, not falling
    assert all(math.isfinite(u) for u in f.log["u"])


def test_rejections_are_counted_and_never_reach_the_filter(gains):
    est = FusedEstimator(gains)
    for value, stamp, reason in [
        (math.nan, 0.0, "non_finite"),
        (1e9, 0.0, "out_of_range"),
        (1.0, 5.0, "future_stamp"),
        (1.0, -10.0, "stale"),
        ("no_fix", 0.0, "no_fix"),
    ]:
        assert est.submit("pressure", value, stamp, 0.0) == reason
    assert est.rejected_total() == 5
    assert est.tick(0.0) == pytest.approx(0.10)



def test_px4_samples_are_gated_with_their_own_variance(gains) -> None:
    """px4 carries PX4's epv with each sample: 0.5 m off is gated at epv 1 cm, accepted at epv 1 m (the
    LTR estimator takes the argument and ignores it: its observer gains are fixed per source)."""
    gated = {}
    for std in (0.01, 1.0):
        est = FusedEstimator(gains, EstimatorConfig(sensor_source="px4", source_priority=("px4",)))
        rng = np.random.default_rng(1)
        for k in range(500):  # on the ground, px4 at 100 Hz with 1 cm noise: the frame zero
            t = k * DT
            if k % 10 == 0:
                assert est.submit("px4", float(rng.normal(0.0, 0.01)), max(t, 1e-9), t, 0.01) is None
            est.tick(t)
        t = 500 * DT
        assert est.submit("px4", 0.5, t, t, std) is None
        est.tick(t)
        gated[std] = est.status(t)["px4.rejected.gated"]
    assert gated == {0.01: 1, 1.0: 0}


def test_a_malformed_px4_variance_is_a_counted_rejection(gains) -> None:
    from altitude_lqg.plant.sensors import px4_std_reason

    assert [px4_std_reason(v) for v in (1e-4, 0.0, math.nan, math.inf, -1e-6, 1e9)] == [
        None, None, "non_finite", "non_finite", "out_of_range", "out_of_range"
    ]
    est = FusedEstimator(gains, EstimatorConfig(sensor_source="px4", source_priority=("px4",)))
    assert est.submit("px4", px4_std_reason(math.nan) or 0.0, 1e-3, 1e-3) == "non_finite"  # as the node submits it
    assert est.valid["px4"].rejected["non_finite"] == 1 and est.valid["px4"].accepted == 0


@pytest.mark.parametrize("source", ["slam", "px4"])
def test_a_heavy_vehicle_on_one_precise_source_keeps_its_frame(gains, source) -> None:
    """Table 1's heaviest corner from the ground on a 1 cm source alone. The ground holds the vehicle while
    its thrust is below its weight, which says only that the trim is off: d's uncertainty is kept from
    collapsing until it lifts (hold_trim_uncertainty). The source is not faulted and the frame is kept. On
    SLAM (30 Hz, 30 ms late) the model ran 0.1 m ahead of the vehicle at lift-off while the take-off climbed
    at 3 m/s^2, and a gated sample was taken as model error (model_resets); the take-off's 1.5 m/s^2
    (``takeoff_accel_mps2``) leaves the samples inside the gate."""
    cfg = EstimatorConfig(sensor_source=source, source_priority=(source,))
    f = Flight(HEAVY, FusedEstimator(gains, cfg), seed=2, sources=(source,))
    f.run(1.0, 0.0)
    f.run(14.0, 2.0)
    st = f.est.status(f.t)
    err = f.window("z_hat", 1.0, 14.0) - f.window("z", 1.0, 14.0)
    print(f"\n{source}: |z_hat - z| max {np.abs(err).max():.3f} m, z at 14 s {f.log['z'][-1]:.3f} m, "
          f"{st['model_resets']} model resets")
    assert st[f"{source}.faults"] == 0
    assert st["model_resets"] == 0  # slam: 1 at a 3 m/s^2 take-off, 2 before d learnt the climb's drag error
    # measured: slam 0.068 m, px4 0.047 m (at PX4's 50 Hz, issue 27; 0.034 m at 100 Hz)
    assert np.abs(err).max() < {"slam": 0.075, "px4": 0.05}[source]
    assert abs(f.log["z"][-1] - 2.0) < 0.025  # measured: +0.3 / +0.2 cm (was -2.6 / -1.6 cm)


# bounds on the lowest (heavier) / highest (lighter) z [m] and on the time until back within 5 cm for good [s];
# measured (seed 2): 1.781 / 1.833 / 1.613 m, 2.59 / 2.27 / 4.31 s (x1.2, SLAM / px4 / barometer), 2.180 /
# 2.133 / 2.296 m, 2.37 / 2.12 / 2.80 s (x0.85); seeded and offline, the same on every run: bounds 1 cm and
# 0.1 s beyond them. Issue 24's target is 2 s: not met (README)
PAYLOAD = {
    ("slam", 1.2): (1.77, 2.69), ("px4", 1.2): (1.82, 2.37), ("pressure", 1.2): (1.60, 4.41),
    ("slam", 0.85): (2.19, 2.47), ("px4", 0.85): (2.14, 2.22), ("pressure", 0.85): (2.31, 2.90),
}


@pytest.mark.parametrize(("source", "factor"), list(PAYLOAD), ids=[f"{s}-{f:g}" for s, f in PAYLOAD])
def test_a_payload_step_in_hover_is_learnt_by_the_adaptation(gains, source, factor) -> None:
    """The nominal vehicle hovering on one source picks up 20 % of its weight, or drops 15 %. The innovations
    say a force acts that the calm filter does not follow: the adaptation opens d (no model reset, no fault)
    and the new trim is learnt."""
    cfg = EstimatorConfig(sensor_source=source, source_priority=(source,))
    f = Flight(BOX.nominal, FusedEstimator(gains, cfg), seed=2, sources=(source,))
    f.run(10.0, 2.0)
    f.plant.g[:] = factor * BOX.nominal.g
    f.run(16.0, 2.0)
    st = f.est.status(f.t)
    z, t = f.window("z", 10.0, 16.0), f.window("t", 10.0, 16.0)
    out = np.flatnonzero(np.abs(z - 2.0) > 0.05)
    back = t[out[-1]] - 10.0 if out.size else 0.0
    extreme = z.min() if factor > 1 else z.max()
    print(f"\n{source} x{factor:g}: {st['model_resets']} model resets, {st['adaptation_rises']} rises, extreme "
          f"{extreme:.3f} m, within 5 cm from {back:.2f} s")
    bound, settle = PAYLOAD[(source, factor)]
    assert st[f"{source}.faults"] == 0 and st["model_resets"] == 0 and st["adaptation_rises"] >= 1
    assert (extreme > bound) if factor > 1 else (extreme < bound)
    assert back < settle
    assert abs(z[-1] - 2.0) < 0.05


# measured on the 16 corners, 10 s from the ground (seed = corner index): max |z_hat - z|; the true
# altitude's mean over the last 2 s, lowest and highest (the trim is still converging: issue 9)
ONE_SOURCE_CORNERS = {"slam": (0.110, 1.942, 2.029), "pressure": (0.214, 1.856, 2.049), "px4": (0.047, 1.957, 2.028)}


@pytest.mark.parametrize("source", list(ONE_SOURCE_CORNERS))
def test_each_precise_source_alone_on_every_corner(gains, source) -> None:
    """The node's estimator class (gating, cross-check, phases) on every Table 1 corner with one source:
    the frame is kept and every vehicle hovers near the setpoint (GPS alone: its own test below)."""
    err_max, lo, hi = ONE_SOURCE_CORNERS[source]
    cfg = EstimatorConfig(sensor_source=source, source_priority=(source,))
    worst, means = 0.0, []
    for i, plant in enumerate(BOX.corners()):
        f = Flight(plant, FusedEstimator(gains, cfg), seed=i, sources=(source,))
        f.run(0.5, 0.0)
        f.run(10.0, 2.0)
        worst = max(worst, float(np.abs(np.array(f.log["z_hat"]) - np.array(f.log["z"])).max()))
        means.append(float(f.window("z", 8.0, 10.0).mean()))
        assert f.est.status(f.t)[f"{source}.faults"] == 0, i
    print(f"\n{source} alone, 16 corners: |z_hat - z| max {worst:.3f} m, hover {min(means):.3f}..{max(means):.3f} m")
    assert worst <= err_max + 0.02
    assert lo - 0.02 <= min(means) and max(means) <= hi + 0.02



def test_gps_alone_holds_every_corner_for_a_minute(gains) -> None:
    """Issue 9's GPS-alone target offline (barometer and SLAM absent; GPS's altitude and Doppler velocity):
    take-off to 2 m, then 60 s of hover from 5 s after the take-off trajectory, on the 16 corners."""
    from altitude_lqg.evaluation.fused_loop import FusedScenario, arrival_time, fly

    sc = FusedScenario(step_s=1e9, land_s=1e9, duration_s=90.0)
    res = fly(BOX.corners(), gains, ("gps",), "gps", 0, sc)
    t, z = res.t, res.z
    ends = arrival_time(t, res.extra["r_traj"], 2.0, 0.0)
    own, err, took = [], [], []
    for i in range(len(BOX.corners())):
        end = ends[i]
        w = (t >= end + 5.0) & (t < end + 65.0)
        assert np.all(np.isfinite(z[i])) and t[-1] >= end + 64.9, (i, end)
        own.append(z[i, w].std())
        err.append(np.abs(z[i, w] - 2.0).max())
        took.append(end - sc.takeoff_s)
    print(f"\nGPS alone, 16 corners, 60 s hover: RMS about its own mean max {max(own):.3f} m, |z - 2| max "
          f"{max(err):.3f} m, take-off up to {max(took):.1f} s")
    # targets 0.3 m and 1 m (plus the frame zero's uncertainty); measured 0.226 m and 0.719 m (0.192 m and
    # 0.683 m with the trim learnt ten times slower, 0.003 N/sqrt(s), which left the heaviest corner 1 m low
    # for 40 s in flight; 0.235 m and 0.784 m before the lift-off moved the frame to the GPS home)
    assert max(own) <= 0.235 and max(err) <= 0.74


def test_a_minute_of_hover_keeps_the_estimate_on_the_truth_on_every_corner(gains) -> None:
    """Issue 9: every source fused, the barometer, SLAM or GPS the reference, 60 s of hover from 5 s after
    the take-off trajectory on the 16 corners: estimate minus truth (frame error included) <= 5 cm RMS,
    and no drift (the hover's last 10 s against its first)."""
    from altitude_lqg.evaluation.fused_loop import FusedScenario, arrival_time, fly

    sc = FusedScenario(step_s=1e9, land_s=1e9, duration_s=80.0)
    measured = {"pressure": (0.0110, 0.0137), "slam": (0.0055, 0.0074), "gps": (0.0086, 0.0076)}
    for ref, (rms_measured, drift_measured) in measured.items():
        res = fly(BOX.corners(), gains, ("pressure", "gps", "slam"), ref, 0, sc)
        t, z, zh = res.t, res.z, res.z_hat
        ends = arrival_time(t, res.extra["r_traj"], 2.0, 0.0)
        rms, drift = [], []
        for i in range(len(BOX.corners())):
            end = ends[i]
            w = (t >= end + 5.0) & (t < end + 65.0)
            assert t[-1] >= end + 64.9, (ref, i)
            rms.append(np.sqrt(np.mean((zh[i, w] - z[i, w]) ** 2)))
            tenth = np.count_nonzero(w) // 6
            drift.append(abs(z[i, w][-tenth:].mean() - z[i, w][:tenth].mean()))
        print(f"\n{ref} reference, 60 s hover: estimate - truth RMS max {max(rms):.4f} m, drift {max(drift):.4f} m")
        # target 5 cm; bounds near the measured values
        assert max(rms) <= rms_measured + 0.002 and max(drift) <= drift_measured + 0.003, ref
