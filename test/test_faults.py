"""Sensor faults against the controller's estimator, offline (no ROS), deterministic.

The loop is the lockstep loop of the nodes without the transport: the simulator's
:class:`SimulatedVehicle` (nonlinear plant, three sensors with noise, latency, drift) with a
:class:`~altitude_lqg.testing.faults.FaultInjector` on its sensor hooks, the controller node's converters
and :class:`~altitude_lqg.estimator.AltitudeEstimator` (validation, innovation gating, fallback).

Every scenario is flown twice with the same noise seeds, without and with the fault, so the
"altitude deviation" printed is the fault's own effect: max |z_fault - z_clean| after the fault.
Run with ``-s`` to see the figures (also in docs/reliability.md).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import pytest

from altitude_lqg.design import DigitalGains, design
from altitude_lqg.errors import UserError
from altitude_lqg.estimator import AltitudeEstimator, EstimatorConfig, GpsConverter, PressureConverter, SlamConverter
from altitude_lqg.model import PlantParams
from altitude_lqg.sensors import DEFAULT_SENSORS, SOURCES
from altitude_lqg.testing.faults import Fault, FaultInjector
from altitude_lqg.vehicle import SimulatedVehicle

HOME_M = 350.0
DT = 1e-3

# measured deviations [m] (deterministic: same seeds); docs/reliability.md's fault table states them.
# Re-measure with `pytest -s test/test_faults.py` when the estimator changes, here and in the table.
MEASURED_DEVIATION_M = {
    "barometer step +2 m": 0.0257,
    "SLAM jump +1 m": 0.0231,
    "SLAM dropout 3 s": 0.0218,
    "GPS jump +20 m": 0.2002,
    "GPS jump +5 m (inside the gate)": 1.5907,
    "GPS freeze + 1 m setpoint step": 0.1536,
}
DEVIATION_TOL = 0.15  # relative: a change of the estimator that moves a figure by more must re-measure it


def assert_deviation(fig: dict, name: str) -> None:
    want = MEASURED_DEVIATION_M[name]
    assert fig["deviation_m"] == pytest.approx(want, rel=DEVIATION_TOL), name


@functools.cache
def gains() -> DigitalGains:
    return design(PlantParams())


@dataclass
class Flight:
    t: np.ndarray
    z: np.ndarray
    u: np.ndarray
    active: list[str | None]
    estimator: AltitudeEstimator

    def status(self) -> dict[str, object]:
        return self.estimator.status(float(self.t[-1]))

    def count(self, what: str) -> dict[str, int]:
        st = self.status()
        return {n: int(st[f"{n}.{what}"]) for n in SOURCES}


def converters(v: SimulatedVehicle) -> dict[str, object]:
    """The controller node's converters, referenced to the truth (so the estimate starts right)."""
    return {
        "pressure": PressureConverter(v.reference_pressure_pa),
        "gps": GpsConverter(HOME_M),
        "slam": SlamConverter(0.0),
    }


def convert(conv: dict[str, object], s) -> float | str:
    """A simulator sample as the node's handler converts it (GPS with a valid fix)."""
    return conv["gps"](0, s.value) if s.source == "gps" else conv[s.source](s.value)


def fly(
    source: str,
    faults: list[Fault],
    duration_s: float,
    switch: tuple[float, str] | None = None,
    setpoints: tuple[tuple[float, float], ...] = (),
    seed: int = 7,
) -> Flight:
    """Hover at 2 m on ``source`` (the estimate starts right: converters referenced to the truth)."""
    sensors = {"slam": DEFAULT_SENSORS["slam"].with_(dropout_rate_hz=0.0)}  # only injected dropouts
    v = SimulatedVehicle(PlantParams(), DT, sensors=sensors, seed=seed, z0_m=2.0, home_altitude_m=HOME_M)
    e = AltitudeEstimator(gains(), EstimatorConfig(sensor_source=source))
    conv = converters(v)
    e.set_setpoint(2.0)
    injector = FaultInjector(faults)
    n = round(duration_s / DT)
    t_out, z_out, u_out, active = np.empty(n), np.empty(n), np.empty(n), []
    pending = sorted(setpoints)
    for k in range(n):
        now = v.t
        if switch is not None and abs(now - switch[0]) < DT / 2:
            e.request_source(switch[1])
        while pending and now >= pending[0][0] - DT / 2:
            e.set_setpoint(pending.pop(0)[1])
        injector.apply(v)
        for s in v.samples():
            e.submit(s.source, convert(conv, s), s.stamp_s, now)
        u = e.tick(now)
        assert math.isfinite(u) and 0.0 <= u <= 1.0
        v.step(u)
        t_out[k], z_out[k], u_out[k] = v.t, v.z, u
        active.append(e.active)
    return Flight(t_out, z_out, u_out, active, e)


