"""The parameter spec (altitude_lqg/config/params.py) is the one definition: generated files, running nodes and
the core's own checks agree with it.

ROS-free: config/*.yaml and docs/nodes.md are what the generator writes; parameters that set one core
field have one rule; ``AltitudeEstimator.reconfigure`` applies only what changed.
Live (a controller and a simulator process, idle in lockstep): the declared names, defaults,
read-only flags and ranges are the spec's, and each writable numeric parameter set just inside and
just outside its range gets the same verdict from the node as from the core
(``EstimatorConfig``/``SourceSettings``/``SensorSpec``, and the estimator built from them).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from altitude_lqg.config import params
from altitude_lqg.core.errors import UserError
from altitude_lqg.core.paths import config_file
from altitude_lqg.core.procs import NodeProcess, command, ros_args, ros_env
from altitude_lqg.estimators.ltr import AltitudeEstimator, EstimatorConfig, SourceSettings, default_sources
from altitude_lqg.nodes.controller_config import config_from
from altitude_lqg.plant.model import PlantParams
from altitude_lqg.plant.sensors import DEFAULT_SENSORS, SOURCES, SensorSpec
from altitude_lqg.synthesis.design import design

ROOT = Path(__file__).resolve().parent.parent
GAINS = design(PlantParams(), rate_hz=1000.0)


@pytest.mark.smoke
def test_generated_files_are_up_to_date():
    for path, text in params.generated_files(ROOT).items():
        assert path.read_text() == text, f"{path} is out of date: python -m altitude_lqg.config.params --write"


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        out.update(_flatten(v, f"{prefix}{k}.") if isinstance(v, dict) else {prefix + k: v})
    return out


@pytest.mark.parametrize("node, name", [("controller", "controller.yaml"), ("simulator", "simulator.yaml")])
def test_config_yaml_reads_back_as_the_spec_defaults(node, name):
    listed = _flatten(yaml.safe_load(config_file(name).read_text())["/**"]["ros__parameters"])
    spec = params.defaults(node)
    assert list(listed) == list(spec)
    for key, default in spec.items():
        # ROS rejects a value of another type (an int for a double parameter), so the types must match too
        assert type(listed[key]) is type(default), (key, listed[key], default)
        assert listed[key] == default, key


def test_parameters_that_set_one_core_field_have_one_rule():
    by_field: dict[str, set] = {}
    for table in params.NODES.values():
        for p in table:
            if p.field:
                by_field.setdefault(p.field, set()).add((p.lo, p.hi, p.choices))
    assert by_field, "no parameter names a core field"
    assert {f: r for f, r in by_field.items() if len(r) > 1} == {}
    # every named field exists on its class
    from altitude_lqg.estimators.fused import FusedSettings
    from altitude_lqg.flight.controller import FlightLimits
    from altitude_lqg.flight.trajectory import TrajectoryLimits

    classes = {
        "EstimatorConfig": EstimatorConfig,
        "SourceSettings": SourceSettings,
        "SensorSpec": SensorSpec,
        "FusedSettings": FusedSettings,
        "TrajectoryLimits": TrajectoryLimits,
        "FlightLimits": FlightLimits,
    }
    from altitude_lqg.estimation.disturbance_adaptation import AdaptationSettings
    from altitude_lqg.estimation.fusion_filter import SCHEDULE_CLASSES, ForceModel

    classes["AdaptationSettings"] = AdaptationSettings
    for f in by_field:
        cls, attr = f.split(".", 1)
        if cls == "ForceModel":  # ForceModel.<class or "fast">.<field>
            group, attr = attr.split(".")
            assert group in (*SCHEDULE_CLASSES, "fast") and attr in ForceModel.__dataclass_fields__, f
        elif cls == "PositionWeight":
            assert attr in SCHEDULE_CLASSES, f
        else:
            assert attr in classes[cls].__dataclass_fields__, f


def test_gate_sigma_has_one_rule_node_and_core():
    p = params.by_name("controller")["gate_sigma"]
    assert (p.lo, p.hi) == (1.0, 1000.0)
    EstimatorConfig(gate_sigma=1.0)
    with pytest.raises(UserError, match="gate_sigma"):
        EstimatorConfig(gate_sigma=0.5)  # the core accepted anything > 0 before


# -- reconfigure -----------------------------------------------------------------------------------


def test_reconfigure_applies_only_what_changed():
    est = AltitudeEstimator(GAINS, EstimatorConfig())
    gains_before = {n: s.gain for n, s in est.sources.items()}
    assert est.reconfigure(est.config) == []
    gps = est.config.sources["gps"]
    new = replace(
        est.config,
        sensor_source="slam",
        gate_sigma=8.0,
        max_altitude_m=50.0,
        sources={**est.config.sources, "gps": replace(gps, spec=replace(gps.spec, noise_std_m=2.0), timeout_s=2.0)},
    )
    changed = est.reconfigure(new)
    expected = ["sensor_source", "gate_sigma", "max_altitude_m", "gps.noise_std_m", "gps.timeout_s"]
    assert sorted(changed) == sorted(expected)
    assert est.config is new and est.config.sensor_source == "slam" and est.requested == "slam"
    assert est.sources["gps"].gain is not gains_before["gps"]  # recomputed for the new noise
    assert est.sources["gps"].gain.innovation_std_m > gains_before["gps"].innovation_std_m
    for n in ("pressure", "slam"):
        assert est.sources[n].gain is gains_before[n]  # untouched
    # a timeout alone does not redesign the observer
    g = est.sources["gps"].gain
    slower = {**new.sources, "gps": replace(new.sources["gps"], timeout_s=3.0)}
    assert est.reconfigure(replace(new, sources=slower)) == ["gps.timeout_s"]
    assert est.sources["gps"].gain is g


def test_reconfigure_reclamps_the_setpoint_and_refuses_start_up_only_fields():
    est = AltitudeEstimator(GAINS, EstimatorConfig())
    assert est.set_setpoint(80.0) is None
    est.reconfigure(replace(est.config, max_altitude_m=20.0))
    assert est.setpoint_m == 20.0
    with pytest.raises(UserError, match="u_max"):
        est.reconfigure(replace(est.config, u_max=0.9))


def test_request_source_is_reflected_in_the_config():
    est = AltitudeEstimator(GAINS, EstimatorConfig())
    est.request_source("gps")
    assert est.config.sensor_source == "gps" == est.requested
    with pytest.raises(UserError, match="sonar"):
        est.request_source("sonar")
    assert est.config.sensor_source == "gps"


# -- live nodes --------------------------------------------------------------------------------------

import rclpy  # noqa: E402  (a hard dependency: a broken install must fail, not skip)
from rcl_interfaces.msg import ParameterType  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402

_ids = itertools.count()
NODE_NAMES = {"controller": "altitude_controller", "simulator": "plant_simulator"}
EXECUTABLES = {"controller": "controller", "simulator": "plant_simulator"}
OVERRIDES = {"lockstep": True}
ROS_OWN = ("use_sim_time", "start_type_description_service", "qos_overrides.")
DEFAULT_ESTIMATOR = params.defaults("controller")["estimator"]


class Client:
    def __init__(self, node_name: str) -> None:
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(f"param_spec_test_{next(_ids)}", context=self.context)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.cli = AsyncParameterClient(self.node, node_name)

    def call(self, future, timeout_s: float = 60.0):
        self.executor.spin_until_future_complete(future, timeout_sec=timeout_s)
        assert future.done(), "parameter service call timed out"
        return future.result()

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture(scope="module", params=["controller", "simulator"])
def live(request, tmp_path_factory):
    which = request.param
    log = tmp_path_factory.mktemp(f"params_{which}") / "node.log"
    # lockstep with no partner: the node idles, its parameters work as in flight
    argv = command(EXECUTABLES[which], *ros_args(OVERRIDES))
    proc = NodeProcess(which, argv, log, env=ros_env())
    client = Client(NODE_NAMES[which])
    try:
        if not client.cli.wait_for_services(timeout_sec=60.0):
            pytest.fail(f"{which}: parameter services did not appear; log: {proc.last_line()}")
        yield which, proc, client
    finally:
        client.close()
        proc.stop()


def _ours(name: str) -> bool:
    return not name.startswith(ROS_OWN)


def test_running_node_declares_the_spec(live):
    which, _proc, client = live
    names = sorted(n for n in client.call(client.cli.list_parameters()).result.names if _ours(n))
    spec = params.by_name(which)
    assert names == sorted(spec)
    descs = {d.name: d for d in client.call(client.cli.describe_parameters(names)).descriptors}
    values = client.call(client.cli.get_parameters(names)).values
    for name, v in zip(names, values, strict=True):
        p = spec[name]
        value = Parameter.from_parameter_msg(_msg(name, v)).value
        default = OVERRIDES.get(name, p.default)
        assert (list(value) if isinstance(value, (list, tuple)) or type(value).__name__ == "array" else value) == (
            default
        ), name
        d = descs[name]
        assert d.read_only == p.read_only, name
        if p.lo is None:
            assert not d.floating_point_range and not d.integer_range, name
        else:
            rng = (d.integer_range if p.integer else d.floating_point_range)[0]
            assert (rng.from_value, rng.to_value) == (p.lo, p.hi), name
        if p.choices:
            assert all(c in d.description for c in p.choices), name


def _msg(name, value):
    from rcl_interfaces.msg import Parameter as ParameterMsg

    return ParameterMsg(name=name, value=value)


def _probe_values(p: params.Param) -> list[tuple[str, float | int]]:
    """(label, value): the range ends (inside) and just beyond them (outside, beyond rclpy's 1e-6 tolerance)."""
    assert p.lo is not None and p.hi is not None
    if p.integer:
        return [("lo", int(p.lo)), ("hi", int(p.hi)), ("below", int(p.lo) - 1), ("above", int(p.hi) + 1)]
    below = p.lo - max(abs(p.lo) * 1e-5, 1e-9) if p.lo != 0 else -1e-9
    above = p.hi + max(abs(p.hi) * 1e-5, 1e-9)
    return [("lo", float(p.lo)), ("hi", float(p.hi)), ("below", below), ("above", above)]


def _core_accepts(which: str, p: params.Param, value: float | int) -> bool:
    """The core's verdict on ``value`` for the field ``p`` sets (all other settings at their defaults)."""
    cls, attr = p.field.split(".")
    try:
        if which == "simulator":
            replace(DEFAULT_SENSORS[p.source], **{attr: value})
            return True
        values = {**params.defaults("controller"), p.name: value}
        if cls == "SensorSpec":
            replace(DEFAULT_SENSORS[p.source], **{attr: value})
        elif cls == "SourceSettings":
            replace(default_sources()[p.source], **{attr: value})
        else:
            EstimatorConfig(**{attr: value})
        AltitudeEstimator(GAINS, config_from(values))  # the estimator the node would fly
        return True
    except UserError:
        return False


def test_numeric_parameters_get_the_same_verdict_from_node_and_core(live):
    which, proc, client = live
    probed = [p for p in params.node_params(which) if p.field and p.numeric and not p.read_only]
    assert len(probed) >= (15 if which == "simulator" else 30)
    mismatches, rejected_outside = [], 0
    for p in probed:
        t = ParameterType.PARAMETER_INTEGER if p.integer else ParameterType.PARAMETER_DOUBLE
        probes = _probe_values(p)
        request = []
        for _, v in probes:  # each value, then the default back (set_parameters takes them one by one)
            request += [Parameter(p.name, Parameter.Type(t), v), Parameter(p.name, Parameter.Type(t), p.default)]
        results = client.call(client.cli.set_parameters(request)).results
        assert proc.alive(), f"{p.name} killed the node: {proc.last_line()}"
        for (label, v), res, back in zip(probes, results[0::2], results[1::2], strict=True):
            assert back.successful, (p.name, "restoring the default failed", back.reason)
            core = _core_accepts(which, p, v)
            if which == "controller" and params.refusal(DEFAULT_ESTIMATOR, p.name, v, p.default) is not None:
                # read by the LTR estimator only: refused under the default (inside its range: with a reason naming
                # the estimator; outside: by ROS's range check first)
                assert not res.successful, (p.name, label)
                assert label not in ("lo", "hi") or "ltr estimator" in res.reason, (p.name, label, res.reason)
                core = False
            if res.successful != core:
                mismatches.append((p.name, label, v, res.successful, res.reason, core))
            if label in ("below", "above"):
                assert not res.successful and res.reason, (p.name, label, v)
                rejected_outside += 1
    print(f"\n{which}: {len(probed)} numeric parameters probed, {rejected_outside} outside values rejected")
    assert mismatches == []


def test_spec_covers_every_core_field_the_nodes_set():
    # SourceSettings / SensorSpec fields a node sets, per source, exist in both expansions
    for which in params.NODES:
        for p in params.node_params(which):
            if p.field.startswith(("SensorSpec.", "SourceSettings.")):
                assert p.source in SOURCES, p.name
    assert not math.isnan(params.by_name("controller")["gate_sigma"].default)


def test_help_comes_from_the_spec_without_importing_rclpy_or_scipy():
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from altitude_lqg.nodes import controller_node, simulator_node\n"
        "assert controller_node.main(['--help']) == 0 and simulator_node.main(['--help']) == 0\n"
        "heavy = sorted(m for m in ('rclpy', 'scipy') if m in sys.modules)\n"
        "print('HEAVY', heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "HEAVY []" in out.stdout
    for p in params.node_params("controller") + params.node_params("simulator"):
        if "." not in p.name or not p.source:
            assert f"  {p.name}:" in out.stdout, p.name
    assert "  <s>.timeout_s:" in out.stdout and "  <s>.latency_s:" in out.stdout
