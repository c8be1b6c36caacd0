"""One estimator interface: both complete estimators satisfy ``estimators.interface.Estimator``, one driver flies
either without asking which, ``make_estimator`` is the one switch, and the controller node never branches on
the estimator's name; the batch path (FusedCore of n vehicles) satisfies ``BatchEstimator``."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from altitude_lqg.core.errors import UserError
from altitude_lqg.estimators.factory import ESTIMATORS, KINDS, design_weights, make_estimator
from altitude_lqg.estimators.fused import FusedCore, FusedEstimator, FusedSettings
from altitude_lqg.estimators.interface import BatchEstimator, Estimator
from altitude_lqg.estimators.ltr import AltitudeEstimator, EstimatorConfig
from altitude_lqg.plant.model import NonlinearPlant, load_plant
from altitude_lqg.plant.sensors import DEFAULT_SENSORS, AltitudeSensorModel
from altitude_lqg.synthesis.design import design

NODE = Path(__file__).resolve().parent.parent / "altitude_lqg" / "nodes" / "controller_ros.py"
BOX = load_plant()
DT = 1e-3


@pytest.fixture(scope="module", params=ESTIMATORS)
def name(request) -> str:
    return request.param


@pytest.fixture(scope="module")
def gains_of():
    cache = {}

    def get(name: str):
        if name not in cache:
            weights = design_weights(name)
            cache[name] = design(BOX.nominal, weights) if weights else design(BOX.nominal)
        return cache[name]

    return get


def fly(est: Estimator, seconds: float, setpoint: float, seed: int = 0) -> dict[str, list[float]]:
    """The same driver for every estimator: barometer and SLAM samples (and GPS velocity where fused), a
    setpoint, a reconfiguration half-way, diagnostics and state read as the node reads them."""
    plant = NonlinearPlant([BOX.nominal], DT)
    rng = np.random.default_rng(seed)
    sensors = {s: AltitudeSensorModel(DEFAULT_SENSORS[s], 1, rng, DT) for s in ("pressure", "slam")}
    log: dict[str, list[float]] = {"z": [], "u": [], "z_hat": []}
    t = 0.0
    est.set_setpoint(setpoint)
    for k in range(round(seconds / DT)):
        for s, sens in sensors.items():
            y = sens.step(t, plant.state[:, 0], plant.state[:, 1])
            if y is not None:
                stamp = max(t - sens.spec.latency_s, 1e-9)
                assert est.submit(s, float(y[0]), stamp, t) is None
                if est.fuses_velocity(s):
                    est.submit_velocity(s, 0.0, stamp, t)
        if k == round(seconds / DT) // 2:
            changed = est.reconfigure(est.config.with_(gate_sigma=est.config.gate_sigma + 1.0))
            assert changed == ["gate_sigma"]
        u = est.tick(t)
        assert math.isfinite(u) and est.config.u_min <= u <= est.config.u_max
        plant.step(np.array([u]))
        z_hat = est.state()[0]
        log["z"].append(float(plant.state[0, 0]))
        log["u"].append(u)
        log["z_hat"].append(z_hat)
        t += DT
    diag = est.diagnostics(t)
    assert diag["requested_source"] == est.requested and diag["z_hat_m"] == est.state()[0]
    assert len(est.state()) == 4 and len(est.estimate_variances()) == 2
    return log


def test_both_estimators_are_instances_of_the_protocol(gains_of) -> None:
    fused = FusedEstimator(gains_of("fused"))
    ltr = AltitudeEstimator(gains_of("ltr"))
    assert isinstance(fused, Estimator) and isinstance(ltr, Estimator)
    assert isinstance(make_estimator("fused", gains_of("fused")), FusedEstimator)
    assert isinstance(make_estimator("ltr", gains_of("ltr")), AltitudeEstimator)


def test_the_batch_path_satisfies_the_batch_protocol(gains_of) -> None:
    core = FusedCore(gains_of("fused"), EstimatorConfig(), FusedSettings(), n=8)
    assert isinstance(core, BatchEstimator)
    u = core.step(0.0, 1.0)
    assert u.shape == (8,)


def test_one_driver_flies_both_without_branching(name: str, gains_of) -> None:
    """From the ground to 2 m on SLAM and the barometer (the fused settings: read by the fused estimator only)."""
    est = make_estimator(name, gains_of(name), EstimatorConfig(sensor_source="slam"), FusedSettings)
    log = fly(est, 6.0, 2.0)
    z = np.array(log["z"])
    assert abs(z[-500:].mean() - 2.0) < 0.1, (name, z[-500:].mean())
    assert np.all(np.isfinite(log["z_hat"]))


def test_the_ltr_estimator_ignores_velocity_and_checks_observers(gains_of) -> None:
    est = AltitudeEstimator(gains_of("ltr"))
    assert not est.fuses_velocity("gps") and est.submit_velocity("gps", 0.3, 1.0, 1.0) == "ignored"
    est.check_reconfigure(est.config)  # unchanged: nothing to design
    fused = FusedEstimator(gains_of("fused"))
    fused.check_reconfigure(fused.config)


def test_the_factory_refuses_an_unknown_estimator_in_one_line(gains_of) -> None:
    with pytest.raises(UserError) as err:
        make_estimator("kalman", gains_of("ltr"))
    assert "\n" not in str(err.value) and "kalman" in str(err.value) and "fused, ltr" in str(err.value)
    with pytest.raises(UserError):
        design_weights("kalman")


def _mentions_estimator_choice(node: ast.AST) -> bool:
    """A test that asks which estimator flies: a comparison with an estimator's name, an isinstance or hasattr
    check, or one on an estimator class or its ``kind``."""
    for sub in ast.walk(node):
        if isinstance(sub, ast.Constant) and sub.value in ESTIMATORS:
            return True
        if isinstance(sub, ast.Call) and isinstance(sub.func, ast.Name) and sub.func.id in ("isinstance", "hasattr"):
            return "estimator" in ast.unparse(sub).lower() or "Estimator" in ast.unparse(sub)
        if isinstance(sub, ast.Name) and sub.id in ("FusedEstimator", "AltitudeEstimator"):
            return True
        if isinstance(sub, ast.Attribute) and sub.attr in ("kind", "fused"):
            return True
    return False


def test_the_controller_node_has_no_branch_on_the_estimator() -> None:
    tree = ast.parse(NODE.read_text())
    branches = [n for n in ast.walk(tree) if isinstance(n, (ast.If, ast.IfExp, ast.While, ast.Match, ast.BoolOp))]
    tests = [n.subject if isinstance(n, ast.Match) else n if isinstance(n, ast.BoolOp) else n.test for n in branches]
    found = [ast.unparse(t) for t in tests if _mentions_estimator_choice(t)]
    assert not found, f"controller_ros.py branches on the estimator: {found}"
    # nor keeps the answer for later (``fused = v["estimator"] == "fused"``, then ``if fused``)
    compares = [ast.unparse(n) for n in ast.walk(tree) if isinstance(n, ast.Compare) and _mentions_estimator_choice(n)]
    assert not compares, f"controller_ros.py compares with an estimator: {compares}"
    # nor names a concrete estimator at all: it holds the Protocol only
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)} | {
        a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) for a in n.names}
    assert not names & {"FusedEstimator", "AltitudeEstimator"}
    assert "Estimator" in names and "make_estimator" in names


def test_the_factory_builds_every_estimator_the_parameter_offers() -> None:
    assert tuple(KINDS) == ESTIMATORS