def deviation(clean: Flight, faulty: Flight, after_s: float) -> float:
    """The fault's own effect on the altitude: max |z_fault - z_clean| from after_s on [m]."""
    m = clean.t >= after_s
    return float(np.max(np.abs(faulty.z[m] - clean.z[m])))


def sources_used(f: Flight, after_s: float) -> list[str | None]:
    seq: list[str | None] = []
    for t, a in zip(f.t, f.active, strict=True):
        if t >= after_s and (not seq or seq[-1] != a):
            seq.append(a)
    return seq


def report(name: str, clean: Flight, faulty: Flight, fault_s: float) -> dict[str, object]:
    gated = {k: v - clean.count("rejected.gated")[k] for k, v in faulty.count("rejected.gated").items()}
    fig = {
        "deviation_m": round(deviation(clean, faulty, fault_s), 4),
        "gated": gated,
        "faults": faulty.count("faults"),
        "fallbacks": int(faulty.status()["fallbacks"]) - int(clean.status()["fallbacks"]),
        "sources": sources_used(faulty, fault_s - 0.5),
    }
    print(f"\n{name}: {fig}")
    return fig


# --- the fault model itself ---------------------------------------------------------------------


def test_fault_schedule_validates_and_offsets():
    with pytest.raises(UserError):
        Fault("sonar", "step", 1.0)
    with pytest.raises(UserError):
        Fault("gps", "explode", 1.0)
    with pytest.raises(UserError):
        Fault("gps", "jump", -1.0)
    with pytest.raises(UserError):
        Fault("gps", "jump", 1.0, duration_s=0.0)
    f = Fault("pressure", "drift", 2.0, duration_s=3.0, magnitude=0.5)
    assert f.offset_m(1.9) == 0.0 and f.offset_m(4.0) == pytest.approx(1.0) and f.offset_m(5.0) == 0.0
    assert Fault("gps", "jump", 1.0, magnitude=5.0).offset_m(100.0) == 5.0


def test_injector_acts_on_the_vehicle_sensors():
    v = SimulatedVehicle(PlantParams(), DT, seed=1, z0_m=2.0, home_altitude_m=HOME_M)
    inj = FaultInjector([Fault("slam", "dropout", 0.1, 0.2), Fault("gps", "freeze", 0.0), Fault("gps", "jump", 0.0)])
    seen = {n: [] for n in SOURCES}
    for _ in range(400):
        inj.apply(v)
        for s in v.samples():
            seen[s.source].append((v.t, s.value))
        v.step(v.params.u_trim)
    slam_t = np.array([t for t, _ in seen["slam"]])
    assert not np.any((slam_t > 0.1 + 0.04) & (slam_t < 0.3))  # nothing released during the dropout
    assert np.any(slam_t > 0.31)  # back afterwards
    gps = [val for _, val in seen["gps"]]
    assert len(gps) >= 2 and len(set(gps)) == 1  # frozen at its first value
    assert v.sensors["slam"].enabled


# --- detection and fallback ------------------------------------------------------------------------


@functools.cache
def clean_flight(source: str, duration_s: float, switch=None, setpoints=()) -> Flight:
    return fly(source, [], duration_s, switch, setpoints)


def test_barometer_step_is_gated_and_falls_back():
    """Barometer steps by 2 m at 5 s and stays: gated, faulted, another source flies; once the
    barometer's new offset is learnt it is requested again; the vehicle barely notices."""
    faults = [Fault("pressure", "step", 5.0, magnitude=2.0)]
    clean, faulty = clean_flight("pressure", 12.0), fly("pressure", faults, 12.0)
    fig = report("barometer step +2 m", clean, faulty, 5.0)
    assert fig["gated"]["pressure"] >= EstimatorConfig().gate_max_consecutive
    assert fig["faults"]["pressure"] == 1 and fig["fallbacks"] >= 1
    assert fig["sources"] == ["pressure", "slam", "pressure"]
    assert_deviation(fig, "barometer step +2 m")


