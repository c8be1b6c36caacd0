"""The hold input of both estimators, on the core (no ROS): while PX4 does not fly the controller's
commands (issue 27, item 5) the controller does not integrate against the vehicle PX4 flies, changes no
flight phase by itself, keeps its estimate on the vehicle, and on release starts from the thrust PX4 flew.

A vehicle (the package's nonlinear plant) with PX4's altitude (the px4 source: 50 Hz, 1 cm, stamped at the
sample) flies the estimator's command while engaged and PX4's own altitude hold otherwise: a pilot in
position mode who climbs 0.5 m, then hands back.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from altitude_lqg.estimators.fused import FusedEstimator
from altitude_lqg.estimators.ltr import AltitudeEstimator, EstimatorConfig
from altitude_lqg.plant.model import NonlinearPlant, PlantParams, load_plant
from altitude_lqg.plant.sensors import DEFAULT_SENSORS, AltitudeSensorModel
from altitude_lqg.synthesis.design import FUSED_WEIGHTS, design

DT = 1e-3
BOX = load_plant()
CONFIG = EstimatorConfig(sensor_source="px4", source_priority=("px4",))
# the fused estimator on Table 1's heaviest corner (its trim far from the design's); the paper's LTR design
# limit-cycles there on this source (u std 0.27, z std 6 cm in hover, 0.19 / 3.9 cm at 100 Hz), so it flies
# the nominal plant, its reference rate-limited (a step of the reference would saturate any hand-back)
PLANTS = {"fused": BOX.corners()[12], "ltr": BOX.nominal}


def px4_hold_thrust(plant: PlantParams, target_m: float, z: float, vz: float) -> float:
    """PX4's own altitude hold (position mode): its learnt hover thrust, a P loop on the climb rate."""
    v_sp = min(max(1.0 * (target_m - z), -1.0), 1.0)
    return min(max(plant.u_trim + 0.15 * (v_sp - vz), 0.05), 0.9)


class Vehicle:
    """The plant, PX4's local position as the px4 source, and who flies it (the estimator or PX4)."""

    def __init__(self, est, plant: PlantParams, seed: int = 2) -> None:
        self.est = est
        self.plant_params = plant
        self.plant = NonlinearPlant([plant], DT)
        self.sensor = AltitudeSensorModel(DEFAULT_SENSORS["px4"], 1, np.random.default_rng(seed), DT)
        self.k = 0
        self.px4_flies: float | None = None  # PX4's own hold at this altitude, else the estimator's command
        self.rows: list[tuple[float, ...]] = []  # t, z, z_hat, u estimator, u flown, x_i, phase

    @property
    def t(self) -> float:
        return self.k * DT

    def run(self, until_s: float, setpoint: float, hold: bool | None = None) -> None:
        while self.t < until_s - 1e-9:
            z, vz = float(self.plant.state[0, 0]), float(self.plant.state[0, 1])
            y = self.sensor.step(self.t, self.plant.state[:, 0])
            if y is not None:
                self.est.submit("px4", float(y[0]), max(self.t, 1e-9), self.t, 0.01)
            self.est.set_setpoint(setpoint)
            flown_by_px4 = self.px4_flies is not None
            if hold is not None:
                self.est.set_hold(hold and flown_by_px4, None)  # PX4's thrust is not published: unknown
            u = float(self.est.tick(self.t))
            flown = px4_hold_thrust(self.plant_params, self.px4_flies, z, vz) if flown_by_px4 else u
            self.plant.step(np.array([flown]))
            _, _, _, x_i = self.est.state_vector()
            self.rows.append((self.t, z, self.est.state_vector()[0], u, flown, x_i, float(self.est.phase_index)))
            self.k += 1

    def window(self, t0: float, t1: float) -> np.ndarray:
        a = np.array(self.rows)
        return a[(a[:, 0] >= t0) & (a[:, 0] < t1)]


def make(kind: str):
    if kind == "fused":
        return FusedEstimator(design(BOX.nominal, FUSED_WEIGHTS), CONFIG)
    return AltitudeEstimator(design(BOX.nominal), CONFIG.with_(max_climb_rate_mps=0.5))


def vehicle(kind: str) -> Vehicle:
    return Vehicle(make(kind), PLANTS[kind])


