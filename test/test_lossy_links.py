"""Gaps are gaps (issue 14), ROS-free: samples lost at random on a lossy link make a slower sensor,
not a fault. The estimator core flies the simulated vehicle at 1 kHz with 30 % (and 50 %) of every
sensor's samples dropped at random (seeded); no timeout, no fault, no fallback, no failsafe, and the
1 m step still meets the clean-link targets; on the paper's LTR loop (one source flown) and on the shipped
default (``estimator: fused``, every source fused, the lossy source the reference, in hover at 2 m from the
start). The simulator's command hold (CommandHold) is tested here too: stale and out-of-order stamped
commands are dropped, a silent link times out."""

from __future__ import annotations

import numpy as np
import pytest

from altitude_lqg.estimators.fused import FusedEstimator, FusedSettings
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
from altitude_lqg.synthesis.design import FUSED_WEIGHTS, design

DT = 1e-3


@pytest.fixture(scope="module")
def gains():
    return design(PlantParams(), rate_hz=1000.0)


@pytest.fixture(scope="module")
def fused_gains():
    return design(PlantParams(), FUSED_WEIGHTS, rate_hz=1000.0)


def fly_lossy(gains, loss: float, source: str, seed: int, duration_s: float = 40.0, t_step: float = 20.0,
              fused: bool = False):
    """``fused``: the default estimator (``gains`` its design), hovering at 2 m from the start, every source fused."""
    rng = np.random.default_rng(seed)
    cfg = EstimatorConfig(sensor_source=source)
    est = FusedEstimator(gains, cfg, FusedSettings(initial_altitude_m=2.0)) if fused else AltitudeEstimator(gains, cfg)
    # the simulated SLAM dropouts off: every gap here is a lost message
    sensors = {"slam": DEFAULT_SENSORS["slam"].with_(dropout_rate_hz=0.0)}
    veh = SimulatedVehicle(PlantParams(), DT, sensors=sensors, seed=seed, z0_m=2.0, home_altitude_m=350.0)
    conv = {"pressure": PressureConverter(), "gps": GpsConverter(), "slam": SlamConverter()}
    n = round(duration_s / DT)
    rec = np.empty((n, 2))
    startup_fallbacks = 0
    intervals: list[float] = []
    last = None
    for k in range(n):
        t = veh.t
        if abs(t - 1.0) < DT / 2:
            startup_fallbacks = est.fallbacks  # the default in the air: the first sample's source first
        if abs(t - t_step) < DT / 2:
            est.set_setpoint(3.0 if fused else 1.0)  # the LTR's frame is the start's, the default's the ground's
        for s in veh.samples():
            if rng.random() < loss:
                continue  # lost on the link
            if s.source == source:
                if last is not None:
                    intervals.append(t - last)
                last = t
            y = conv[s.source](0, s.value) if s.source == "gps" else conv[s.source](s.value)
            est.submit(s.source, y, s.stamp_s, t)
            if fused and s.velocity_mps is not None:
                est.submit_velocity(s.source, s.velocity_mps, s.stamp_s, t)
        veh.step(est.tick(t))
        rec[k] = (veh.t, veh.z)
    return rec, est, np.array(intervals), startup_fallbacks


def _figures(rec, t_step: float, end: float) -> tuple[float, float]:
    t, z = rec[:, 0], rec[:, 1]
    hover = z[(t > t_step - 2.0) & (t <= t_step)].mean()
    target = hover + 1.0
    overshoot = (z[(t > t_step) & (t <= end)].max() - target) / 1.0
    late = z[(t > t_step + 5.0) & (t <= t_step + 10.0)] - target
    return overshoot, float(np.abs(late).max())


@pytest.mark.parametrize("source", ["pressure", "slam"])
def test_30_percent_loss_is_a_slower_sensor_not_a_fault(gains, source):
    rec, est, intervals, _ = fly_lossy(gains, 0.30, source, seed=5)
    overshoot, late_err = _figures(rec, 20.0, 40.0)
    st = est.status(40.0)
    faults = {n: s.faults for n, s in est.sources.items()}
    gated = {n: s.rejected["gated"] for n, s in est.sources.items()}
    print(
        f"\n{source}, 30 % loss: mean interval {1e3 * intervals.mean():.1f} ms (max {1e3 * intervals.max():.0f} ms),"
        f" overshoot {100 * overshoot:.1f} %, error 5-10 s after the step max {late_err:.3f} m, "
        f"fallbacks {st['fallbacks']}, failsafe entries {st['failsafe_entries']}, faults {faults}, gated {gated}"
    )
    nominal = 1.0 / (50.0 if source == "pressure" else 30.0)
    assert intervals.mean() == pytest.approx(nominal / 0.7, rel=0.05)  # the sensor really got slower
    assert st["fallbacks"] == 0 and st["switches"] == 0 and st["failsafe_entries"] == 0
    assert all(v == 0 for v in faults.values())
    # issue 14's targets are 10 % and 0.15 m; measured about 2 % and 0.04 m (pressure), 0.02 m (SLAM)
    assert overshoot <= 0.05 and late_err <= 0.08