def test_slam_jump_is_gated_and_falls_back():
    """SLAM re-localises 1 m off at 5 s: gated within a few samples, falls back, re-aligns, < 5 cm."""
    faults = [Fault("slam", "jump", 5.0, magnitude=1.0)]
    clean, faulty = clean_flight("slam", 10.0), fly("slam", faults, 10.0)
    fig = report("SLAM jump +1 m", clean, faulty, 5.0)
    assert fig["gated"]["slam"] >= 1
    assert fig["fallbacks"] == 1 and fig["sources"] == ["slam", "pressure", "slam"]
    assert_deviation(fig, "SLAM jump +1 m")


def test_slam_dropout_falls_back_and_returns():
    """SLAM silent for 3 s: timeout, fallback to the next source of the priority list, back to SLAM."""
    faults = [Fault("slam", "dropout", 5.0, 3.0)]
    clean, faulty = clean_flight("slam", 10.0), fly("slam", faults, 10.0)
    fig = report("SLAM dropout 3 s", clean, faulty, 5.0)
    assert fig["sources"] == ["slam", "pressure", "slam"]
    assert fig["fallbacks"] == 1
    assert_deviation(fig, "SLAM dropout 3 s")


GPS_SWITCH = (6.0, "gps")  # hover on the barometer first, so the GPS offset is learnt, then fly on GPS


def test_gps_jump_beyond_the_gate_falls_back():
    """GPS jumps 20 m at 10 s (on GPS since 6 s): gated, faulted, fallback; the vehicle holds."""
    faults = [Fault("gps", "jump", 10.0, magnitude=20.0)]
    clean = clean_flight("pressure", 16.0, GPS_SWITCH)
    faulty = fly("pressure", faults, 16.0, GPS_SWITCH)
    fig = report("GPS jump +20 m", clean, faulty, 10.0)
    assert fig["gated"]["gps"] >= EstimatorConfig().gate_max_consecutive
    assert fig["faults"]["gps"] >= 1 and fig["fallbacks"] >= 1
    # the fallback source is not blamed for the GPS-quality estimate it takes over (found faulted
    # right after the switch: its 6 cm gate against an estimate that wandered with GPS; fixed in c5399e8)
    assert fig["faults"]["slam"] == 0 and fig["sources"] == ["gps", "slam", "gps"]
    assert_deviation(fig, "GPS jump +20 m")  # GPS noise (1 m) moves the clean flight itself by tens of cm


def test_gps_jump_inside_the_gate_is_flown_measured():
    """A 5 m GPS jump is inside the 6-sigma gate (GPS innovation std about 1 m): it is not detected
    and the slow GPS observer walks the vehicle toward 5 m below the setpoint. Measured, and bounded
    by what the observer allows in 6 s; detection would need a cross-check against the barometer."""
    faults = [Fault("gps", "jump", 10.0, magnitude=5.0)]
    clean = clean_flight("pressure", 16.0, GPS_SWITCH)
    faulty = fly("pressure", faults, 16.0, GPS_SWITCH)
    fig = report("GPS jump +5 m (inside the gate)", clean, faulty, 10.0)
    assert fig["faults"]["gps"] == 0 and fig["sources"] == ["gps"]  # the limitation: a jump inside the gate is flown
    assert_deviation(fig, "GPS jump +5 m (inside the gate)")


def test_gps_freeze_is_detected():
    """GPS freezes at 10 s, setpoint +1 m at 11 s: the estimator notices the stuck value (found
    undetected: flown with no rejection, 0.39 m off; stuck-sensor detection added in 79ffce9)."""
    faults = [Fault("gps", "freeze", 10.0)]
    sp = ((11.0, 3.0),)
    clean = clean_flight("pressure", 16.0, GPS_SWITCH, sp)
    faulty = fly("pressure", faults, 16.0, GPS_SWITCH, sp)
    fig = report("GPS freeze + 1 m setpoint step", clean, faulty, 10.0)
    assert fig["fallbacks"] == 1 and fig["sources"] == ["gps", "slam"]
    assert_deviation(fig, "GPS freeze + 1 m setpoint step")


