"""Faults on the shipped default (``estimator: fused``): the node's estimator logic (FusedCore: gate, innovation
monitor, faults, fallback, frame resets) flown by the batch simulation on the nominal plant and the 16 Table 1
corners at once, from the ground (take-off to 2 m, the fault in hover) and from a start in hover.

Each case is flown twice with the same noise streams, clean and with the fault: the deviation is the fault's
own effect, max |z_fault - z_clean| after it. Run with ``-s`` for the figures (docs/reliability.md).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from altitude_lqg.plant.model import PlantParams, load_plant
from altitude_lqg.sim.closed_loop import SimResult, simulate_fused
from altitude_lqg.synthesis.design import FUSED_WEIGHTS, DigitalGains, design

BOX = load_plant()
PLANTS: list[PlantParams] = [BOX.nominal, *BOX.corners()]
HOVER_M = 2.0
# (start in the air?, fault time [s]): from the ground the vehicle takes off at 1 s and arrives at 2 m by about 10 s;
# in the air every corner has learnt its trim by 10 s (a sample dropped while it learns moves the command)
STARTS = {"ground": (False, 15.0), "hover": (True, 10.0)}


@functools.cache
def gains() -> DigitalGains:
    return design(BOX.nominal, FUSED_WEIGHTS)


def setpoint(airborne: bool):
    return (lambda t: HOVER_M) if airborne else (lambda t: HOVER_M if t >= 1.0 else 0.0)


def fly(sources, reference, start: str, offsets: np.ndarray | None, source: str, lasting: bool,
        duration_s: float, drop: bool = False, counts_at_s: tuple[float, ...] = ()) -> SimResult:
    """``offsets`` (n,) added to ``source``'s samples from the fault time: once (an outlier) or from then on;
    ``drop``: that one sample lost instead (the outlier's reference: a rejected sample is a lost one).
    ``counts_at_s``: the estimator's counts also at those times (simulate_fused)."""
    airborne, t_fault = STARTS[start]
    n = len(PLANTS) * (1 if offsets is None else offsets.size // len(PLANTS))
    plants = PLANTS * (n // len(PLANTS))
    fired = {"done": False}

    def hook(s: str, t: float, y: np.ndarray) -> np.ndarray:
        if offsets is None or s != source or t < t_fault or (fired["done"] and not lasting):
            return y
        fired["done"] = True
        return None if drop else y + offsets

    return simulate_fused(plants, gains(), duration_s, setpoint(airborne), sources=sources, reference=reference,
                          seed=7, noise_seeds=[[7, i % len(PLANTS)] for i in range(n)],
                          z0_m=HOVER_M if airborne else 0.0, sample_hook=hook, record_every=2, counts_at_s=counts_at_s)


def fly_together(sources, reference, start: str, variants: list[np.ndarray], source: str, lasting: bool,
                 duration_s: float, counts_at_s: tuple[float, ...] = ()) -> list[SimResult]:
    """The flights of ``variants`` (offsets, each as ``fly`` takes them) as one batch, split back: vehicle i of
    each has the noise streams of vehicle i flown alone and its own estimator (counts identical, the
    trajectories up to BLAS rounding, 1e-13 m), at about a third of the time of flying them one by one."""
    res = fly(sources, reference, start, np.concatenate(variants), source, lasting, duration_s,
              counts_at_s=counts_at_s)
    edges = np.cumsum([0] + [v.size for v in variants])
    n = int(edges[-1])

    def part(a: np.ndarray, i: int) -> np.ndarray:
        return a[edges[i] : edges[i + 1]] if a.ndim >= 1 and a.shape[0] == n else a

    out = []
    for i in range(len(variants)):
        per_vehicle = {f.name: part(getattr(res, f.name), i) for f in dataclasses.fields(res)
                       if f.name not in ("t", "r", "extra") and getattr(res, f.name) is not None}
        extra = {k: part(v, i) for k, v in (res.extra or {}).items()}
        out.append(dataclasses.replace(res, **per_vehicle, extra=extra))
    return out


def until(res: SimResult, t_s: float) -> SimResult:
    """The flight as if it had lasted ``t_s``: its counts then (flown with ``counts_at_s`` holding ``t_s``)."""
    suffix = f"@{t_s:g}"
    extra = {k.removesuffix(suffix): v for k, v in (res.extra or {}).items() if k.endswith(suffix)}
    return dataclasses.replace(res, extra=extra)


def after(res: SimResult, t0: float, t1: float = np.inf) -> np.ndarray:
    return (res.t >= t0) & (res.t < t1)


OUTLIER_SETS = {
    "barometer alone": (("pressure",), "pressure", "pressure"),
    "SLAM alone": (("slam",), "slam", "slam"),
    "barometer ref + GPS": (("pressure", "gps"), "pressure", "pressure"),
    "every source, barometer outlier": (("pressure", "gps", "slam"), "pressure", "pressure"),
    "every source, SLAM outlier": (("pressure", "gps", "slam"), "pressure", "slam"),
    "GPS ref + barometer, GPS outlier": (("gps", "pressure"), "gps", "gps"),
}
# beyond the gate (6 sigma of the innovation: about 0.3 m on the barometer, 6 m on GPS); inside it a sample is
# fused with its Kalman weight, an outlier or not
OUTLIER_SIZES_M = {"pressure": (0.5, 1.0, -1.0, 20.0), "slam": (0.3, 1.0, -1.0, 20.0), "gps": (10.0, -10.0, 20.0, 50.0)}


@pytest.mark.parametrize("start", list(STARTS))
@pytest.mark.parametrize("case", list(OUTLIER_SETS))
def test_a_single_outlier_of_any_size_is_rejected(case: str, start: str) -> None:
    """One sample off by 1, -1 or 20 m (SLAM also 0.3 m, the barometer 0.5 m, GPS 10-50 m) on the source, alone
    or fused: gated, never a fault, a model or a frame reset; the altitude within 2 cm and the command within
    0.02 over the 0.5 s after the outlier (issue 25) of the same flight with that sample lost, on every corner.
    (Against the clean flight the lost sample's own effect adds to the command: printed.)"""
    sources, reference, source = OUTLIER_SETS[case]
    t_fault = STARTS[start][1]
    offsets = np.repeat(np.array(OUTLIER_SIZES_M[source]), len(PLANTS))
    unfaulted, hit = fly_together(sources, reference, start, [np.zeros_like(offsets), offsets], source, False,
                                  t_fault + 3.0)
    clean = fly(sources, reference, start, offsets, source, False, t_fault + 3.0, drop=True)  # every vehicle's lost
    sel = after(hit, t_fault)
    dz = np.abs(hit.z[:, sel] - clean.z[:, sel]).max(axis=1)
    near = after(hit, t_fault, t_fault + 0.5)
    du = np.abs(hit.u[:, near] - clean.u[:, near]).max(axis=1)
    du_clean = np.abs(hit.u[:, near] - unfaulted.u[:, near]).max()
    ex = hit.extra
    resets = ex["count_model_resets"] + ex["count_frame_resets"] - clean.extra["count_model_resets"] \
        - clean.extra["count_frame_resets"]
    gated = ex["count_gated"] - clean.extra["count_gated"]
    print(f"\n{case}, {start}: dz max {dz.max() * 100:.2f} cm, du max {du.max():.4f} (against the clean flight "
          f"{du_clean:.4f}), gated {int(gated.min())}..{int(gated.max())}")
    assert (ex["count_faults"] == clean.extra["count_faults"]).all()
    assert (resets == 0).all()
    assert (gated >= 1).all()
    assert dz.max() <= 0.02 and du.max() <= 0.02


STEP_SETS = {
    # (sources, reference, faulted source, step [m], bound on the deviation [m]): a healthy source contradicts
    # it; measured (ground / hover, docs/reliability.md) 9.0 / 7.2 cm with GPS beside, 0.5 / 1.2 cm with SLAM
    # beside, 2.4 / 2.8 cm SLAM's jump, 1.7 / 1.1 cm GPS's (the target: 0.3 m)
    "barometer +2 m, GPS beside": (("pressure", "gps"), "pressure", "pressure", 2.0, 0.10),
    "barometer -2 m, GPS beside": (("pressure", "gps"), "pressure", "pressure", -2.0, 0.10),
    "barometer +0.5 m, GPS beside": (("pressure", "gps"), "pressure", "pressure", 0.5, 0.10),
    "barometer +2 m, SLAM beside": (("pressure", "slam"), "pressure", "pressure", 2.0, 0.015),
    "SLAM +1 m, barometer beside": (("slam", "pressure"), "slam", "slam", 1.0, 0.04),
    "GPS +20 m, barometer beside": (("gps", "pressure"), "gps", "gps", 20.0, 0.02),
}


@pytest.mark.parametrize("start", list(STARTS))
@pytest.mark.parametrize("case", list(STEP_SETS))
def test_a_lasting_step_on_the_reference_is_a_fault_within_2_s_and_falls_back(case: str, start: str) -> None:
    """A lasting step on the height reference that another healthy source contradicts: a fault of that source
    within 2 s (from the window of innovations against the other sources' estimates), the reference falls
    back, and the vehicle stays within 0.3 m of the clean flight, on every corner."""
    sources, reference, source, step, bound = STEP_SETS[case]
    t_fault = STARTS[start][1]
    offsets = np.full(len(PLANTS), step)
    clean, hit = fly_together(sources, reference, start, [np.zeros_like(offsets), offsets], source, True,
                              t_fault + 6.0, counts_at_s=(t_fault + 2.0,))
    by_2s = until(hit, t_fault + 2.0)  # the same flight 2 s after the fault
    sel = after(hit, t_fault)
    dz = np.abs(hit.z[:, sel] - clean.z[:, sel]).max(axis=1)
    print(f"\n{case}, {start}: dz max {dz.max() * 100:.1f} cm (corner {int(dz.argmax())}), faults "
          f"{hit.extra['count_faults'].min():.0f}..{hit.extra['count_faults'].max():.0f}, fallbacks "
          f"{hit.extra['count_fallbacks'].min():.0f}..{hit.extra['count_fallbacks'].max():.0f}")
    assert (by_2s.extra["count_faults"] >= 1).all()
    assert (hit.extra["count_fallbacks"] >= 1).all()
    assert (hit.extra["count_model_resets"] <= 3).all()  # capped
    assert dz.max() <= bound


@pytest.mark.parametrize("start", list(STARTS))
# measured (ground / hover): barometer 12.6 / 12.0 cm (lowest 1.862 m), SLAM 1.8 / 2.2 cm
@pytest.mark.parametrize(("source", "step", "bound"), [("pressure", 2.0, 0.14), ("pressure", -2.0, 0.14),
                                                       ("slam", 1.0, 0.025)])
def test_a_lasting_step_with_nothing_to_contradict_it_is_reset_to_not_flown(source: str, step: float, bound: float,
                                                                           start: str) -> None:
    """The only source steps and stays (EKF2: rejected, then reset to the sensor after a sustained failure):
    its frame is reset once (``frame_resets``), the vehicle is not flown by the step: it never descends into
    the ground, it stays within 0.3 m of the clean flight, on every corner."""
    t_fault = STARTS[start][1]
    offsets = np.full(len(PLANTS), step)
    clean, hit = fly_together((source,), source, start, [np.zeros_like(offsets), offsets], source, True, t_fault + 6.0)
    sel = after(hit, t_fault)
    dz = np.abs(hit.z[:, sel] - clean.z[:, sel]).max(axis=1)
    print(f"\n{source} {step:+g} m alone, {start}: dz max {dz.max() * 100:.1f} cm, lowest "
          f"{hit.z[:, sel].min():.3f} m, frame resets {hit.extra['count_frame_resets'].min():.0f}.."
          f"{hit.extra['count_frame_resets'].max():.0f}")
    assert (hit.extra["count_frame_resets"] == 1).all()
    assert hit.z[:, sel].min() > HOVER_M - 0.3
    assert dz.max() <= bound


def test_a_sample_older_than_the_latency_buffer_is_refused_and_counted() -> None:
    """The buffer holds ``max_measurement_age_s`` (here 2 s, at most fusion.MAX_BUFFER_S): a 1.9 s old sample is
    fused at its stamp; one older than the buffer (the validator's age limit set beyond it: 20 s) is refused
    as ``stale``, never fused as a newer one."""
    from altitude_lqg.estimation.fusion_filter import MAX_BUFFER_S
    from altitude_lqg.estimators.fused import FusedEstimator
    from altitude_lqg.estimators.ltr import EstimatorConfig

    est = FusedEstimator(gains(), EstimatorConfig(max_measurement_age_s=2.0))
    assert est.model.max_age_ticks == 2000
    t = 30.0
    assert est.submit("pressure", 0.0, t - 2.1, t) == "stale"
    assert est.submit("pressure", 0.0, t - 1.9, t) is None
    long = FusedEstimator(gains(), EstimatorConfig(max_measurement_age_s=20.0))
    assert long.model.max_age_ticks == round(MAX_BUFFER_S * 1000)
    assert long.submit("pressure", 0.0, t - 10.5, t) == "stale"  # within the age limit, beyond the buffer
    assert long.submit("pressure", 0.0, t - 9.9, t) is None
    assert long.status(t)["pressure.rejected.stale"] == 1


def test_a_command_held_at_the_floor_in_the_air_does_not_land() -> None:
    """Landing from 2 m while something holds the vehicle up (the samples keep reading 2 m: the command sinks
    to the floor and stays there): the staged detector needs low height, no vertical speed and no vertical
    movement as well as the floor, so it never declares touchdown; the same landing on the ground lands."""
    from altitude_lqg.estimators.fused import FusedEstimator, FusedSettings
    from altitude_lqg.estimators.ltr import EstimatorConfig

    est = FusedEstimator(gains(), EstimatorConfig(sensor_source="slam", source_priority=("slam",)),
                         FusedSettings(initial_altitude_m=2.0))
    rng = np.random.default_rng(1)
    floor = est.flight.flight_bounds()[0]
    at_floor = 0
    for k in range(12_000):
        t = k * 1e-3
        if k % 33 == 0:
            est.submit("slam", 2.0 + rng.normal(0.0, 0.01), t, t)
        est.set_setpoint(2.0 if t < 1.0 else 0.0)
        u = est.tick(t)
        at_floor += u <= floor + 1e-9
    print(f"\nheld at 2 m while landing: {at_floor / 1000:.1f} s at the floor, phase {est.phase}")
    assert at_floor > 5_000 and est.phase == "landing"
