"""Parameter fuzz on a live controller node process: every set_parameters call is applied or rejected
with a reason, the node never crashes, and it is never left half-configured.

A seeded random sequence of calls (declared and unknown names; right and wrong types; in range, out
of range, NaN, Inf; valid and invalid choices and lists; read-only parameters), single-parameter
``set_parameters`` calls and multi-parameter ``set_parameters_atomically`` calls (ROS semantics:
all or nothing). After every call the test reads back every parameter and compares with its own
model of what the node must hold.
"""

from __future__ import annotations

import itertools
import math
import random
import time

import pytest

from altitude_lqg.core.procs import NodeProcess, command, ros_args, ros_env
from altitude_lqg.plant.sensors import SOURCES

pytestmark = pytest.mark.ros

# rclpy is a hard dependency (requirements.txt): a broken install fails here, it is not skipped
import rclpy  # noqa: E402
from rcl_interfaces.msg import ParameterType  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402

SEED = 20261213
CALLS = 80
_client_ids = itertools.count()


class Client:
    """A parameter client of node ``altitude_controller`` in a context of this test's own."""

    def __init__(self, node_name: str = "altitude_controller") -> None:
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(f"param_fuzzer_{next(_client_ids)}", context=self.context)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.cli = AsyncParameterClient(self.node, node_name)

    def wait(self, timeout_s: float = 60.0) -> bool:
        return self.cli.wait_for_services(timeout_sec=timeout_s)

    def call(self, future, timeout_s: float = 20.0):
        self.executor.spin_until_future_complete(future, timeout_sec=timeout_s)
        return future.result()

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)

    def values(self, names: list[str]) -> dict[str, object]:
        res = self.call(self.cli.get_parameters(names))
        assert res is not None, "get_parameters timed out (node dead?)"
        return {n: Parameter.from_parameter_msg(_named(n, v)).value for n, v in zip(names, res.values, strict=True)}


def _named(name, value):
    from rcl_interfaces.msg import Parameter as ParameterMsg

    return ParameterMsg(name=name, value=value)


def _controller(tmp_path_factory, node_name: str = "altitude_controller", **extra: object):
    log = tmp_path_factory.mktemp("param_fuzz") / "controller.log"
    # lockstep with no simulator: the node idles (no 1 kHz timer), parameters work as in flight
    argv = command("controller", *ros_args({"lockstep": True, "use_sim_time": True, **extra}, node_name=node_name))
    proc = NodeProcess("controller", argv, log, env=ros_env())
    client = Client(node_name)
    try:
        if not client.wait():
            pytest.fail(f"controller parameter services did not appear; log: {proc.last_line()}")
        yield proc, client
    finally:
        client.close()
        proc.stop()


@pytest.fixture(scope="module")
def live_controller(tmp_path_factory):
    yield from _controller(tmp_path_factory)


@pytest.fixture
def live_ltr_controller(tmp_path_factory):
    """The paper's estimator, whose observers are designed for a source's rate (read by it only)."""
    # its own name: the module's fused node is still up
    yield from _controller(tmp_path_factory, "altitude_controller_ltr", estimator="ltr")


def _describe(client: Client) -> dict[str, object]:
    names = list(client.call(client.cli.list_parameters()).result.names)
    descs = client.call(client.cli.describe_parameters(names)).descriptors
    return {d.name: d for d in descs}


def _random_value(rng: random.Random, desc) -> tuple[int, object]:
    """(ParameterType, value) for a parameter with descriptor ``desc``: often valid, often not."""
    t = desc.type
    pick = rng.random()
    if pick < 0.1:  # wrong type
        t2 = rng.choice(
            [
                ParameterType.PARAMETER_BOOL,
                ParameterType.PARAMETER_STRING,
                ParameterType.PARAMETER_INTEGER,
                ParameterType.PARAMETER_DOUBLE,
                ParameterType.PARAMETER_STRING_ARRAY,
            ]
        )
        if t2 != t:
            return t2, _value_of_type(rng, t2)
    if t == ParameterType.PARAMETER_DOUBLE:
        lo, hi = -1e6, 1e6
        if desc.floating_point_range:
            lo, hi = desc.floating_point_range[0].from_value, desc.floating_point_range[0].to_value
        choice = rng.random()
        if choice < 0.65:
            if lo > 0 and hi / lo > 100:
                return t, math.exp(rng.uniform(math.log(lo), math.log(hi)))  # log-uniform over decades
            return t, rng.uniform(lo, hi)
        if choice < 0.75:
            return t, rng.choice([lo, hi])
        if choice < 0.9:
            return t, rng.choice([math.nan, math.inf, -math.inf, 0.0, -0.0, -1.0, 1e300, -1e300])
        return t, rng.choice([lo - 1.0, hi * 2 + 1, -hi])
    if t == ParameterType.PARAMETER_INTEGER:
        lo, hi = -(2**31), 2**31
        if desc.integer_range:
            lo, hi = desc.integer_range[0].from_value, desc.integer_range[0].to_value
        return t, rng.choice([rng.randint(lo, hi), lo, hi, lo - 1, hi + 1, 0, -1, 2**62])
    if t == ParameterType.PARAMETER_STRING:
        return t, rng.choice([*SOURCES, "pose", "odometry", "", "PRESSURE", "lidar", "gps ", "a" * 300, "odom"])
    if t == ParameterType.PARAMETER_STRING_ARRAY:
        return t, _value_of_type(rng, t)
    if t == ParameterType.PARAMETER_BOOL:
        return t, rng.random() < 0.5
    return t, _value_of_type(rng, t)


