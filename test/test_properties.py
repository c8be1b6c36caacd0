"""Property-based tests (hypothesis) of the control core and the estimator layer.

Contract shown here:
    * ``DigitalController`` (controller.py) is the bare LQG/LTR core: whatever it is fed, the thrust
      command it returns is finite and inside [u_min, u_max]; but a NaN/Inf measurement passed to
      ``correct`` poisons its estimate for good (``correct`` has no guard, by design: it runs at 1 kHz).
    * Filtering non-finite, stale, duplicated, out-of-order or implausible measurements is the job
      of the estimator layer (estimator.py); its properties are tested there: thrust finite and in
      [0, 1], estimate finite, every rejection counted.

Example counts: ``ALTITUDE_LQG_EXAMPLES`` (default 50, derandomized so CI is deterministic);
``scripts/fuzz.py`` runs the same properties with >= 10,000 examples and random seeds.
"""

from __future__ import annotations

import collections
import functools
import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from altitude_lqg.controller import DigitalController
from altitude_lqg.design import DigitalGains, design, design_continuous, observer_gain
from altitude_lqg.model import PARAMETER_NAMES, PlantParams, load_plant
from altitude_lqg.sensors import DEFAULT_SENSORS
from altitude_lqg.simulation import simulate, step_reference

EXAMPLES = int(os.environ.get("ALTITUDE_LQG_EXAMPLES", "50"))
DERANDOMIZE = os.environ.get("ALTITUDE_LQG_FUZZ_RANDOM", "0") != "1"

# What the properties saw, for scripts/fuzz.py to print (examples, rejections, saturations, ...).
COUNTS: collections.Counter[str] = collections.Counter()


def profile(scale: float = 1.0) -> settings:
    """Settings for one property; ``scale`` < 1 for properties whose examples are expensive."""
    return settings(
        max_examples=max(5, int(EXAMPLES * scale)),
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


@profile(0.5)
@given(
    period_s=st.floats(min_value=1e-3, max_value=1.0),
    noise_std_m=st.floats(min_value=1e-3, max_value=10.0),
    scale=st.floats(min_value=1e-9, max_value=1.0),
)
def test_observer_gain_of_any_sensor_is_stable(period_s, noise_std_m, scale):
    """Any sensor rate/noise/LTR weight: finite gain, innovation std >= noise std, stable error dynamics."""
    g = nominal_gains()
    d = design_continuous(g.plant, g.weights)
    og = observer_gain(d, period_s, noise_std_m, scale)
    assert all(math.isfinite(x) for x in og.l)
    assert og.innovation_std_m >= noise_std_m * (1 - 1e-9)
    import scipy.linalg

    phi = scipy.linalg.expm(d.a * period_s)
    err = (np.eye(3) - np.array(og.l)[:, None] @ d.c) @ phi
    assert np.max(np.abs(np.linalg.eigvals(err))) < 1.0
    COUNTS["observer examples"] += 1


# --- closed loop robustness (the paper's Fig. 10 claim) ----------------------------------------


@pytest.mark.xfail(
    strict=True,
    reason="controller.py integrates r - z_hat, not r - y (eq. 9): with the low-recovery observer a heavy "
    "plant (m = 2.45 kg) hovers ~0.4 m below the setpoint for good; see docs/reliability.md",
)
def test_nominal_design_trims_every_corner_of_the_box():
    """Paper section 5: every plant in the Table 1 box settles (self-trims through the integrator).

    All 16 corners, nominal design, barometer noise, hover at 1 m then a 1 m step at 2 s:
    from 8 s on the mean altitude error over the last 2 s is within 10 cm.
    """
    box = load_plant()
    g = nominal_gains()
    res = simulate(box.corners(), g, 12.0, step_reference(2.0, 1.0, 2.0), seed=3, z0_m=1.0, record_every=10)
    late = res.t >= 10.0
    err = np.abs(res.z[:, late].mean(axis=1) - 2.0)
    print("corner steady-state errors [m]:", np.round(err, 3))
    assert np.all(np.isfinite(res.u)) and np.all((res.u >= 0) & (res.u <= 1))
    assert np.all(err <= 0.1), err
