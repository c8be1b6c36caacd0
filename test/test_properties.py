"""Property-based tests (hypothesis) of the control core and the estimator layer.

Contract shown here:
    * ``DigitalController`` (controller.py) is the bare LQG/LTR core: whatever it is fed, the thrust
      command it returns is finite and inside [u_min, u_max]; but a NaN/Inf measurement passed to
      ``correct`` poisons its estimate for good (``correct`` has no guard, by design: it runs at 1 kHz).
    * Filtering non-finite, stale, duplicated, out-of-order or implausible measurements is the job
      of the estimator layer (estimator.py); its properties are tested there: thrust finite and in
      [0, 1], estimate finite, every rejection counted.
    * The shipped default (``estimator: fused``, fused_estimator.FusedEstimator) keeps the same contract
      for any messages, stamps, clock steps and setpoints, and any of a set of thrust limits (hover inside,
      at or outside them), started on the ground or in the air: thrust finite and in [u_min, u_max].

Example counts: ``ALTITUDE_LQG_EXAMPLES`` (default 50, derandomized so CI is deterministic) times
each property's ``profile(scale)``; ``scripts/fuzz.py`` runs the same properties with a base of
10,000 examples and random seeds. The README states both sets of counts (a test checks them).
"""

from __future__ import annotations

import collections
import functools
import math
import os
from collections.abc import Callable

import numpy as np
import pytest
import scipy.linalg
from hypothesis import HealthCheck, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis import strategies as st

from altitude_lqg.core.errors import UserError
from altitude_lqg.estimation.digital_controller import DigitalController
from altitude_lqg.estimators import ltr as est
from altitude_lqg.estimators.fused import FusedEstimator, FusedSettings
from altitude_lqg.estimators.interface import Estimator
from altitude_lqg.plant.model import PARAMETER_NAMES, NonlinearPlant, PlantParams, load_plant
from altitude_lqg.plant.sensors import DEFAULT_SENSORS, SOURCES, altitude_to_pressure_pa
from altitude_lqg.sim.closed_loop import simulate, step_reference
from altitude_lqg.synthesis.design import FUSED_WEIGHTS, DigitalGains, design, design_continuous, observer_gain

EXAMPLES = int(os.environ.get("ALTITUDE_LQG_EXAMPLES", "50"))
DERANDOMIZE = os.environ.get("ALTITUDE_LQG_FUZZ_RANDOM", "0") != "1"

CI_EXAMPLES, FUZZ_EXAMPLES = 50, 10_000  # the base counts the README states
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# What the properties saw, for scripts/fuzz.py to print (examples, rejections, saturations, ...).
COUNTS: collections.Counter[str] = collections.Counter()
PROFILE_SCALES: list[float] = []  # one per property, in definition order


def examples(base: int, scale: float) -> int:
    return max(5, int(base * scale))