def pilot_flight(kind: str, hold: bool) -> Vehicle:
    """Take-off to 2 m, hover; at 8 s a pilot takes over in position mode and climbs to 2.5 m; at 13 s
    PX4 flies the controller's commands again."""
    v = vehicle(kind)
    v.run(8.0, 2.0, hold)
    v.px4_flies = 2.5
    v.run(13.0, 2.0, hold)
    v.px4_flies = None
    v.run(20.0, 2.0, hold)
    return v


@pytest.mark.parametrize("kind", ["fused", "ltr"])
def test_a_pilots_stretch_is_not_integrated_and_the_hand_back_is_bumpless(kind: str) -> None:
    held, free = pilot_flight(kind, hold=True), pilot_flight(kind, hold=False)
    h = held.window(8.0, 13.0)
    # held: the integrator stands still, the phase too, the estimate stays on the vehicle PX4 flies
    assert np.all(h[:, 5] == h[0, 5]) and np.all(h[:, 6] == h[0, 6])
    # (PX4's climb is not in the prediction, which assumes hover: the samples correct it)
    est_err = float(np.abs(h[:, 2] - h[:, 1]).max())
    assert est_err < 0.05
    assert h[-1, 1] == pytest.approx(2.5, abs=0.05)
    # the hand-back: the first commands start from the thrust PX4 flew (its hover thrust)
    steps = {}
    for name, v in (("held", held), ("free", free)):
        w = v.window(12.9, 13.3)
        px4_last = w[w[:, 0] < 13.0][-1, 4]
        first = w[w[:, 0] >= 13.0]
        steps[name] = (abs(first[0, 4] - px4_last), float(np.abs(first[:200, 4] - px4_last).max()))
    lowest = {name: float(v.window(13.0, 20.0)[:, 1].min()) for name, v in (("held", held), ("free", free))}
    f = free.window(8.0, 13.0)
    print(
        f"\n{kind}: hand-back step {steps['held'][0]:.4f} (largest in 0.2 s {steps['held'][1]:.4f}), lowest "
        f"{lowest['held']:.3f} m held; not held {steps['free'][0]:.4f} ({steps['free'][1]:.4f}), lowest "
        f"{lowest['free']:.3f} m, integrator {f[0, 5]:.3f} -> {f[-1, 5]:.3f}; estimate within "
        f"{100 * est_err:.1f} cm of the vehicle PX4 flew"
    )
    assert steps["held"][0] < 0.01
    # not held the controller flew its commands into a model of a vehicle it did not fly: the hand-back
    # starts far from PX4's thrust and the vehicle drops below the setpoint
    assert steps["free"][0] > 0.1
    # held: back to the setpoint from where the pilot left it, without going 20 % of the way below it
    # (measured: fused 3.2 cm, LTR 5.0 cm below; not held: fused to the ground, LTR 33 cm below)
    after = held.window(13.0, 20.0)
    assert after[-1, 1] == pytest.approx(2.0, abs=0.05)
    assert lowest["held"] > 2.0 - 0.2 * 0.5 and lowest["free"] < lowest["held"] - 0.2


def test_held_on_the_ground_no_take_off_until_released() -> None:
    """Fused: a setpoint before PX4 is engaged does not start a take-off (the vehicle is not the
    controller's); released, it takes off from there."""
    v = vehicle("fused")
    v.px4_flies = 0.0  # PX4 holds it on the ground (disarmed: the motors off)
    while v.t < 3.0:
        v.est.set_hold(True, 0.0)
        v.run(v.t + DT, 2.0)
    g = v.window(0.0, 3.0)
    assert v.est.phase == "landed" and np.all(g[:, 3] == pytest.approx(0.10)) and np.all(g[:, 5] == 0.0)
    v.px4_flies = None
    v.run(14.0, 2.0, hold=False)
    assert v.est.phase == "flight" and v.window(13.0, 14.0)[:, 1].mean() == pytest.approx(2.0, abs=0.03)


@pytest.mark.parametrize("kind", ["fused", "ltr"])
def test_a_known_thrust_flown_is_what_the_filter_predicts_with(kind: str) -> None:
    """Held with the thrust flown known (the bridge's own while engaged, 0 disarmed): that is the
    command and the prediction; a NaN is 'not known'."""
    v = vehicle(kind)
    est = v.est
    v.run(6.0, 2.0, hold=False)
    est.set_hold(True, 0.37)
    v.run(6.01, 2.0)
    assert est.u == pytest.approx(0.37) and est.status(v.t)["px4_hold"] is True
    est.set_hold(True, math.nan)
    v.run(6.02, 2.0)
    assert est.u != pytest.approx(0.37) and 0.3 < est.u < 0.7  # the learnt hover command
