"""Every writable controller parameter means what it says (issue 26): set at run time it changes what the
running default (``estimator: fused``) does, or it is refused with a reason naming the estimator that reads it.

Offline (no ROS): one hover flight at 2 m on the nominal plant with all four sources (the barometer the height
reference, as by default) is the snapshot; each writable parameter in the spec is set to another valid value
through ``config_from`` (the node's mapping) and ``FusedEstimator.reconfigure`` (the node's post-set callback)
on a copy of it, and a short scenario shows the effect against the same scenario on an unchanged copy
(command, trajectory, filter, reference selection, counters). A parameter only the LTR estimator reads is
refused under the fused estimator (``params.refusal``), and the fused core indeed flies the same with it
changed. A parameter that is in the spec and in neither table fails the enumeration.

Live: one controller node with the default estimator (in lockstep, idle), started with an LTR-only parameter
off its default (a warning, not an exit); every writable parameter is set in turn through the ROS parameter
service and is either in the node's core configuration afterwards (and in the part of the core that copies
it), or refused with a reason naming the LTR estimator, the core unchanged.
"""

from __future__ import annotations

import copy
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from altitude_lqg.config import params
from altitude_lqg.estimators.fused import FusedEstimator, FusedSettings
from altitude_lqg.nodes.controller_config import config_from
from altitude_lqg.plant.model import NonlinearPlant, load_plant
from altitude_lqg.plant.sensors import DEFAULT_SENSORS, SOURCES, AltitudeSensorModel
from altitude_lqg.synthesis.design import FUSED_WEIGHTS, design

DT = 1e-3
BOX = load_plant()
HOVER_M = 2.0
WRITABLE = [p for p in params.node_params("controller") if not p.read_only]
DEFAULTS = params.defaults("controller")


@pytest.fixture(scope="module")
def gains():
    return design(BOX.nominal, FUSED_WEIGHTS)


class Flight:
    """The nominal plant, its four sensors (stamped at the sample time, released after their latency) and a
    FusedEstimator; ``silent`` sources deliver nothing."""

    def __init__(self, est: FusedEstimator, seed: int = 3) -> None:
        self.plant = NonlinearPlant([BOX.nominal], DT)
        self.plant.reset(z=HOVER_M)
        self.est = est
        rng = np.random.default_rng(seed)
        vrng = np.random.default_rng([seed, 7])
        self.sensors = {s: AltitudeSensorModel(DEFAULT_SENSORS[s], 1, rng, DT, velocity_rng=vrng) for s in SOURCES}
        self.silent: set[str] = set()
        self.wind_mps = 0.0  # vertical wind, up
        self.t = 0.0

    def run(self, seconds: float, setpoint: float | None = None, each: Callable[[], None] | None = None) -> dict:
        """Fly ``seconds``; returns the logs (t, z, v, u, z_hat, plan_v) as arrays."""
        log: dict[str, list[float]] = {k: [] for k in ("t", "z", "v", "u", "z_hat", "plan_v")}
        end = self.t + seconds - 1e-9
        est = self.est
        while self.t < end:
            for name, sens in self.sensors.items():
                y = sens.step(self.t, self.plant.state[:, 0], self.plant.state[:, 1])
                if y is not None and name not in self.silent:
                    stamp = max(self.t - sens.spec.latency_s, 1e-9)
                    est.submit(name, float(y[0]), stamp, self.t)
                    if sens.velocity is not None:
                        est.submit_velocity(name, float(sens.velocity[0]), stamp, self.t)
            if setpoint is not None:
                est.set_setpoint(setpoint)
            u = est.tick(self.t)
            self.plant.step(np.array([u]), self.wind_mps)
            if each is not None:
                each()
            for key, v in (("t", self.t), ("z", self.plant.state[0, 0]), ("v", self.plant.state[0, 1]), ("u", u),
                           ("z_hat", float(est.filter.z)), ("plan_v", float(est.flight._plan.v))):
                log[key].append(float(v))
            self.t += DT
        return {k: np.array(v) for k, v in log.items()}


@pytest.fixture(scope="module")
def hover(gains) -> Flight:
    """3 s of hover at 2 m (a start in the air), every source delivering, the barometer the reference."""
    f = Flight(FusedEstimator(gains, config_from(DEFAULTS), FusedSettings(initial_altitude_m=HOVER_M)))
    f.run(3.0)
    assert f.est.active == "pressure" and f.est.phase == "flight"
    return f