def test_reliability_page_states_the_measured_fault_figures():
    """docs/reliability.md's fault table shows the deviations this file measures (they went stale once)."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "reliability.md").read_text()
    for name, value in MEASURED_DEVIATION_M.items():
        row = next((ln for ln in text.splitlines() if ln.startswith(f"| {name} ")), None)
        assert row is not None, name
        assert f"| {value:.3f} m" in row, (name, row)
    readme = " ".join((Path(__file__).resolve().parents[1] / "README.md").read_text().split())
    cm = [100 * MEASURED_DEVIATION_M[k] for k in ("barometer step +2 m", "SLAM jump +1 m", "SLAM dropout 3 s")]
    assert f"deviations {min(cm):.1f}-{max(cm):.1f} cm (barometer step, SLAM jump and dropout)" in readme
    assert f"{MEASURED_DEVIATION_M['GPS jump +20 m']:.2f} m (GPS 20 m jump)" in readme
    assert f"{MEASURED_DEVIATION_M['GPS freeze + 1 m setpoint step']:.2f} m (GPS freeze, gps -> slam)" in readme


@pytest.mark.xfail(
    strict=True,
    reason="limitation: a slow barometer drift (0.1 m/s) stays inside the 6-sigma gate and the inactive sources' "
    "offset trackers (2 s window) follow it; the vehicle sinks with the drift and nothing is rejected",
)
def test_barometer_drift_is_detected():
    """Barometer drifts 0.1 m/s from 5 s: the estimator should notice before the vehicle is 0.5 m off."""
    faults = [Fault("pressure", "drift", 5.0, magnitude=0.1)]
    clean, faulty = clean_flight("pressure", 12.0), fly("pressure", faults, 12.0)
    fig = report("barometer drift 0.1 m/s", clean, faulty, 5.0)
    assert fig["deviation_m"] <= 0.5


def test_losing_every_source_in_a_climb_does_not_climb_further():
    """Every sensor drops out for 2 s at 5.3 s, in the middle of a 5 m climb: the failsafe must
    not take the vehicle more than 0.5 m beyond the clean flight's peak, and must not blame the
    healthy sensors afterwards. (Found failing: the failsafe ramped from the saturated command and
    coasted to 8.9 m for a 7 m setpoint, then faulted barometer and SLAM; fixed in 254f92d.)"""
    faults = [Fault(s, "dropout", 5.3, 2.0) for s in SOURCES]
    sp = ((5.0, 7.0),)
    clean = clean_flight("pressure", 12.0, None, sp)
    faulty = fly("pressure", faults, 12.0, setpoints=sp)
    fig = report("all sources lost for 2 s in a 5 m climb", clean, faulty, 5.3)
    peak_clean, peak = float(clean.z.max()), float(faulty.z.max())
    print(f"peak altitude: clean {peak_clean:.2f} m, with the loss {peak:.2f} m; events {faulty.estimator.events}")
    assert faulty.estimator.failsafe_entries >= 1  # the loss was noticed
    assert peak <= peak_clean + 0.5
    assert fig["faults"] == dict.fromkeys(SOURCES, 0)  # no healthy sensor blamed afterwards


def fly_starved(every: int, duration_s: float = 10.0) -> tuple[np.ndarray, np.ndarray, AltitudeEstimator]:
    """A controller starved of CPU: ``tick(now)`` runs only every ``every``-th millisecond (the plant
    holds the last command in between, as the simulator does); 1 m step at 4 s."""
    sensors = {"slam": DEFAULT_SENSORS["slam"].with_(dropout_rate_hz=0.0)}
    v = SimulatedVehicle(PlantParams(), DT, sensors=sensors, seed=7, z0_m=2.0, home_altitude_m=HOME_M)
    e = AltitudeEstimator(gains(), EstimatorConfig(sensor_source="pressure"))
    conv = {
        "pressure": PressureConverter(v.reference_pressure_pa),
        "gps": GpsConverter(HOME_M),
        "slam": SlamConverter(0.0),
    }
    e.set_setpoint(2.0)
    u = e.tick(0.0)
    n = round(duration_s / DT)
    z = np.empty(n)
    for k in range(n):
        now = v.t
        if abs(now - 4.0) < DT / 2:
            e.set_setpoint(3.0)
        for s in v.samples():
            e.submit(
                s.source, conv["gps"](0, s.value) if s.source == "gps" else conv[s.source](s.value), s.stamp_s, now
            )
        if k % every == 0:
            u = e.tick(now)
        v.step(u)
        z[k] = v.z
    return np.arange(1, n + 1) * DT, z, e


def test_full_rate_reference_for_the_starved_controller():
    t, z, e = fly_starved(1)
    overshoot = 100.0 * (z[t > 4.0].max() - 3.0)
    print(f"\nfull rate: 1 m step overshoot {overshoot:.1f} %, switches {e.switches}")
    assert overshoot < 10.0 and e.switches == 0


def test_controller_starved_to_half_rate_still_tracks():
    """The timer fires at half the design rate (CPU starvation): the tick must predict over the
    measured time. (Found failing: one design period per tick gave 82 % overshoot and faulted
    barometer and SLAM; fixed in 254f92d.)"""
    t, z, e = fly_starved(2)
    overshoot = 100.0 * (z[t > 4.0].max() - 3.0)
    faults = {n: e.sources[n].faults for n in SOURCES}
    print(f"\nhalf rate: 1 m step overshoot {overshoot:.1f} %, switches {e.switches}, faults {faults}")
    assert overshoot < 20.0
    assert sum(faults.values()) == 0


def fly_with_stalls(source: str, duration_s: float, stall_rate_hz: float, stall_s: float, seed: int = 3) -> dict:
    """Hover at 2 m, ``source`` requested at 5 s; the controller stalls for ``stall_s`` at random
    (``stall_rate_hz``): messages queue up meanwhile and arrive in a burst, the plant holds the last
    command, as with a real-time node on a loaded machine (the soak saw 50-125 ms stalls)."""
    rng = np.random.default_rng(seed)
    sensors = {"slam": DEFAULT_SENSORS["slam"].with_(dropout_rate_hz=0.0)}
    v = SimulatedVehicle(PlantParams(), DT, sensors=sensors, seed=7, z0_m=2.0, home_altitude_m=HOME_M)
    e = AltitudeEstimator(gains(), EstimatorConfig(sensor_source="pressure"))
    conv = converters(v)
    e.set_setpoint(2.0)
    u = e.tick(0.0)
    queued: list[tuple[str, float | str, float]] = []
    stalled_until = -1.0
    n = round(duration_s / DT)
    z, z_hat = np.empty(n), np.empty(n)
    for k in range(n):
        now = v.t
        if abs(now - 5.0) < DT / 2:
            e.request_source(source)
        queued += [(s.source, convert(conv, s), s.stamp_s) for s in v.samples()]
        if rng.random() < stall_rate_hz * DT:
            stalled_until = now + stall_s
        if now >= stalled_until:
            for src, value, stamp in queued:
                e.submit(src, value, stamp, now)
            queued.clear()
            u = e.tick(now)
        v.step(u)
        z[k], z_hat[k] = v.z, e.ctl.z
    t = np.arange(1, n + 1) * DT
    late = t > 5.0
    end = t > duration_s - 2.0
    return {
        "end_mean_err_m": round(float(np.mean(z[end]) - 2.0), 3),
        "max_err_m": round(float(np.max(np.abs(z[late] - 2.0))), 3),
        "max_estimate_err_m": round(float(np.max(np.abs(z[late] - z_hat[late]))), 3),
        "faults": {s: e.sources[s].faults for s in SOURCES},
    }


def test_short_controller_stalls_are_flown_out():
    """50 ms stalls about once a second on the barometer: within 0.3 m, no sensor blamed."""
    fig = fly_with_stalls("pressure", 20.0, stall_rate_hz=1.0, stall_s=0.05)
    print(f"\npressure with 50 ms stalls about once a second: {fig}")
    assert fig["max_err_m"] < 0.3 and fig["max_estimate_err_m"] < 0.3
    assert sum(fig["faults"].values()) == 0


def test_long_controller_stalls_are_flown_out():
    """100 ms stalls about once a second (the soak saw 40-170 ms on the loaded machine). Found
    failing: the queued samples, applied in a burst after the stall, walked the estimate away (the
    vehicle sank to the ground with z_hat 2.5 m higher, barometer and SLAM faulted 4 times each);
    fixed in c5399e8 (a late tick predicts up to each queued sample's stamp before correcting)."""
    fig = fly_with_stalls("pressure", 30.0, stall_rate_hz=1.0, stall_s=0.1)
    print(f"\npressure with 100 ms stalls about once a second: {fig}")
    assert fig["max_err_m"] < 0.3 and fig["max_estimate_err_m"] < 0.3
    assert sum(fig["faults"].values()) == 0


def test_controller_stalls_on_gps():
    """50 ms stalls twice a second on GPS (found 9 m off before c5399e8): GPS noise bounds it."""
    fig = fly_with_stalls("gps", 30.0, stall_rate_hz=2.0, stall_s=0.05)
    print(f"\ngps with 50 ms stalls twice a second: {fig}")
    assert fig["max_err_m"] < 1.0 and fig["max_estimate_err_m"] < 1.0
    assert sum(fig["faults"].values()) == 0