def test_50_percent_loss_still_holds_the_barometer(gains):
    rec, est, _, _ = fly_lossy(gains, 0.50, "pressure", seed=6)
    overshoot, late_err = _figures(rec, 20.0, 40.0)
    st = est.status(40.0)
    print(f"\npressure, 50 % loss: overshoot {100 * overshoot:.1f} %, late error {late_err:.3f} m, {st['fallbacks']=}")
    assert st["failsafe_entries"] == 0
    assert overshoot <= 0.05 and late_err <= 0.10  # measured about 2 % and 0.06 m


# the default's flights: 3 s of hover, the step, 10 s after it (its figures' windows); measured overshoot and
# error 5-10 s after the step (seeded): 30 % on the barometer, 30 % on SLAM, 50 % on the barometer
FUSED_LOSSY = {("pressure", 0.30): (0.011, 0.011), ("slam", 0.30): (0.010, 0.010), ("pressure", 0.50): (0.008, 0.019)}


@pytest.mark.parametrize(("source", "loss"), list(FUSED_LOSSY))
def test_default_loss_is_a_slower_sensor_not_a_fault(fused_gains, source, loss):
    """The default (every source fused, each losing ``loss`` of its samples, ``source`` the reference): no
    timeout, fault, fallback or failsafe; the 1 m step within the measured figures."""
    rec, est, intervals, startup = fly_lossy(fused_gains, loss, source, seed=5 if loss < 0.5 else 6,
                                             duration_s=13.0, t_step=3.0, fused=True)
    overshoot, late_err = _figures(rec, 3.0, 13.0)
    st = est.status(13.0)
    faults = {n: int(st[f"{n}.faults"]) for n in ("pressure", "gps", "slam")}
    print(f"\nfused, {source} the reference, {100 * loss:.0f} % loss: mean interval {1e3 * intervals.mean():.1f} ms, "
          f"overshoot {100 * overshoot:.1f} %, error 5-10 s after the step max {late_err:.3f} m, fallbacks "
          f"{st['fallbacks']} ({startup} at start-up), failsafe entries {st['failsafe_entries']}, faults {faults}")
    nominal = 1.0 / (50.0 if source == "pressure" else 30.0)
    assert intervals.mean() == pytest.approx(nominal / (1.0 - loss), rel=0.06)
    # at start-up in the air the reference is the first source to deliver (SLAM, 30 ms late: the barometer)
    assert st["fallbacks"] == startup <= 1 and st["failsafe_entries"] == 0
    assert all(v == 0 for v in faults.values())
    want_over, want_err = FUSED_LOSSY[(source, loss)]
    assert overshoot <= want_over + 0.01 and late_err <= want_err * 1.15 + 0.003  # measured + 1 % / 15 % + 3 mm


def test_command_hold_drops_stale_commands_and_times_out():
    from altitude_lqg.nodes.simulator_ros import CommandHold

    h = CommandHold(0.5, timeout_s=0.1, action="zero")
    assert h.command(0.0) == (0.5, False)  # before the first command: the initial one, no timeout
    h.stamped_command(0.6, stamp_s=10.00, clock_s=10.01, wall=1.0)
    h.stamped_command(0.7, stamp_s=9.99, clock_s=10.02, wall=1.01)  # out of order
    h.stamped_command(0.8, stamp_s=9.80, clock_s=10.02, wall=1.02)  # older than the timeout
    h.plain_command(0.9, wall=1.03)  # the stamped stream is flowing: ignored
    assert (h.u, h.stamped, h.stale, h.unstamped) == (0.6, 1, 2, 1)
    assert h.command(1.05) == (0.6, False)
    assert h.command(1.2) == (0.0, True)  # silent for more than 0.1 s: motors off, counted once
    assert h.command(1.3) == (0.0, False) and h.timeouts == 1
    h.plain_command(0.55, wall=1.4)  # stamped stream gone: thrust_cmd is flown again
    assert h.command(1.41) == (0.55, False)
    hold = CommandHold(0.5, timeout_s=0.1, action="hold")
    hold.plain_command(0.45, wall=0.0)
    assert hold.command(1.0) == (0.45, True) and hold.timeouts == 1