# -- scenarios: each flies a copy of the hover and returns what it observed ---------------------------------

Scenario = Callable[[Flight], Any]


def _silence(sources: tuple[str, ...], seconds: float) -> Scenario:
    """The sources silent for ``seconds``: (reference, fallbacks, switches, the healthy sources)."""

    def run(f: Flight) -> Any:
        f.silent = set(sources)
        f.run(seconds)
        st = f.est.status(f.t)
        return f.est.active, f.est.fallbacks, f.est.switches, tuple(s for s in SOURCES if st[f"{s}.healthy"])

    return run


def _submit(source: str, stamp_offset_s: float) -> Scenario:
    """The verdict on one sample of ``source`` stamped ``stamp_offset_s`` from now."""
    return lambda f: f.est.submit(source, HOVER_M, f.t + stamp_offset_s, f.t)


def _repeated(source: str) -> Scenario:
    """12 identical values of ``source`` (fresh stamps): how many are rejected as frozen."""

    def run(f: Flight) -> int:
        out = [f.est.submit(source, HOVER_M, f.t + 1e-3 * (i + 1), f.t) for i in range(12)]
        return out.count("frozen")

    return run


def _setpoint(value: float) -> Scenario:
    return lambda f: (f.est.set_setpoint(value), f.est.setpoint_m)


def _gated(f: Flight) -> int:
    """1 s of hover: samples gated (every source)."""
    f.run(1.0)
    st = f.est.status(f.t)
    return sum(st[f"{s}.rejected.gated"] for s in SOURCES)


def _slam_jump(f: Flight) -> tuple[float, float, float]:
    """SLAM (not the reference) jumps by 1 m: (time to its fault, time it stays faulted, time it is
    re-anchoring, i.e. not yet fit to be the reference) [s]."""
    k, t0 = SOURCES.index("slam"), f.t
    f.sensors["slam"].bias += 1.0
    rec: list[tuple[float, int, bool, float]] = []
    core = f.est.core
    f.run(1.8, each=lambda: rec.append((f.t, int(core.faults[k, 0]), bool(core.reanchoring[k, 0]),
                                        float(core.faulted_until[k, 0]))))
    a = np.array(rec)
    i = int(np.argmax(a[:, 1] > 0))
    assert a[i, 1] == 1 and a[-1, 1] == 1 and not a[-1, 2], "one fault, re-anchored by the end"
    return a[i, 0] - t0, a[i, 3] - a[i, 0], a[:, 2].sum() * DT


def _climb(f: Flight) -> tuple[float, float]:
    """A 2 m step up: the fastest climb of the plan and of the vehicle [m/s]."""
    log = f.run(1.2, HOVER_M + 2.0)
    return float(log["plan_v"].max()), float(log["v"].max())


def _lose_all(f: Flight) -> float:
    """Every source silent for 1.3 s (the last, GPS, times out after 1 s): command less the learnt hover."""
    f.silent = set(SOURCES)
    f.run(1.3)
    assert f.est.info.failsafe
    return f.est.u - float(f.est.flight.hover_command())


def _gust(silent: tuple[str, ...] = ()) -> Scenario:
    """A 3 m/s updraft with ``silent`` sources off (the schedule class of the rest): the commands and
    estimates flown, and how often the adaptation rose."""

    def run(f: Flight) -> Any:
        f.silent = set(silent)
        f.run(0.2)
        f.wind_mps = 3.0
        log = f.run(0.6)
        return np.concatenate([log["u"], log["z_hat"]]), int(f.est.core.adaptation.rises[0])

    return run


def _trace(f: Flight) -> np.ndarray:
    """0.3 s of hover: commands and estimates."""
    log = f.run(0.3)
    return np.concatenate([log["u"], log["z_hat"]])


def _differs(tol: float) -> Callable[[Any, Any], None]:
    def check(base: Any, new: Any) -> None:
        diff = float(np.abs(base[0] - new[0]).max()) if isinstance(base, tuple) else float(np.abs(base - new).max())
        assert diff > tol, diff

    return check


def _eq(base_want: Any, new_want: Any) -> Callable[[Any, Any], None]:
    def check(base: Any, new: Any) -> None:
        assert (base, new) == (base_want, new_want)

    return check


def _near(base_want: Any, new_want: Any, tol: float) -> Callable[[Any, Any], None]:
    def check(base: Any, new: Any) -> None:
        assert np.allclose(base, base_want, atol=tol) and np.allclose(new, new_want, atol=tol), (base, new)

    return check