def profile(scale: float = 1.0) -> settings:
    """Settings for one property; ``scale`` < 1 for properties whose examples are expensive."""
    PROFILE_SCALES.append(scale)
    return settings(
        max_examples=examples(EXAMPLES, scale),
        deadline=None,
        derandomize=DERANDOMIZE,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


@functools.cache
def nominal_gains() -> DigitalGains:
    return design(PlantParams())


@functools.cache
def pressure_gain():
    g = nominal_gains()
    s = DEFAULT_SENSORS["pressure"]
    return observer_gain(design_continuous(g.plant, g.weights), s.period_s, s.noise_std_m, s.input_noise_scale)


# --- strategies -------------------------------------------------------------------------------

# Anything a float can be: NaN, +-Inf, subnormal, huge, zero, negative.
any_float = st.floats(allow_nan=True, allow_infinity=True)
# Finite and bounded: what a healthy but wild sensor could still say (metres).
bounded = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
# Plausible altitudes (metres) and references.
plausible = st.floats(min_value=-50.0, max_value=500.0, allow_nan=False, allow_infinity=False)


def events(values: st.SearchStrategy[float], max_size: int = 120) -> st.SearchStrategy[list[tuple[str, float]]]:
    """A sequence of controller calls: ('y', measurement), ('r', reference -> one tick), ('shift', dz)."""
    ev = st.one_of(
        st.tuples(st.just("y"), values),
        st.tuples(st.just("r"), values),
        st.tuples(st.just("shift"), values),
    )
    return st.lists(ev, min_size=1, max_size=max_size)


def drive(ctl: DigitalController, seq: list[tuple[str, float]], gain) -> list[float]:
    """Apply ``seq``; returns the commands of the ticks."""
    out = []
    for kind, value in seq:
        if kind == "y":
            ctl.correct(value, gain)
        elif kind == "shift":
            ctl.shift(value)
        else:
            out.append(ctl.update(value))
    out.append(ctl.update(0.0))
    return out


# --- controller core --------------------------------------------------------------------------


@profile()
@given(
    seq=events(any_float),
    limits=st.tuples(
        st.floats(min_value=0.0, max_value=0.5), st.floats(min_value=0.5, max_value=1.0, exclude_min=True)
    ),
)
def test_core_thrust_always_finite_and_in_limits(seq, limits):
    """Any inputs at all (NaN, Inf, huge): the command stays finite and inside [u_min, u_max]."""
    u_min, u_max = limits
    ctl = DigitalController(nominal_gains(), u_min=u_min, u_max=u_max)
    for u in drive(ctl, seq, pressure_gain()):
        COUNTS["core ticks"] += 1
        assert math.isfinite(u) and u_min <= u <= u_max, u
        COUNTS["core saturated ticks"] += u in (u_min, u_max)
    ctl.estimate()  # never raises
    COUNTS["core examples"] += 1


@profile()
@given(seq=events(bounded))
def test_core_estimate_finite_for_bounded_inputs(seq):
    """Finite inputs up to 1e6 m keep the whole state finite (no overflow inside the core)."""
    ctl = DigitalController(nominal_gains())
    drive(ctl, seq, pressure_gain())
    e = ctl.estimate()
    for name in ("z", "v", "thrust_n", "x_i", "u"):
        assert math.isfinite(getattr(e, name)), (name, e)
    COUNTS["core bounded examples"] += 1


@profile()
@given(seq=events(plausible, max_size=80), n=st.integers(min_value=1, max_value=4))
def test_batch_core_matches_scalar_core(seq, n):
    """The batch form (Monte Carlo) and the scalar form (the node) are the same controller."""
    g, gain = nominal_gains(), pressure_gain()
    scalar = DigitalController(g)
    batch = DigitalController(g, batch=n)
    us = drive(scalar, seq, gain)
    seq_b = [(k, np.full(n, v)) for k, v in seq]
    ub = drive(batch, seq_b, gain)
    np.testing.assert_allclose(np.array(ub), np.array(us)[:, None] * np.ones(n), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(batch.z, scalar.z, rtol=1e-9, atol=1e-9)
    COUNTS["batch/scalar examples"] += 1


def test_core_contract_nan_measurement_poisons_estimate_but_not_thrust():
    """Why the estimator layer must filter: one NaN into ``correct`` and the core's estimate is NaN
    for good, while the command it returns falls to u_min (finite, in range: the last safety net)."""
    ctl = DigitalController(nominal_gains(), u_min=0.1, u_max=0.9)
    ctl.reset(z=1.0, thrust_n=nominal_gains().hover_thrust_n)
    ctl.correct(float("nan"), pressure_gain())
    for _ in range(10):
        u = ctl.update(1.0)
        assert u == 0.1
    assert math.isnan(ctl.estimate().z)


# --- design -----------------------------------------------------------------------------------


def plant_in_box():
    box = load_plant()
    ranges = {k: (getattr(box.low, k), getattr(box.high, k)) for k in PARAMETER_NAMES}
    return st.builds(
        lambda **kw: PlantParams(g=box.nominal.g, **kw),
        **{k: st.floats(min_value=lo, max_value=hi) for k, (lo, hi) in ranges.items()},
    )


@profile(0.2)
@given(plant=plant_in_box(), rate_hz=st.sampled_from([100.0, 250.0, 500.0, 1000.0, 2000.0]))
def test_design_of_any_plant_in_box_is_stable(plant, rate_hz):
    """Any Table 1 plant and rate: finite gains, stable discrete state feedback and observer."""
    g = design(plant, rate_hz=rate_hz)
    assert np.all(np.isfinite(g.kd)) and g.kd[3] < 0
    dt = g.dt
    phi_a = np.zeros((4, 4))
    phi_a[:3, :3] = g.phi
    phi_a[3, 0] = -dt
    phi_a[3, 3] = 1.0
    gam_a = np.append(g.gamma, 0.0)[:, None]
    closed = phi_a - gam_a @ g.kd[None, :]
    assert np.max(np.abs(np.linalg.eigvals(closed))) < 1.0
    lo = np.array(g.observer_every_tick.l)[:, None]
    c = np.array([[1.0, 0.0, 0.0]])
    err = (np.eye(3) - lo @ c) @ g.phi
    assert np.max(np.abs(np.linalg.eigvals(err))) < 1.0
    COUNTS["design examples"] += 1


def accepted_share_at_least(floor: float, accepted: str, refused: str):
    """For a property that may refuse an input with a UserError: run it, then require that at least ``floor``
    of its examples were accepted (COUNTS[accepted] against COUNTS[refused]); a property that refused every
    input would pass otherwise. Keeps the ``hypothesis`` handle, by which scripts/fuzz.py and the example
    counts find properties, and passes fuzz.py's --seed on to the property."""

    def decorate(prop):
        def test() -> None:
            ok0, refused0 = COUNTS[accepted], COUNTS[refused]
            seed = getattr(test, "_hypothesis_internal_use_seed", None)
            (hypothesis_seed(seed)(prop) if seed is not None else prop)()
            ok, no = COUNTS[accepted] - ok0, COUNTS[refused] - refused0
            assert ok >= floor * (ok + no), f"{prop.__name__}: accepted {ok} of {ok + no} examples, floor {floor}"

        for attr in ("__name__", "__qualname__", "__doc__", "__module__", "hypothesis"):
            setattr(test, attr, getattr(prop, attr))
        return test

    return decorate


# Measured: every example accepted (25 of 25 derandomized; 1000 of 1000 for each of 3 random seeds): no
# configurable rate, noise and LTR weight is refused today, so a refusal beyond 1 in 20 is a regression.
@accepted_share_at_least(0.95, "observer examples", "observer user errors")
@profile(0.5)
@given(
    period_s=st.floats(min_value=1e-3, max_value=2.0),
    noise_std_m=st.floats(min_value=1e-3, max_value=10.0),
    scale=st.floats(min_value=1e-9, max_value=1.0),
)
def test_observer_gain_of_any_sensor_is_stable_or_a_user_error(period_s, noise_std_m, scale):
    """Any sensor rate/noise/LTR weight a user can configure: a finite gain with innovation std >=
    noise std and stable error dynamics, or a clear UserError; never another exception."""
    g = nominal_gains()
    d = design_continuous(g.plant, g.weights)
    try:
        og = observer_gain(d, period_s, noise_std_m, scale)
    except UserError:
        COUNTS["observer user errors"] += 1
        return
    assert all(math.isfinite(x) for x in og.l)
    assert og.innovation_std_m >= noise_std_m * (1 - 1e-9)
    phi = scipy.linalg.expm(d.a * period_s)
    err = (np.eye(3) - np.array(og.l)[:, None] @ d.c) @ phi
    assert np.max(np.abs(np.linalg.eigvals(err))) < 1.0
    COUNTS["observer examples"] += 1


@pytest.mark.parametrize("period_s", [1.0, 10.0])
@pytest.mark.parametrize("scale", [0.1, 1.0])
def test_observer_gain_of_a_1hz_sensor(period_s, scale):
    """Found by scripts/fuzz.py: the filter DARE failed with LinAlgError / ValueError at 1 Hz with
    input_noise_scale >= 0.1 and at 0.1 Hz with any (docs/reliability.md, finding 3). Since the fix (exact
    Phi/Qd for long periods) each of these is accepted with a stable gain (measured: all 4); a UserError
    here would refuse a sensor the parameter ranges allow."""
    g = nominal_gains()
    d = design_continuous(g.plant, g.weights)
    og = observer_gain(d, period_s, 1.0, scale)
    assert all(math.isfinite(x) for x in og.l)
    err = (np.eye(3) - np.array(og.l)[:, None] @ d.c) @ scipy.linalg.expm(d.a * period_s)
    assert np.max(np.abs(np.linalg.eigvals(err))) < 1.0


# --- closed loop robustness (the paper's Fig. 10 claim) ----------------------------------------


def test_nominal_design_trims_every_corner_of_the_box():
    """Paper section 5: every plant in the Table 1 box settles (self-trims through the integrator).

    All 16 corners, nominal design, barometer noise, hover at 1 m then a 1 m step at 2 s:
    the mean altitude error over the last 2 s (10..12 s) is within 10 cm. (Found failing while the
    integrator ran on r - z_hat: the heavy corners hovered 0.3-0.44 m low; fixed in 50bfda1.)
    """
    box = load_plant()
    g = nominal_gains()
    res = simulate(box.corners(), g, 12.0, step_reference(2.0, 1.0, 2.0), seed=3, z0_m=1.0, record_every=10)
    late = res.t >= 10.0
    err = np.abs(res.z[:, late].mean(axis=1) - 2.0)
    print("corner steady-state errors [m]:", np.round(err, 3))
    assert np.all(np.isfinite(res.u)) and np.all((res.u >= 0) & (res.u <= 1))
    assert np.all(err <= 0.1), err


# --- estimator layer (estimator.py): what the node's message handlers and timer call -------------

ARRIVAL_REASONS = tuple(r for r in est.REASONS if r != "gated")  # counted at submit, 'gated' at tick


@functools.cache
def _estimator_template() -> est.AltitudeEstimator:
    return est.AltitudeEstimator(nominal_gains())


def fresh_estimator() -> est.AltitudeEstimator:
    """A new estimator (deep copy of one built once: building one designs three observer gains)."""
    import copy

    return copy.deepcopy(_estimator_template())


# Clock steps: mostly one control period, plus stalls, backwards jumps and huge forward jumps.
clock_step = st.one_of(
    st.just(1e-3),
    st.just(1e-3),
    st.just(0.0),
    st.floats(min_value=-10.0, max_value=0.0),
    st.floats(min_value=0.0, max_value=1e6),
)
# Stamps: unstamped (0), anything, or near the arrival time (late, early, exact).
stamp_kind = st.one_of(
    st.just(("zero", 0.0)),
    st.tuples(st.just("abs"), any_float),
    st.tuples(st.just("rel"), st.floats(min_value=-2.0, max_value=0.2)),
    st.just(("rel", 0.0)),
    st.just(("repeat", 0.0)),
)
raw_value = st.one_of(any_float, plausible, st.floats(min_value=-1.0, max_value=3.0))


def raw_message():
    """A message as the handler gets it: (source, raw fields, stamp kind)."""
    pressure = st.one_of(any_float, st.floats(min_value=9.0e4, max_value=1.1e5)).map(lambda p: (p,))
    gps = st.tuples(st.integers(min_value=-2, max_value=2), raw_value)
    slam = raw_value.map(lambda z: (z,))
    return st.one_of(
        st.tuples(st.just("pressure"), pressure, stamp_kind),
        st.tuples(st.just("gps"), gps, stamp_kind),
        st.tuples(st.just("slam"), slam, stamp_kind),
    )


estimator_events = st.lists(
    st.one_of(
        st.tuples(st.just("msg"), raw_message()),
        st.tuples(st.just("tick"), clock_step),
        st.tuples(st.just("switch"), st.sampled_from(SOURCES)),
        st.tuples(st.just("setpoint"), st.one_of(any_float, plausible)),
    ),
    min_size=1,
    max_size=150,
)


def _converters() -> dict[str, object]:
    return {"pressure": est.PressureConverter(), "gps": est.GpsConverter(home_samples=2), "slam": est.SlamConverter()}


def _convert(conv: dict[str, object], source: str, fields: tuple) -> float | str:
    return conv[source](*fields)


@profile()
@given(seq=estimator_events, warmup=st.booleans(), base=st.sampled_from([0.0, 1.7e9]))
def test_estimator_any_message_sequence_keeps_thrust_and_estimate_safe(seq, warmup, base):
    """Any interleaving of messages (NaN, Inf, huge, negative, zero; duplicated, stale, out-of-order,
    future or missing stamps), source switches, setpoints and clock jumps (stalls, backwards,
    forward by up to 1e6 s): every tick's command is finite and in [u_min, u_max], the estimate
    stays finite, and every rejection a handler is told of is counted under its reason."""
    e = fresh_estimator()
    conv = _converters()
    now = base
    told: collections.Counter[str] = collections.Counter()
    last_stamp: dict[str, float] = dict.fromkeys(SOURCES, 0.0)
    if warmup:  # a healthy second of barometer first, so the controller itself is flying
        ref = altitude_to_pressure_pa(0.0)
        for _ in range(1000):
            now += 1e-3
            if round((now - base) * 1000) % 20 == 0:
                assert e.submit("pressure", conv["pressure"](float(ref)), now, now) is None
            e.tick(now)
    for kind, arg in seq:
        if kind == "tick":
            now = now + arg
            u = e.tick(now)
            COUNTS["estimator ticks"] += 1
            assert math.isfinite(u) and e.config.u_min <= u <= e.config.u_max, u
            st_ = e.status(now)
            assert math.isfinite(st_["z_hat_m"]) and math.isfinite(st_["v_hat_mps"]), st_
            COUNTS["estimator failsafe ticks"] += bool(st_["failsafe"])
        elif kind == "switch":
            e.request_source(arg)
        elif kind == "setpoint":
            e.set_setpoint(arg)
        else:
            source, fields, (skind, sval) = arg
            stamp = {"zero": 0.0, "abs": sval, "rel": now + sval, "repeat": last_stamp[source]}[skind]
            value = _convert(conv, source, fields)
            reason = e.submit(source, value, stamp, now)
            COUNTS["estimator messages"] += 1
            if reason is None:
                last_stamp[source] = stamp
                COUNTS["estimator accepted"] += 1
            elif reason != "initialising":
                assert reason in ARRIVAL_REASONS, reason
                told[reason] += 1
                COUNTS[f"estimator rejected {reason}"] += 1
    u = e.tick(now + 1e-3)
    assert math.isfinite(u) and 0.0 <= u <= 1.0
    counted = collections.Counter()
    for s in e.sources.values():
        for reason in ARRIVAL_REASONS:
            counted[reason] += s.rejected[reason]
    assert +counted == +told, (counted, told)
    COUNTS["estimator examples"] += 1


def _garbage_strategy():
    """Messages that validation must reject at arrival, whatever else is going on."""
    bad_value = st.one_of(
        st.just(math.nan), st.just(math.inf), st.just(-math.inf), st.floats(min_value=1.01e4, max_value=1e300)
    )
    return st.one_of(
        st.tuples(st.just("value"), bad_value.flatmap(lambda v: st.sampled_from([v, -v]))),
        st.tuples(st.just("stale"), st.floats(min_value=0.51, max_value=1e6)),
        st.tuples(st.just("future"), st.floats(min_value=0.06, max_value=1e6)),
        st.tuples(st.just("duplicate"), plausible),
        st.tuples(st.just("older"), st.floats(min_value=1e-6, max_value=0.4)),
    )


def _fly_with_garbage(make: Callable[[], Estimator], garbage: list, seed: int) -> tuple[np.ndarray, int]:
    """1.5 s of hover at 1 m on the nonlinear plant, a 50 Hz barometer with 5 cm noise, ``garbage`` (tick, (kind,
    value)) submitted beside it through the estimator interface: the thrust of every tick and the rejections."""
    e = make()
    conv = est.PressureConverter(reference_pa=float(altitude_to_pressure_pa(0.0)))
    plant = NonlinearPlant(PlantParams(), 1e-3)
    plant.reset(z=1.0)
    rng = np.random.default_rng(seed)
    e.set_setpoint(1.0)
    inject = collections.defaultdict(list)
    for k, g in garbage:
        inject[k].append(g)
    us = []
    last = 0.0
    for k in range(1500):
        now = (k + 1) * 1e-3
        if k % 20 == 0:
            z = float(plant.state[0, 0]) + rng.normal(0.0, 0.05)
            assert e.submit("pressure", conv(float(altitude_to_pressure_pa(z))), now, now) is None
            last = now
        for kind, val in inject.get(k, []):
            # a clean sample went in at k = 0, so `last` is set for the duplicate and the older stamp
            stamps = {"value": now, "stale": now - val, "future": now + val, "duplicate": last, "older": last - val}
            stamp = stamps[kind]
            value = val if kind in ("value", "duplicate") else 1.0
            assert e.submit("pressure", value, stamp, now) is not None, (kind, val)
        u = e.tick(now)
        us.append(u)
        plant.step(u)
    return np.array(us), e.rejected_total()


@profile(0.3)
@given(
    garbage=st.lists(st.tuples(st.integers(min_value=0, max_value=1499), _garbage_strategy()), max_size=60),
    seed=st.integers(min_value=0, max_value=2**16),
)
def test_rejected_messages_do_not_change_the_flight(garbage, seed):
    """Closed loop (nonlinear plant, 50 Hz barometer with 5 cm noise, 1.5 s of hover at 1 m): the
    same flight with garbage messages mixed in (non-finite or huge values, stale, future,
    duplicated and out-of-order stamps) gives bit-identical thrust: all of it is rejected at
    arrival and counted, none of it reaches the observer."""
    runs = [_fly_with_garbage(fresh_estimator, garbage if dirty else [], seed) for dirty in (False, True)]
    (u_clean, rej_clean), (u_dirty, rej_dirty) = runs
    assert rej_clean == 0
    np.testing.assert_array_equal(u_dirty, u_clean)
    assert rej_dirty == len(garbage)
    COUNTS["garbage messages rejected"] += rej_dirty
    COUNTS["garbage flights"] += 1


# --- the shipped default (estimator: fused): the same contract -------------------------------------

# thrust limits around the hover command (0.38): inside, tight above and below it, and excluding it
FUSED_LIMITS = ((0.0, 1.0), (0.1, 0.9), (0.3, 0.5), (0.45, 0.5), (0.0, 0.3))


@functools.cache
def fused_gains() -> DigitalGains:
    return design(PlantParams(), FUSED_WEIGHTS)


@functools.cache
def _fused_template(limits: tuple[float, float], start_m: float) -> FusedEstimator:
    cfg = est.EstimatorConfig(u_min=limits[0], u_max=limits[1])
    return FusedEstimator(fused_gains(), cfg, FusedSettings(initial_altitude_m=start_m))


def fresh_fused(limits: tuple[float, float] = (0.0, 1.0), start_m: float = 0.0) -> FusedEstimator:
    """A new fused estimator (deep copy of one built once per parameter set: building one costs 0.1-0.25 s)."""
    import copy

    return copy.deepcopy(_fused_template(limits, start_m))


@profile()
@given(
    seq=estimator_events,
    warmup=st.booleans(),
    base=st.sampled_from([0.0, 1.7e9]),
    limits=st.sampled_from(FUSED_LIMITS),
    start_m=st.sampled_from([0.0, 2.0]),
)
def test_fused_estimator_any_message_sequence_keeps_thrust_safe(seq, warmup, base, limits, start_m):
    """The default estimator, as the node's handlers and timer call it: any interleaving of messages (NaN,
    Inf, huge, negative, zero values; duplicated, stale, out-of-order, future or missing stamps), source
    switches, setpoints (a take-off when the warm-up was on the ground) and clock jumps, with any of the
    thrust limits and a start on the ground or in the air: every tick's command is finite and in
    [u_min, u_max], the altitude estimate finite, and every rejection a handler is told of counted."""
    e = fresh_fused(limits, start_m)
    u_min, u_max = limits
    conv = _converters()
    now = base
    told: collections.Counter[str] = collections.Counter()
    last_stamp: dict[str, float] = dict.fromkeys(SOURCES, 0.0)
    if warmup:  # 0.3 s of healthy barometer (and a 1 m setpoint: from the ground, a take-off)
        ref = altitude_to_pressure_pa(0.0)
        e.set_setpoint(1.0)
        for _ in range(300):
            now += 1e-3
            if round((now - base) * 1000) % 20 == 0:
                assert e.submit("pressure", conv["pressure"](float(ref)), now, now) is None
            e.tick(now)
    for kind, arg in seq:
        if kind == "tick":
            now = now + arg
            u = e.tick(now)
            COUNTS["fused ticks"] += 1
            assert math.isfinite(u) and u_min <= u <= u_max, (u, limits)
            assert math.isfinite(e.state_vector()[0])
            COUNTS["fused saturated ticks"] += u in (u_min, u_max)
        elif kind == "switch":
            e.request_source(arg)
        elif kind == "setpoint":
            e.set_setpoint(arg)
        else:
            source, fields, (skind, sval) = arg
            stamp = {"zero": 0.0, "abs": sval, "rel": now + sval, "repeat": last_stamp[source]}[skind]
            reason = e.submit(source, _convert(conv, source, fields), stamp, now)
            COUNTS["fused messages"] += 1
            if reason is None:
                last_stamp[source] = stamp
            elif reason != "initialising":
                assert reason in ARRIVAL_REASONS, reason
                told[reason] += 1
                COUNTS[f"fused rejected {reason}"] += 1
    u = e.tick(now + 1e-3)
    assert math.isfinite(u) and u_min <= u <= u_max
    st_ = e.status(now + 1e-3)
    counted = collections.Counter()
    for s in SOURCES:
        for reason in ARRIVAL_REASONS:
            counted[reason] += int(st_[f"{s}.rejected.{reason}"])
    assert +counted == +told, (counted, told)
    COUNTS["fused examples"] += 1


@profile(0.1)
@given(
    garbage=st.lists(st.tuples(st.integers(min_value=0, max_value=1499), _garbage_strategy()), max_size=60),
    seed=st.integers(min_value=0, max_value=2**16),
)
def test_fused_rejected_messages_do_not_change_the_flight(garbage, seed):
    """The default estimator in a closed loop (nonlinear plant, 50 Hz barometer with 5 cm noise, 1.5 s of hover
    at 1 m, started there): garbage messages mixed in (as the LTR property above) give bit-identical thrust."""
    make = functools.partial(fresh_fused, start_m=1.0)
    runs = [_fly_with_garbage(make, garbage if dirty else [], seed) for dirty in (False, True)]
    (u_clean, rej_clean), (u_dirty, rej_dirty) = runs
    np.testing.assert_array_equal(u_dirty, u_clean)
    assert rej_dirty - rej_clean == len(garbage)  # rej_clean: samples gated in the clean flight itself (0 here)
    COUNTS["fused garbage messages rejected"] += rej_dirty
    COUNTS["fused garbage flights"] += 1


def test_readme_states_the_example_counts_that_run():
    """The README's example counts are those of CI (base 50) and of scripts/fuzz.py (base 10,000)."""
    assert len(PROFILE_SCALES) == len([f for f in globals().values() if hasattr(f, "hypothesis")])
    ci = [examples(CI_EXAMPLES, s) for s in PROFILE_SCALES]
    fuzz = [examples(FUZZ_EXAMPLES, s) for s in PROFILE_SCALES]
    few_ci = [n for n in ci if n != CI_EXAMPLES]
    few_fuzz = [n for n in fuzz if n != FUZZ_EXAMPLES]
    assert len(few_ci) == len(few_fuzz) == 4
    text = " ".join(open(os.path.join(ROOT, "README.md")).read().split())
    assert (
        f"{CI_EXAMPLES} examples per property in CI ({few_ci[0]}, {few_ci[1]}, {few_ci[2]} and {few_ci[3]} for "
        f"the four expensive ones" in text
    )
    fuzz_text = (f"runs {FUZZ_EXAMPLES:,} each ({few_fuzz[0]:,}, {few_fuzz[1]:,}, {few_fuzz[2]:,} and "
                 f"{few_fuzz[3]:,} for those")
    assert f"{fuzz_text}; {sum(fuzz):,} examples" in text