def _value_of_type(rng: random.Random, t: int) -> object:
    if t == ParameterType.PARAMETER_BOOL:
        return rng.random() < 0.5
    if t == ParameterType.PARAMETER_INTEGER:
        return rng.randint(-5, 5)
    if t == ParameterType.PARAMETER_DOUBLE:
        return rng.choice([0.5, 1.0, math.nan])
    if t == ParameterType.PARAMETER_STRING_ARRAY:
        srcs = list(SOURCES)
        rng.shuffle(srcs)
        return rng.choice([srcs, srcs[: rng.randint(1, 3)], [], ["slam", "slam"], ["slam", "sonar"], ["gps"], [""]])
    return rng.choice(list(SOURCES))


def _param(name: str, t: int, value: object) -> Parameter:
    return Parameter(name, Parameter.Type(t), value)


def _same(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
        return list(a) == list(b)
    return a == b


def test_random_set_parameters_calls_are_applied_or_rejected_whole(live_controller):
    proc, client = live_controller
    rng = random.Random(SEED)
    descs = _describe(client)
    names = sorted(descs)
    writable = [n for n in names if not descs[n].read_only]
    model = client.values(names)
    applied = rejected = atomic_calls = 0
    reasons: dict[str, int] = {}
    t0 = time.monotonic()
    for i in range(CALLS):
        n = 1 if rng.random() < 0.5 else rng.randint(2, 4)
        params = []
        for _ in range(n):
            if rng.random() < 0.08:
                params.append(_param(f"no_such_{rng.randint(0, 9)}", ParameterType.PARAMETER_DOUBLE, 1.0))
                continue
            name = rng.choice(names if rng.random() < 0.15 else writable)  # read-only ones too, less often
            t, v = _random_value(rng, descs[name])
            params.append(_param(name, t, v))
        if n == 1:
            res = client.call(client.cli.set_parameters(params))
            assert res is not None, f"call {i}: no answer; controller alive={proc.alive()}: {proc.last_line()}"
            outcome = [(r.successful, r.reason) for r in res.results]
        else:
            atomic_calls += 1
            res = client.call(client.cli.set_parameters_atomically(params))
            assert res is not None, f"call {i}: no answer; controller alive={proc.alive()}: {proc.last_line()}"
            outcome = [(res.result.successful, res.result.reason)] * n
        assert proc.alive(), f"call {i} {[(p.name, p.value) for p in params]} killed the node: {proc.last_line()}"
        for p, (ok, reason) in zip(params, outcome, strict=True):
            if ok:
                model[p.name] = p.value
            else:
                assert reason.strip(), f"call {i}: {p.name}={p.value!r} rejected without a reason"
        if outcome[0][0]:
            applied += 1
        else:
            rejected += 1
            key = outcome[0][1].split(":")[0][:60]
            reasons[key] = reasons.get(key, 0) + 1
        now = client.values(names)
        for name in names:
            assert _same(now[name], model[name]), (
                f"call {i} {[(p.name, p.value) for p in params]} -> {outcome}: "
                f"{name} is {now[name]!r}, expected {model[name]!r} (half-configured)"
            )
    print(
        f"\nparameter fuzz: {CALLS} calls ({atomic_calls} atomic multi-parameter), {applied} applied, "
        f"{rejected} rejected in {time.monotonic() - t0:.1f} s; rejection reasons: {reasons}"
    )
    assert applied > 10 and rejected > 10  # the draw exercises both paths
    # still alive and still configurable
    res = client.call(client.cli.set_parameters([Parameter("sensor_source", value="slam")]))
    assert res.results[0].successful
    assert proc.alive()


def test_slow_observer_rate_is_designed_or_rejected_and_the_node_stays_up(live_ltr_controller):
    """gps.rate_hz 0.1 (inside the declared range) used to pass the on-set validation and kill the node
    in the post-set callback, because the observer design raised (found by this fuzz; fixed in 04e79a2).
    Since observer_gain computes long sample periods accurately, 0.1 Hz has a stable steady-state gain:
    the call is applied; a rate outside the range is rejected with a reason; the node stays up. (The
    default, fused, estimator does not read gps.rate_hz: refused there, test_param_effects.py.)"""
    proc, client = live_ltr_controller
    # a fresh client: the service's first response may be lost before its reply path is matched (Fast DDS);
    # a read that is answered shows that it is
    assert any(client.call(client.cli.get_parameters(["gps.rate_hz"]), timeout_s=5.0) for _ in range(6))
    res = client.call(client.cli.set_parameters([Parameter("gps.rate_hz", value=0.1)]), timeout_s=20.0)
    assert proc.alive(), f"controller died: {proc.last_line()}"
    assert res is not None and res.results[0].successful, res
    assert client.values(["gps.rate_hz"]) == {"gps.rate_hz": 0.1}
    res = client.call(client.cli.set_parameters([Parameter("gps.rate_hz", value=-1.0)]), timeout_s=20.0)
    assert proc.alive(), f"controller died: {proc.last_line()}"
    assert res is not None and not res.results[0].successful and res.results[0].reason
    assert client.values(["gps.rate_hz"]) == {"gps.rate_hz": 0.1}
