"""Sensor faults against the controller's estimator, offline (no ROS), deterministic.

The loop is the lockstep loop of the nodes without the transport: the simulator's
:class:`SimulatedVehicle` (nonlinear plant, three sensors with noise, latency, drift) with a
:class:`~altitude_lqg.testing.faults.FaultInjector` on its sensor hooks, the controller node's converters
and :class:`~altitude_lqg.estimators.ltr.AltitudeEstimator` (validation, innovation gating, fallback).

Every scenario is flown twice with the same noise seeds, without and with the fault, so the
"altitude deviation" printed is the fault's own effect: max |z_fault - z_clean| after the fault.
Run with ``-s`` to see the figures (also in docs/reliability.md).
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass

import numpy as np
import pytest

from altitude_lqg.core.errors import UserError
from altitude_lqg.estimators.fused import FusedEstimator, FusedSettings
from altitude_lqg.estimators.interface import Estimator
from altitude_lqg.estimators.ltr import (
    AltitudeEstimator,
    EstimatorConfig,
    GpsConverter,
    PressureConverter,
    SlamConverter,
)
from altitude_lqg.plant.model import PlantParams
from altitude_lqg.plant.sensors import DEFAULT_SENSORS, ONBOARD_SOURCES, SOURCES
from altitude_lqg.sim.closed_loop import SimResult, simulate_fused
from altitude_lqg.sim.vehicle import SimulatedVehicle
from altitude_lqg.synthesis.design import FUSED_WEIGHTS, DigitalGains, design
from altitude_lqg.testing.faults import Fault, FaultInjector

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


@functools.cache
def fused_gains() -> DigitalGains:
    """The node's design for its default estimator (``estimator: fused``)."""
    return design(PlantParams(), FUSED_WEIGHTS)


def make_estimator(kind: str, source: str) -> Estimator:
    """``ltr``: the paper's loop; ``fused``: the node's default, started in hover at 2 m (``initial_altitude_m``)."""
    if kind == "ltr":
        return AltitudeEstimator(gains(), EstimatorConfig(sensor_source=source))
    return copy.deepcopy(_fused_template(source))


@functools.cache
def _fused_template(source: str) -> FusedEstimator:
    """Built once per source (building one costs 0.1-0.25 s), deep-copied per flight."""
    return FusedEstimator(fused_gains(), EstimatorConfig(sensor_source=source), FusedSettings(initial_altitude_m=2.0))


def vehicle(present: tuple[str, ...] | None) -> SimulatedVehicle:
    """Nominal plant hovering at 2 m; ``present``: the sources that deliver (None: every one)."""
    sensors = {"slam": DEFAULT_SENSORS["slam"].with_(dropout_rate_hz=0.0)}  # only injected dropouts
    v = SimulatedVehicle(PlantParams(), DT, sensors=sensors, seed=7, z0_m=2.0, home_altitude_m=HOME_M)
    for name in ONBOARD_SOURCES:
        v.sensors[name].enabled = present is None or name in present
    return v


def estimate_m(e: Estimator) -> float:
    return float(e.state()[0])


@dataclass
class Flight:
    t: np.ndarray
    z: np.ndarray
    u: np.ndarray
    active: list[str | None]
    estimator: Estimator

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


def submit_sample(e: Estimator, conv: dict[str, object], source: str, value: float, velocity: float | None,
                  stamp_s: float, now_s: float) -> None:
    """As the node's handlers do: the converted altitude, and GPS's Doppler velocity where the estimator fuses it."""
    e.submit(source, conv["gps"](0, value) if source == "gps" else conv[source](value), stamp_s, now_s)
    if velocity is not None and e.fuses_velocity(source):
        e.submit_velocity(source, velocity, stamp_s, now_s)