# name -> (another valid value, scenario, check(base, new), context set on both copies first)
Effect = tuple[Any, Scenario, Callable[[Any, Any], None], dict[str, Any]]
PRIORITY = ["gps", "slam", "pressure"]
EFFECTS: dict[str, Effect] = {
    # the reference moves to SLAM at the next tick (a switch, no fallback)
    "sensor_source": ("slam", _silence((), 0.05), _eq(("pressure", 0, 0, SOURCES), ("slam", 0, 1, SOURCES)), {}),
    # the barometer (the reference) silent: the fallback is the first healthy one of the new order
    "source_priority": (PRIORITY, _silence(("pressure",), 0.6),
                        lambda b, n: (b[0], n[0], n[1]) == ("slam", "gps", 1) or pytest.fail(f"{b} {n}"), {}),
    "gate_sigma": (1.5, _gated, lambda b, n: (b == 0 and n >= 5) or pytest.fail(f"{b} {n}"), {}),  # 0, 13
    # SLAM's jump is a fault after gate_max_consecutive gated samples at 30 Hz: 0.33 s, with 3: 0.10 s;
    # it stays faulted recovery_s; re-anchored, it is the reference again after min_switch_samples (10 -> 1:
    # 9 samples, 0.30 s less)
    "gate_max_consecutive": (3, _slam_jump, lambda b, n: (b[0] > 0.3 and n[0] < 0.12) or pytest.fail(f"{b} {n}"),
                             {}),
    "recovery_s": (0.5, _slam_jump, lambda b, n: np.allclose([b[1], n[1]], [1.0, 0.5]) or pytest.fail(f"{b} {n}"),
                   {}),
    "min_switch_samples": (1, _slam_jump,
                           lambda b, n: abs(b[2] - n[2] - 9 / 30) < 0.04 or pytest.fail(f"{b} {n}"), {}),
    "max_measurement_age_s": (0.2, _submit("gps", -0.3), lambda b, n: (b != "stale" and n == "stale")
                              or pytest.fail(f"{b} {n}"), {}),
    "future_tolerance_s": (0.01, _submit("slam", 0.03), _eq(None, "future_stamp"), {}),
    "min_altitude_m": (1.0, _setpoint(0.5), _eq((None, 0.5), ("clamped", 1.0)), {}),
    "max_altitude_m": (1.5, _setpoint(2.5), _eq((None, 2.5), ("clamped", 1.5)), {}),
    # issue 26: 0.3 m/s set in hover used to climb the next 2 m step at 1.21 m/s. Plan: cruise = (1 - 0.2) of
    # the limit (1.5 m/s by default); the vehicle: measured 1.248 / 0.266 m/s
    "max_climb_rate_mps": (0.3, _climb, _near((1.2, 1.25), (0.24, 0.27), 0.01), {}),
    # after the dead-reckoning (3 s by default; 0.2 s here) the command is the learnt hover less the margin
    "failsafe_dead_reckoning_s": (0.2, _lose_all, lambda b, n: (abs(b) < 0.005 and abs(n + 0.01) < 1e-9)
                                  or pytest.fail(f"{b} {n}"), {}),
    "failsafe_margin": (0.05, _lose_all, _near(-0.01, -0.05, 1e-9), {"failsafe_dead_reckoning_s": 0.2}),
}
TIMEOUT_ALT = {"pressure": 2.0, "gps": 0.2, "slam": 2.0, "px4": 2.0}
FREEZE_ALT = {"pressure": 3, "gps": 0, "slam": 3, "px4": 3}
GUST_SILENT = {"pressure": ("slam", "px4"), "slam": ()}  # the class whose variance floor the source's rate sets
for _s in SOURCES:
    # silent 0.6 s: healthy only with the longer timeout (the barometer: no fallback then)
    _healthy = tuple(x for x in SOURCES if x != _s)
    EFFECTS[f"{_s}.timeout_s"] = (TIMEOUT_ALT[_s], _silence((_s,), 0.6), (
        _eq(("slam", 1, 1, _healthy), ("pressure", 0, 0, SOURCES)) if _s == "pressure"
        else _eq(("pressure", 0, 0, SOURCES), ("pressure", 0, 0, _healthy)) if _s == "gps"
        else _eq(("pressure", 0, 0, _healthy), ("pressure", 0, 0, SOURCES))), {})
    _on = DEFAULTS[f"{_s}.freeze_samples"]
    EFFECTS[f"{_s}.freeze_samples"] = (FREEZE_ALT[_s], _repeated(_s), _eq(
        max(0, 12 - max(_on - 1, 0)) if _on else 0, max(0, 12 - FREEZE_ALT[_s] + 1) if FREEZE_ALT[_s] else 0), {})
    # a less noisy source weighs more in the filter: over 0.3 s, measured 0.018 (pressure), 1.5e-4 (gps, 1 or 2
    # fixes), 0.019 (slam), 0.062 (px4) in the command or the estimate
    EFFECTS[f"{_s}.noise_std_m"] = (0.25 * DEFAULTS[f"{_s}.noise_std_m"], _trace,
                                    _differs(5e-5 if _s == "gps" else 0.005), {})
    if _s in GUST_SILENT:
        # in a gust the variances are floored at the class's fastest steady state (from this source alone):
        # measured 0.028 (slam) and 0.050 (pressure) in the command or the estimate
        EFFECTS[f"{_s}.rate_hz"] = (10.0, _gust(GUST_SILENT[_s]), _differs(0.01), {})

