"""FusedEstimator (ROS-free): every source fused, the reference switchable in flight on Table 1 corners,
validation, gating and re-anchoring, failsafe, take-off after the frame zero."""

from __future__ import annotations

import math

import numpy as np
import pytest

from altitude_lqg.design import DesignWeights, design
from altitude_lqg.estimator import EstimatorConfig
from altitude_lqg.fused_estimator import FusedEstimator
from altitude_lqg.model import NonlinearPlant, PlantParams, load_plant
from altitude_lqg.sensors import DEFAULT_SENSORS, AltitudeSensorModel

DT = 1e-3
WEIGHTS = DesignWeights(q_z=3, q_v=30, q_t=2.4e-5, q_i=0.01, r=30, mu=1e-4)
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
        self.sensors = {s: AltitudeSensorModel(DEFAULT_SENSORS[s], 1, rng, DT) for s in sources}
        self.t = 0.0
        self.log: dict[str, list[float]] = {"t": [], "z": [], "u": [], "z_hat": []}
        self.gaps: dict[str, float] = {}

    def run(self, until_s: float, setpoint: float, drop: dict[str, float] | None = None) -> None:
        rng = np.random.default_rng(int(self.t * 1000) + 7)
        while self.t < until_s - 1e-9:
            for name, sens in self.sensors.items():
                y = sens.step(self.t, self.plant.state[:, 0])
                if y is not None and not (drop and rng.random() < drop.get(name, 0.0)):
                    stamp = self.t - sens.spec.latency_s
                    self.est.submit(name, float(y[0]), max(stamp, 1e-9), self.t)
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
    assert st["slam.faults"] >= 1 and st["slam.rejected.gated"] >= 10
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
        gated[std] = est.valid["px4"].rejected["gated"]
    assert gated == {0.01: 1, 1.0: 0}


def test_a_malformed_px4_variance_is_a_counted_rejection(gains) -> None:
    from altitude_lqg.sensors import px4_std_reason

    assert [px4_std_reason(v) for v in (1e-4, 0.0, math.nan, math.inf, -1e-6, 1e9)] == [
        None, None, "non_finite", "non_finite", "out_of_range", "out_of_range"
    ]
    est = FusedEstimator(gains, EstimatorConfig(sensor_source="px4", source_priority=("px4",)))
    assert est.submit("px4", px4_std_reason(math.nan) or 0.0, 1e-3, 1e-3) == "non_finite"  # as the node submits it
    assert est.valid["px4"].rejected["non_finite"] == 1 and est.valid["px4"].accepted == 0


@pytest.mark.parametrize("source", ["slam", "px4"])
def test_a_heavy_vehicle_on_one_precise_source_keeps_its_frame(gains, source) -> None:
    """Table 1's heaviest corner from the ground on a 1 cm source alone: before d has learnt the weight,
    the model flies ahead of the vehicle on the ground and the innovations leave the gate. With no other
    source to contradict them that is model error: the samples are applied (model_resets), the source is
    not faulted and re-anchored (which moved the frame by the 1.5 m the estimate had run ahead)."""
    cfg = EstimatorConfig(sensor_source=source, source_priority=(source,))
    f = Flight(HEAVY, FusedEstimator(gains, cfg), seed=2, sources=(source,))
    f.run(1.0, 0.0)
    f.run(14.0, 2.0)
    st = f.est.status(f.t)
    err = f.window("z_hat", 1.0, 14.0) - f.window("z", 1.0, 14.0)
    print(f"\n{source}: |z_hat - z| max {np.abs(err).max():.3f} m, z at 14 s {f.log['z'][-1]:.3f} m, "
          f"{st['model_resets']} model resets")
    assert st[f"{source}.faults"] == 0
    assert st["model_resets"] == {"slam": 2, "px4": 0}[source]  # px4: 100 Hz without latency stays in the gate
    assert np.abs(err).max() < 0.13  # measured: slam 0.10 m, px4 0.05 m (at lift-off)
    assert abs(f.log["z"][-1] - 2.0) < 0.06  # measured: slam +4.0 cm, px4 +0.5 cm (still converging: issue 9)


# measured on the 16 corners, 10 s from the ground (seed = corner index): max |z_hat - z|; the true
# altitude's mean over the last 2 s, lowest and highest (the trim is still converging: issue 9)
ONE_SOURCE_CORNERS = {"slam": (0.110, 1.865, 2.038), "pressure": (0.225, 1.830, 2.068), "px4": (0.053, 1.918, 2.077)}


@pytest.mark.parametrize("source", list(ONE_SOURCE_CORNERS))
def test_each_precise_source_alone_on_every_corner(gains, source) -> None:
    """The node's estimator class (gating, cross-check, phases) on every Table 1 corner with one source:
    the frame is kept and every vehicle hovers near the setpoint. (GPS alone is issue 9's open case: it
    leaves 8 of 16 corners on the ground or climbing, so it is not asserted here.)"""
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