def fly(
    source: str,
    faults: list[Fault],
    duration_s: float,
    switch: tuple[float, str] | None = None,
    setpoints: tuple[tuple[float, float], ...] = (),
    seed: int = 7,
    kind: str = "ltr",
    present: tuple[str, ...] | None = None,
) -> Flight:
    """Hover at 2 m on ``source`` (the estimate starts right: converters referenced to the truth)."""
    sensors = {"slam": DEFAULT_SENSORS["slam"].with_(dropout_rate_hz=0.0)}  # only injected dropouts
    v = SimulatedVehicle(PlantParams(), DT, sensors=sensors, seed=seed, z0_m=2.0, home_altitude_m=HOME_M)
    for name in ONBOARD_SOURCES:
        v.sensors[name].enabled = present is None or name in present
    e = make_estimator(kind, source)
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
            submit_sample(e, conv, s.source, s.value, s.velocity_mps, s.stamp_s, now)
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
    """docs/reliability.md's LTR fault table shows the deviations this file measures (they went stale once)."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "reliability.md").read_text()
    text = text[text.index("## Sensor faults on the paper's LTR loop"):]  # the default's table precedes it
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


def fly_starved(every: int, duration_s: float = 10.0, kind: str = "ltr",
                present: tuple[str, ...] | None = None) -> tuple[np.ndarray, np.ndarray, Estimator]:
    """A controller starved of CPU: ``tick(now)`` runs only every ``every``-th millisecond (the plant
    holds the last command in between, as the simulator does); 1 m step at 4 s."""
    v = vehicle(present)
    e = make_estimator(kind, "pressure")
    conv = converters(v)
    e.set_setpoint(2.0)
    u = e.tick(0.0)
    n = round(duration_s / DT)
    z = np.empty(n)
    for k in range(n):
        now = v.t
        if abs(now - 4.0) < DT / 2:
            e.set_setpoint(3.0)
        for s in v.samples():
            submit_sample(e, conv, s.source, s.value, s.velocity_mps, s.stamp_s, now)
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
    faults = {n: int(e.status(10.0)[f"{n}.faults"]) for n in ONBOARD_SOURCES}
    print(f"\nhalf rate: 1 m step overshoot {overshoot:.1f} %, switches {e.switches}, faults {faults}")
    assert overshoot < 20.0
    assert sum(faults.values()) == 0


def fly_with_stalls(source: str, duration_s: float, stall_rate_hz: float, stall_s: float, seed: int = 3,
                    kind: str = "ltr", present: tuple[str, ...] | None = None,
                    reference: np.ndarray | None = None, request_s: float = 5.0) -> dict:
    """Hover at 2 m, ``source`` requested at ``request_s``; the controller stalls for ``stall_s`` at random
    (``stall_rate_hz``): messages queue up meanwhile and arrive in a burst, the plant holds the last
    command, as with a real-time node on a loaded machine (the soak saw 50-125 ms stalls). ``reference``: the
    altitude of the same flight without stalls (``z`` of the result), for ``max_dev_m``."""
    rng = np.random.default_rng(seed)
    v = vehicle(present)
    e = make_estimator(kind, "pressure")
    conv = converters(v)
    e.set_setpoint(2.0)
    u = e.tick(0.0)
    queued: list[tuple[str, float, float | None, float]] = []
    stalled_until = -1.0
    n = round(duration_s / DT)
    z, z_hat = np.empty(n), np.empty(n)
    for k in range(n):
        now = v.t
        if abs(now - request_s) < DT / 2:
            e.request_source(source)
        queued += [(s.source, s.value, s.velocity_mps, s.stamp_s) for s in v.samples()]
        if rng.random() < stall_rate_hz * DT:
            stalled_until = now + stall_s
        if now >= stalled_until:
            for src, value, velocity, stamp in queued:
                submit_sample(e, conv, src, value, velocity, stamp, now)
            queued.clear()
            u = e.tick(now)
        v.step(u)
        z[k], z_hat[k] = v.z, estimate_m(e)
    t = np.arange(1, n + 1) * DT
    late = t > request_s
    end = t > duration_s - 2.0
    st = e.status(float(t[-1]))
    return {
        "end_mean_err_m": round(float(np.mean(z[end]) - 2.0), 3),
        "max_err_m": round(float(np.max(np.abs(z[late] - 2.0))), 3),
        "max_estimate_err_m": round(float(np.max(np.abs(z[late] - z_hat[late]))), 3),
        "faults": {s: int(st[f"{s}.faults"]) for s in ONBOARD_SOURCES},
        "max_dev_m": None if reference is None else round(float(np.max(np.abs(z[late] - reference[late]))), 3),
        "z": z,
    }


def test_short_controller_stalls_are_flown_out():
    """50 ms stalls about once a second on the barometer: within 0.3 m, no sensor blamed."""
    fig = fly_with_stalls("pressure", 20.0, stall_rate_hz=1.0, stall_s=0.05)
    fig.pop("z")
    print(f"\npressure with 50 ms stalls about once a second: {fig}")
    assert fig["max_err_m"] < 0.3 and fig["max_estimate_err_m"] < 0.3
    assert sum(fig["faults"].values()) == 0


def test_long_controller_stalls_are_flown_out():
    """100 ms stalls about once a second (the soak saw 40-170 ms on the loaded machine). Found
    failing: the queued samples, applied in a burst after the stall, walked the estimate away (the
    vehicle sank to the ground with z_hat 2.5 m higher, barometer and SLAM faulted 4 times each);
    fixed in c5399e8 (a late tick predicts up to each queued sample's stamp before correcting)."""
    fig = fly_with_stalls("pressure", 30.0, stall_rate_hz=1.0, stall_s=0.1)
    fig.pop("z")
    print(f"\npressure with 100 ms stalls about once a second: {fig}")
    assert fig["max_err_m"] < 0.3 and fig["max_estimate_err_m"] < 0.3
    assert sum(fig["faults"].values()) == 0


def test_controller_stalls_on_gps():
    """50 ms stalls twice a second on GPS (found 9 m off before c5399e8): GPS noise bounds it."""
    fig = fly_with_stalls("gps", 30.0, stall_rate_hz=2.0, stall_s=0.05)
    fig.pop("z")
    print(f"\ngps with 50 ms stalls twice a second: {fig}")
    assert fig["max_err_m"] < 1.0 and fig["max_estimate_err_m"] < 1.0
    assert sum(fig["faults"].values()) == 0


# --- the shipped default (estimator: fused) ---------------------------------------------------------------
# The same cases on the node's default estimator, every source present and the barometer the height reference
# (the node's defaults) unless the case says otherwise, in hover at 2 m from the start (initial_altitude_m = 2;
# test_fused_faults.py flies faults after a take-off too). Sensor faults on FusedCore in the batch simulation
# (simulate_fused, the node's logic; one vehicle per case, the same noise streams, so vehicle 0 is the clean
# flight and the deviation is the fault's own effect); what needs the node's arrival checks (a frozen value) or
# its clock (a starved or stalled timer): FusedEstimator driven as the node drives it (fly() above).

ALONE = ("pressure",)  # "the barometer alone": the only source that delivers
FAULT_S = 5.0
BATCH_S = 10.0  # flight length of the sensor-fault batches
BATCH_FAULTS = {
    "barometer step +2 m": Fault("pressure", "step", FAULT_S, magnitude=2.0),
    "barometer drift 0.1 m/s for 5 s": Fault("pressure", "drift", FAULT_S, 5.0, magnitude=0.1),
    "SLAM jump +1 m": Fault("slam", "jump", FAULT_S, magnitude=1.0),
    "GPS jump +20 m": Fault("gps", "jump", FAULT_S, magnitude=20.0),
    "GPS jump +5 m": Fault("gps", "jump", FAULT_S, magnitude=5.0),
}
# measured on the default (deterministic), metres: every source / the barometer alone
FUSED_DEVIATION_M = {
    "barometer step +2 m": (0.0104, 0.0032),
    "barometer drift 0.1 m/s for 5 s": (0.0549, 0.5132),
    "SLAM jump +1 m": (0.0380, None),
    "GPS jump +20 m": (0.0005, None),
    "GPS jump +5 m": (0.0, None),
    "SLAM dropout 3 s": (0.0417, None),
    "GPS freeze + 1 m setpoint step": (0.0034, None),
}


def fly_batch(faults: list[Fault | None], duration_s: float, sources: tuple[str, ...] = ONBOARD_SOURCES,
              dropouts: tuple[Fault, ...] = ()) -> SimResult:
    """One vehicle per entry of ``faults`` (None: clean), nominal plant in hover at 2 m, the same noise streams;
    ``dropouts`` silence a source for every vehicle (the batch shares its sources' arrival times)."""
    n = len(faults)

    def hook(source: str, t: float, y: np.ndarray) -> np.ndarray | None:
        if any(d.source == source and d.active(t) for d in dropouts):
            return None
        off = np.array([0.0 if f is None or f.source != source else f.offset_m(t) for f in faults])
        return y + off if off.any() else y

    return simulate_fused([PlantParams()] * n, fused_gains(), duration_s, lambda t: 2.0, sources=sources,
                          reference="pressure", seed=7, noise_seeds=[[7, 0]] * n, z0_m=2.0, sample_hook=hook,
                          record_every=2)


def batch_figures(res: SimResult, clean: SimResult | None = None, i_clean: int = 0) -> list[dict[str, float]]:
    """Per vehicle: max |z - z_clean| after the fault, and the estimator's counts (less the clean flight's)."""
    ref = clean if clean is not None else res
    m = res.t >= FAULT_S
    ex, ex0 = res.extra, ref.extra
    return [
        {"deviation_m": round(float(np.max(np.abs(res.z[i, m] - ref.z[i_clean, m]))), 4),
         **{k: int(ex[f"count_{k}"][i] - ex0[f"count_{k}"][i_clean])
            for k in ("gated", "faults", "fallbacks", "frame_resets", "failsafe_entries")}}
        for i in range(res.z.shape[0])
    ]


@functools.cache
def fused_sensor_faults(alone: bool) -> dict[str, dict[str, float]]:
    names = [k for k in BATCH_FAULTS if not alone or BATCH_FAULTS[k].source == "pressure"]
    res = fly_batch([None, *(BATCH_FAULTS[k] for k in names)], BATCH_S, ALONE if alone else ONBOARD_SOURCES)
    figs = batch_figures(res)
    out = dict(zip(names, figs[1:], strict=True))
    if not alone:
        dropped = fly_batch([None], BATCH_S, dropouts=(Fault("slam", "dropout", FAULT_S, 3.0),))
        out["SLAM dropout 3 s"] = batch_figures(dropped, res)[0]
    for name, fig in out.items():
        print(f"\nfused, {'the barometer alone' if alone else 'every source'}, {name}: {fig}")
    return out


def assert_fused(fig: dict, name: str, alone: bool) -> None:
    want = FUSED_DEVIATION_M[name][alone]
    assert fig["deviation_m"] <= want * 1.15 + 0.002, (name, fig)  # measured `want` (+15 %, +2 mm)


@pytest.mark.parametrize("alone", [False, True], ids=["every source", "barometer alone"])
def test_fused_barometer_step_and_drift(alone: bool) -> None:
    """A lasting +2 m barometer step and a 0.1 m/s drift (the LTR's undetected limitation, row 8). With the other
    sources beside: a barometer fault, the reference falls back and returns; alone: the step is rejected, then
    the frame is reset once (nothing contradicts it); the drift alone cannot be told from a climb: flown."""
    figs = fused_sensor_faults(alone)
    step, drift = figs["barometer step +2 m"], figs["barometer drift 0.1 m/s for 5 s"]
    if alone:
        assert step["faults"] == 0 and step["frame_resets"] == 1
        assert drift["faults"] == 0 and drift["frame_resets"] == 0
    else:
        assert step["faults"] == 1 and step["fallbacks"] == 1
        assert drift["faults"] == 1 and drift["fallbacks"] == 1
    for name in ("barometer step +2 m", "barometer drift 0.1 m/s for 5 s"):
        assert figs[name]["failsafe_entries"] == 0
        assert_fused(figs[name], name, alone)


def test_fused_slam_and_gps_faults() -> None:
    """SLAM +1 m and GPS +20 m jumps: faulted and re-anchored, the barometer stays the reference (no fallback);
    GPS +5 m (inside the LTR's gate: its limitation, row 8) is gated sample by sample, never flown; SLAM silent
    for 3 s: its timeout, nothing else."""
    figs = fused_sensor_faults(False)
    for name in ("SLAM jump +1 m", "GPS jump +20 m"):
        assert figs[name]["faults"] == 1 and figs[name]["fallbacks"] == 0, (name, figs[name])
    assert figs["GPS jump +5 m"]["gated"] >= 1 and figs["GPS jump +5 m"]["fallbacks"] == 0
    assert figs["SLAM dropout 3 s"]["faults"] == 0 and figs["SLAM dropout 3 s"]["fallbacks"] == 0
    for name in ("SLAM jump +1 m", "GPS jump +20 m", "GPS jump +5 m", "SLAM dropout 3 s"):
        assert figs[name]["failsafe_entries"] == 0
        assert_fused(figs[name], name, False)


def test_fused_gps_freeze() -> None:
    """GPS freezes at 5 s, setpoint +1 m at 6 s (the node's arrival checks see the stuck value)."""
    sp = ((6.0, 3.0),)
    faults = [Fault("gps", "freeze", FAULT_S)]
    clean = fly("pressure", [], 9.0, setpoints=sp, kind="fused")
    faulty = fly("pressure", faults, 9.0, setpoints=sp, kind="fused")
    fig = report("fused, GPS freeze + 1 m setpoint step", clean, faulty, FAULT_S)
    frozen = int(faulty.status()["gps.rejected.frozen"])
    print(f"GPS samples rejected as frozen: {frozen}")
    assert frozen >= 1 and fig["sources"] == ["pressure"]
    assert_fused(fig, "GPS freeze + 1 m setpoint step", False)


# measured: highest while lost less the altitude when lost [m]; the climb goes on on the dead-reckoned estimate
# until the last source times out (every source: GPS's timeout, then the failsafe holds 3.11 m and peaks 0.42 m
# above it; the barometer alone: its 0.2 s), while the clean flight climbs on to 4.37 m
FUSED_CLIMB_OVER_M = {False: 1.462, True: 0.473}


@pytest.mark.parametrize("alone", [False, True], ids=["every source", "barometer alone"])
def test_fused_losing_every_source_in_a_climb_does_not_climb_further(alone: bool) -> None:
    """Every source silent for 2 s at 5.3 s in a 5 m climb (2 -> 7 m from 5 s): the failsafe brakes and holds the
    dead-reckoned altitude, then sinks slowly: never more than a few cm above where the sources were lost (the
    LTR coasted 1.9 m beyond its setpoint before 254f92d); no healthy sensor blamed afterwards."""
    present = ALONE if alone else None
    sp = ((5.0, 7.0),)
    faults = [Fault(s, "dropout", 5.3, 2.0) for s in ONBOARD_SOURCES]
    clean = fly("pressure", [], 8.5, setpoints=sp, kind="fused", present=present)
    faulty = fly("pressure", faults, 8.5, setpoints=sp, kind="fused", present=present)
    fig = report(f"fused, {'barometer alone' if alone else 'every source'}: all lost in a climb", clean, faulty, 5.3)
    lost = (faulty.t >= 5.3) & (faulty.t < 7.3)
    z_lost, peak = float(faulty.z[lost][0]), float(faulty.z[lost].max())
    print(f"altitude when lost {z_lost:.3f} m, highest while lost {peak:.3f} m, clean flight then "
          f"{float(clean.z[lost].max()):.3f} m; at the end {float(faulty.z[-1]):.3f} m "
          f"(clean {float(clean.z[-1]):.3f} m)")
    assert faulty.estimator.failsafe_entries == 1
    assert peak <= z_lost + FUSED_CLIMB_OVER_M[alone] * 1.05 + 0.005  # measured, see FUSED_CLIMB_OVER_M
    assert peak < float(clean.z[lost].max()) - 0.5  # braked: the clean flight climbs on
    assert sum(fig["faults"].values()) == 0


@pytest.mark.parametrize("alone", [False, True], ids=["every source", "barometer alone"])
def test_fused_controller_starved_to_half_rate(alone: bool) -> None:
    """The timer at half the design rate: the tick predicts over the measured time. The default's 1 m step
    overshoots more than at full rate (measured below), no sensor is blamed."""
    present = ALONE if alone else None
    over = {}
    for every in (1, 2):
        t, z, e = fly_starved(every, 8.0, kind="fused", present=present)
        over[every] = 100.0 * (z[t > 4.0].max() - 3.0)
        faults = sum(int(e.status(8.0)[f"{n}.faults"]) for n in ONBOARD_SOURCES)
        assert faults == 0
    print(f"\nfused, {'barometer alone' if alone else 'every source'}: 1 m step overshoot full rate "
          f"{over[1]:.1f} %, half rate {over[2]:.1f} %")
    full, half = FUSED_STARVED_OVERSHOOT_PCT[alone]
    assert over[1] <= full + 1.0 and over[2] <= half + 1.5


FUSED_STARVED_OVERSHOOT_PCT = {False: (5.2, 15.4), True: (8.1, 21.5)}  # measured: full rate, half rate [%]
STALL_S, STALL_REQUEST_S = 6.0, 2.0  # the stall cases on the default: stalls from 0 s, the source requested at 2 s
FUSED_STALL_DEV_M = {  # measured max |z - z_without_stalls| [m]
    ("pressure", 0.05, False): 0.002, ("pressure", 0.05, True): 0.015,
    ("pressure", 0.1, False): 0.003, ("pressure", 0.1, True): 0.036,
    ("gps", 0.05, False): 0.002,
}


@functools.cache
def fused_no_stall(source: str, alone: bool) -> np.ndarray:
    return fly_with_stalls(source, STALL_S, 0.0, 0.0, kind="fused", present=ALONE if alone else None,
                           request_s=STALL_REQUEST_S)["z"]


@pytest.mark.parametrize(("source", "stall_s", "rate_hz", "alone"), [
    ("pressure", 0.05, 1.0, False), ("pressure", 0.05, 1.0, True),
    ("pressure", 0.1, 1.0, False), ("pressure", 0.1, 1.0, True),
    ("gps", 0.05, 2.0, False),
], ids=["50ms", "50ms-barometer-alone", "100ms", "100ms-barometer-alone", "50ms-twice-on-gps"])
def test_fused_controller_stalls(source: str, stall_s: float, rate_hz: float, alone: bool) -> None:
    """Stalls (the queued samples arrive in a burst after each): against the same flight without stalls."""
    fig = fly_with_stalls(source, STALL_S, rate_hz, stall_s, kind="fused", present=ALONE if alone else None,
                          reference=fused_no_stall(source, alone), request_s=STALL_REQUEST_S)
    fig.pop("z")
    print(f"\nfused, {source} requested, {1e3 * stall_s:.0f} ms stalls {rate_hz:g}/s"
          f"{', the barometer alone' if alone else ''}: {fig}")
    assert sum(fig["faults"].values()) == 0
    want = FUSED_STALL_DEV_M[(source, stall_s, alone)]
    assert fig["max_dev_m"] <= want * 1.15 + 0.003, fig  # measured `want` (+15 %, +3 mm)


def test_reliability_page_states_the_defaults_fault_figures() -> None:
    """docs/reliability.md's table of the default and the README state the deviations measured above."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    text = (root / "docs" / "reliability.md").read_text()
    text = text[text.index("## Sensor faults: the fault table on the shipped default"):
                text.index("## Sensor faults on the paper's LTR loop")]
    for name, (every, alone) in FUSED_DEVIATION_M.items():
        row = next((ln for ln in text.splitlines() if ln.startswith(f"| {name} ")), None)
        assert row is not None, name
        cells = [c.strip() for c in row.split("|")]
        assert cells[3] == f"{100 * every:.2f} cm", (name, row)
        assert cells[5] == ("-" if alone is None else f"{100 * alone:.2f} cm"), (name, row)
    readme = " ".join((root / "README.md").read_text().split())
    step, drift = FUSED_DEVIATION_M["barometer step +2 m"], FUSED_DEVIATION_M["barometer drift 0.1 m/s for 5 s"]
    assert f"a +2 m barometer step {100 * step[0]:.1f} cm" in readme
    assert f"with the barometer alone {100 * step[1]:.1f} cm" in readme
    assert f"a 0.1 m/s barometer drift {100 * drift[0]:.1f} cm" in readme
    assert f"alone it is flown: {drift[1]:.2f} m" in readme
    half = FUSED_STARVED_OVERSHOOT_PCT
    assert f"overshoots a 1 m step by {half[False][1]:.1f} % ({half[False][0]:.1f} % at full rate" in readme