# the scenario in which each LTR-only parameter would act: the fused core flies it identically
LTR_SCENARIOS: dict[str, Scenario] = {
    "failsafe_ramp_s": _lose_all, "failsafe_descent_mps": _lose_all, "gate_settle_s": _slam_jump,
    "gps.rate_hz": _gust(), "px4.rate_hz": _gust(),
}
LTR_ALT = {"failsafe_ramp_s": 0.2, "failsafe_descent_mps": 2.0, "gate_settle_s": 0.0, "gps.rate_hz": 1.0,
           "px4.rate_hz": 10.0}
for _s in SOURCES:
    LTR_SCENARIOS.update({f"{_s}.input_noise_scale": _trace, f"{_s}.offset_time_constant_s": _trace,
                          f"{_s}.integrate_estimate": _trace})
    LTR_ALT.update({f"{_s}.input_noise_scale": 1.0, f"{_s}.offset_time_constant_s": 0.5,
                    f"{_s}.integrate_estimate": not DEFAULTS[f"{_s}.integrate_estimate"]})
NODE_ONLY = {"px4_state_timeout_s": 0.1}  # no core field: the live part checks the node's hold uses it


def _fly(hover: Flight, values: dict[str, Any], scenario: Scenario) -> tuple[Any, list[str]]:
    """``scenario`` on a copy of the hover after ``values`` were set as the node sets them at run time."""
    f = copy.deepcopy(hover)
    changed = f.est.reconfigure(config_from({**DEFAULTS, **values}))
    return scenario(f), changed


def test_every_writable_parameter_is_covered():
    names = [p.name for p in WRITABLE]
    assert len(names) == 45
    fused = {p.name for p in WRITABLE if "fused" in p.estimators and p.field}
    ltr_only = {p.name for p in WRITABLE if "fused" not in p.estimators}
    assert set(EFFECTS) == fused and set(LTR_SCENARIOS) == ltr_only == set(LTR_ALT)
    assert set(names) == fused | ltr_only | set(NODE_ONLY)
    for name, (value, *_rest) in EFFECTS.items():
        assert value != DEFAULTS[name], name
        params.check_value(name, value, params.by_name("controller")[name])  # another valid value
    for name, value in LTR_ALT.items():
        assert value != DEFAULTS[name], name
        params.check_value(name, value, params.by_name("controller")[name])


def test_each_parameter_the_fused_estimator_reads_changes_its_flight(hover):
    t0 = time.monotonic()
    base: dict[tuple[int, str], Any] = {}
    failed = []
    for name, (value, scenario, check, context) in EFFECTS.items():
        key = (id(scenario), repr(sorted(context.items())))
        if key not in base:
            base[key] = _fly(hover, context, scenario)[0]
        new, changed = _fly(hover, {**context, name: value}, scenario)
        head = name.split(".")[0]
        assert name in changed or head in changed, (name, changed)  # reconfigure saw it
        try:
            check(base[key], new)
        except AssertionError as err:
            failed.append((name, str(err)[:200]))
    print(f"\n{len(EFFECTS)} parameters, {len(base)} baselines, {time.monotonic() - t0:.1f} s")
    assert failed == []


def test_parameters_only_the_ltr_estimator_reads_are_refused_and_change_nothing_in_the_fused_core(hover):
    for name, value in LTR_ALT.items():
        reason = params.refusal("fused", name, value, DEFAULTS[name])
        assert reason is not None and f"{name} is read by the ltr estimator only" in reason, reason
        assert params.refusal("fused", name, DEFAULTS[name], DEFAULTS[name]) is None  # no change, no refusal
        assert params.refusal("ltr", name, value, DEFAULTS[name]) is None
    # all of one scenario's at once (none acts, so together they do not either): bit for bit the same flight
    by_scenario: dict[int, tuple[Scenario, dict[str, Any]]] = {}
    for name, scenario in LTR_SCENARIOS.items():
        by_scenario.setdefault(id(scenario), (scenario, {}))[1][name] = LTR_ALT[name]
    for scenario, values in by_scenario.values():
        base, new = _fly(hover, {}, scenario)[0], _fly(hover, values, scenario)[0]
        same = np.array_equal(base[0], new[0]) if isinstance(base, tuple) and isinstance(base[0], np.ndarray) else (
            np.array_equal(base, new))
        assert same, sorted(values)


def test_a_non_default_ltr_parameter_at_start_up_is_named_for_the_warning():
    values = {**DEFAULTS, "failsafe_ramp_s": 3.0, "gps.rate_hz": 5.0, "max_climb_rate_mps": 0.5}
    assert params.unread_settings("fused", values) == ["failsafe_ramp_s"]  # gps.rate_hz is at its default
    assert params.unread_settings("ltr", values) == []
    assert params.unread_settings("fused", DEFAULTS) == []  # config/controller.yaml: no warning


# -- live: one node with the default estimator, every writable parameter through the parameter service --------

import rclpy  # noqa: E402  (a hard dependency: a broken install must fail, not skip)
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402

START_UP = {"lockstep": True, "failsafe_ramp_s": 3.0}  # idle (no /clock); an LTR-only value off its default


class _Warnings:
    """The node's logger, its warnings kept (the start-up warning is logged in the constructor)."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self.logger: Any = None

    def warning(self, msg: str, **kw: Any) -> Any:
        self.lines.append(msg)
        return self.logger.warning(msg, **kw)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.logger, name)


@pytest.fixture(scope="module")
def live():
    from altitude_lqg.nodes.controller_ros import AltitudeControllerNode

    args = [a for k, v in START_UP.items() for a in ("-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}")]
    ctx, cctx = rclpy.context.Context(), rclpy.context.Context()
    rclpy.init(context=ctx, args=["test", "--ros-args", *args])
    rclpy.init(context=cctx)
    warnings = _Warnings()
    real = AltitudeControllerNode.get_logger

    def get_logger(self: Any) -> Any:
        warnings.logger = real(self)
        return warnings

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(AltitudeControllerNode, "get_logger", get_logger)
        node = AltitudeControllerNode(context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    client = rclpy.create_node("param_effects_client", context=cctx)
    cexec = SingleThreadedExecutor(context=cctx)
    cexec.add_node(client)
    cli = AsyncParameterClient(client, "altitude_controller")
    try:
        assert cli.wait_for_services(timeout_sec=30.0), "the controller's parameter services did not appear"

        def answered(future: Any, timeout_s: float) -> Any:
            cexec.spin_until_future_complete(future, timeout_sec=timeout_s)
            return future.result() if future.done() else None

        # the first response may be lost before the reply path is matched (Fast DDS): a read that is answered
        assert any(answered(cli.get_parameters(["sensor_source"]), 5.0) for _ in range(6))

        def set_one(name: str, value: Any) -> Any:
            future = cli.set_parameters([Parameter(name, value=value)])
            cexec.spin_until_future_complete(future, timeout_sec=20.0)
            assert future.done(), f"setting {name} timed out"
            return future.result().results[0]

        yield node, set_one, warnings.lines
    finally:
        executor.shutdown()
        cexec.shutdown()
        client.destroy_node()
        node.destroy_node()
        rclpy.shutdown(context=cctx)
        rclpy.shutdown(context=ctx)
        thread.join(timeout=5.0)


def _config_value(est: FusedEstimator, p: params.Param) -> Any:
    """The value of the core field ``p`` sets, in the estimator's configuration."""
    cls, attr = p.field.split(".")
    c = est.config
    holder = c if cls == "EstimatorConfig" else c.sources[p.source].spec if cls == "SensorSpec" else c.sources[p.source]
    v = getattr(holder, attr)
    return list(v) if isinstance(v, tuple) else v


def _copies(est: FusedEstimator, p: params.Param) -> list[Any]:
    """Where the core keeps its own copy of the value (read there, not from the configuration)."""
    s, attr = p.source, p.name.rpartition(".")[2]
    core = est.core
    if attr == "timeout_s":
        return [core.timeout_s[s], est.valid[s].timeout_s]
    if attr == "freeze_samples":
        return [est.valid[s].freeze_samples]
    if attr in ("noise_std_m", "rate_hz"):
        return [getattr(est.model.noise.sources[s], attr), getattr(est.filter.model.noise.sources[s], attr)]
    if p.name in ("gate_sigma", "gate_max_consecutive"):
        return [getattr(core.monitor.settings, p.name)]
    if p.name == "max_climb_rate_mps":
        return [est.flight._traj_limits.climb_rate_mps, est.flight.traj.limits.climb_rate_mps]
    if p.name == "sensor_source":
        return [est.requested]
    if p.name == "source_priority":
        return [list(core.config.source_priority)]
    if p.name == "max_measurement_age_s":
        return [est.model.max_age_ticks * DT]
    return [_config_value(est, p) if core.config is est.config else None]  # read from core.config where used


def test_live_node_applies_or_refuses_every_writable_parameter(live):
    node, set_one, warnings = live
    est = node.estimator
    assert isinstance(est, FusedEstimator)
    # started, with the LTR-only value kept and warned about (naming the estimator), not refused
    assert node._values["failsafe_ramp_s"] == 3.0
    assert [w for w in warnings if "failsafe_ramp_s" in w and "ltr estimator only" in w], warnings
    values = {**EFFECTS, **{n: (v,) for n, v in LTR_ALT.items()}, **{n: (v,) for n, v in NODE_ONLY.items()}}
    applied = refused = 0
    t0 = time.monotonic()
    for p in WRITABLE:
        value = values[p.name][0]
        before = est.config
        res = set_one(p.name, value)
        if "fused" not in p.estimators:
            assert not res.successful and f"{p.name} is read by the ltr estimator only" in res.reason, res.reason
            assert "fused estimator" in res.reason
            assert est.config is before and node._values[p.name] == START_UP.get(p.name, DEFAULTS[p.name])
            refused += 1
            continue
        assert res.successful, (p.name, res.reason)
        applied += 1
        if p.name == "px4_state_timeout_s":  # the node's hold: px4_bridge silent 0.3 s is stale only at 0.1 s
            node._px4_state = (10.0 - 0.3, True, 0.5)
            node._apply_px4_state(10.0)
            assert est.held
            assert set_one(p.name, DEFAULTS[p.name]).successful
            node._apply_px4_state(10.0)
            assert not est.held
            node._px4_state = None
            continue
        want = list(value) if isinstance(value, list) else value
        assert _config_value(est, p) == want, p.name
        assert all(c == pytest.approx(want) if isinstance(want, float) else c == want for c in _copies(est, p)), (
            p.name, _copies(est, p), want)
        assert set_one(p.name, DEFAULTS[p.name]).successful, p.name  # back, so that each is set alone
        assert _config_value(est, p) == DEFAULTS[p.name], p.name
    print(f"\nlive: {applied} applied, {refused} refused in {time.monotonic() - t0:.1f} s")
    assert (applied, refused) == (28, 17)


def test_docs_and_help_name_the_one_estimator_that_reads_a_parameter():
    from pathlib import Path

    doc = (Path(__file__).resolve().parent.parent / "docs" / "nodes.md").read_text()
    block = doc.split("<!-- BEGIN GENERATED controller parameters")[1].split("<!-- END GENERATED controller")[0]
    rows = {line.split("`")[1]: line for line in block.splitlines() if line.startswith("| `")}
    help_lines = "\n".join(params.usage_lines("controller"))
    for p in WRITABLE:
        row = rows[p.name]
        if len(p.estimators) == 1:
            assert f"| {p.estimators[0]}: " in row, row
        else:
            assert "| ltr: " not in row and "| fused: " not in row, row
    for template in ("failsafe_ramp_s", "gate_settle_s", "<s>.input_noise_scale", "<s>.offset_time_constant_s",
                     "<s>.integrate_estimate"):
        assert f"  {template}: ltr: " in help_lines, template
