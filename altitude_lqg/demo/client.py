"""One rclpy client that drives a running controller/simulator pair (the nav2 ``BasicNavigator`` pattern).

The demo's pilot, the node tests and the soak script all do the same few things to a running loop:
set parameters, publish setpoints, advance a lockstep simulation to a time and pause it there, and
wait for a diagnostic or a sample. :class:`LoopClient` does them once, waiting on events (message
callbacks, service futures, DDS acknowledgements), never on fixed sleeps:

    client = LoopClient(procs=procs)                 # own Context, spun in a background thread
    client.run_until(3.0)                            # lockstep: the simulator pauses at t = 3 s
    client.publish_setpoint(1.0)                     # acknowledged by the controller before it returns
    client.set_params("altitude_controller", {"sensor_source": "slam"})
    client.wait_for_diagnostic(lambda d: d.values["active_source"] == "slam")
    t, z = client.truth()

Lockstep (``pause_at_s``): the simulator stops before it publishes the samples and the clock of the
pause time t, so the last clock seen is t - dt; whatever is sent while it waits takes effect at tick
t. Before the simulator is released, one parameter round trip to the controller makes sure it has
taken the setpoint (its executor serves subscriptions before services). In real time
``run_until(t)`` waits until the ground truth's stamp passes t.

No node logic here: the client only talks to the nodes' public interface (topics, parameter
services, /diagnostics), so it works against nodes started by ``ros2 run`` or ``procs``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from altitude_lqg.core.node_names import CONTROLLER_NODE as CONTROLLER_NODE
from altitude_lqg.core.node_names import SIMULATOR_NODE as SIMULATOR_NODE

DT_S = 1e-3  # the control period; lockstep pauses hold the clock at t - DT_S


class LoopError(RuntimeError):
    """The loop did not do what was waited for (a timeout, a refused call, a node that exited)."""


@dataclass(frozen=True)
class Diagnostic:
    """One controller status of /diagnostics: stamp [s], level (0 OK, 1 WARN, 2 ERROR), message, key/values."""

    stamp_s: float
    level: int
    message: str
    values: dict[str, str]


def _stamp_s(stamp: Any) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


class LoopClient:
    """rclpy client of one vehicle namespace ('' or '/uav1'); see the module docstring.

    ``clock_topic``: follow the lockstep clock (needed for a clock other than the simulator's, such as
    fake_px4's); None, the default: a lockstep pause is seen in the simulator's diagnostics, which it
    publishes as it pauses. Following /clock is a 1 kHz subscription that competes with the nodes for the
    CPU: the five lockstep flights of test_fused_nodes, two at a time on two cores, took 114.6 s with it and
    81.6 s without. ``record``: keep every ground-truth sample and
    controller_state (tests); False keeps only the latest (long runs). ``procs``: a
    :class:`~altitude_lqg.core.procs.ProcessSet` whose processes must stay alive while waiting.
    ``lockstep``: the simulator runs on ``pause_at_s``; False: real time. ``latched_setpoint``: the
    setpoint publisher is transient-local (a recorder that subscribes later still gets the last one).
    ``signal_handlers``: let rclpy install its SIGINT handler (False: the caller handles signals).
    """

    def __init__(
        self,
        ns: str = "",
        *,
        name: str = "loop_client",
        clock_topic: str | None = None,
        record: bool = True,
        lockstep: bool = True,
        procs: Any = None,
        depth: int = 1000,
        latched_setpoint: bool = False,
        signal_handlers: bool = True,
    ) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64, Float64MultiArray

        self.ns = ns.rstrip("/")
        self.lockstep = lockstep
        self.procs = procs
        self.record = record
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, signal_handler_options=None if signal_handlers else SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, namespace=self.ns or "/", context=self.ctx)
        self._cond = threading.Condition()
        self.lock = self._cond  # hold it to read the records below consistently
        self.clock_s = -1.0  # latest /clock [s]
        self.truth_s = -1.0  # latest ground-truth stamp [s]
        self.gt: list[tuple[float, float, float]] = []  # (stamp s, z m, v m/s)
        self.state: list[tuple[float, tuple[float, ...]]] = []  # (time at arrival [s], controller_state data)
        self.diag: list[Diagnostic] = []  # controller statuses (all if record, else the latest)
        self.sim_diag: dict[str, str] = {}  # the simulator's latest status values
        qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        p = self.ns + "/"
        self._truth_sub = self.node.create_subscription(Odometry, p + "ground_truth", self._on_truth, qos)
        self.node.create_subscription(Float64MultiArray, p + "controller_state", self._on_state, qos)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        if clock_topic:
            clock_q = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
            self.node.create_subscription(Clock, clock_topic, self._on_clock, clock_q)
        self._has_clock = bool(clock_topic)
        setpoint_qos = qos
        if latched_setpoint:
            setpoint_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.setpoint_pub = self.node.create_publisher(Float64, p + "altitude_setpoint", setpoint_qos)
        self._float64 = Float64
        self._services: dict[tuple[str, str], Any] = {}
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name=f"{name}-spin", daemon=True)
        self._thread.start()

    # -- callbacks (executor thread) ----------------------------------------------------------

    def _spin(self) -> None:
        while self.ctx.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # the context is shut down under us by close()
                break

    def _notify(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def _on_truth(self, m: Any) -> None:
        t = _stamp_s(m.header.stamp)
        with self._cond:
            self.truth_s = max(self.truth_s, t)
            row = (t, m.pose.pose.position.z, m.twist.twist.linear.z)
            if self.record:
                self.gt.append(row)
            else:
                self.gt[:] = [row]
            self._cond.notify_all()

    def _on_state(self, m: Any) -> None:
        with self._cond:
            # controller_state has no stamp: the latest clock (or ground-truth stamp, 100 Hz) at its arrival
            row = (self.clock_s if self._has_clock else self.truth_s, tuple(m.data))
            if self.record:
                self.state.append(row)
            else:
                self.state[:] = [row]
            self._cond.notify_all()

    def _on_diag(self, m: Any) -> None:
        with self._cond:
            for s in m.status:
                values = {kv.key: kv.value for kv in s.values}
                if s.name.startswith(f"{self.ns}/{CONTROLLER_NODE}"):
                    level = s.level if isinstance(s.level, int) else ord(s.level)
                    d = Diagnostic(_stamp_s(m.header.stamp), level, s.message, values)
                    if self.record:
                        self.diag.append(d)
                    else:
                        self.diag[:] = [d]
                elif s.name.startswith(f"{self.ns}/{SIMULATOR_NODE}"):
                    self.sim_diag = values
            self._cond.notify_all()

    def _on_clock(self, m: Any) -> None:
        with self._cond:
            self.clock_s = _stamp_s(m.clock)
            self._cond.notify_all()

    # -- waiting ------------------------------------------------------------------------------

    def _check_alive(self) -> None:
        dead = self.procs.dead() if self.procs is not None else []
        if dead:
            p = dead[0]
            raise LoopError(f"{p.name} exited (status {p.returncode}): {p.last_line()}")

    def wait_until(self, ready: Callable[[], bool], what: str, timeout_s: float = 30.0) -> None:
        """Block until ``ready()`` (evaluated under the client's lock at every callback), or raise
        LoopError naming ``what`` after ``timeout_s`` or when a watched process exits."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not ready():
                self._check_alive()
                left = deadline - time.monotonic()
                if left <= 0:
                    raise LoopError(f"{what} after {timeout_s:.0f} s")
                self._cond.wait(timeout=min(left, 0.2))  # wakes on every callback; 0.2 s for dead processes

    def _future(self, future: Any, what: str, timeout_s: float) -> Any:
        future.add_done_callback(lambda _f: self._notify())
        self.wait_until(future.done, f"no answer from {what}", timeout_s)
        return future.result()

    def _service(self, node: str, kind: str) -> Any:
        from rcl_interfaces.srv import GetParameters, SetParameters

        key = (node, kind)
        if key not in self._services:
            srv = SetParameters if kind == "set" else GetParameters
            self._services[key] = self.node.create_client(srv, f"{self.ns}/{node}/{kind}_parameters")
        return self._services[key]

    def wait_for_service(self, node: str, timeout_s: float = 60.0) -> None:
        """The node's parameter services answer (it is up)."""
        for kind in ("set", "get"):
            client = self._service(node, kind)
            deadline = time.monotonic() + timeout_s
            while not client.wait_for_service(timeout_sec=0.2):  # graph event inside rclpy
                self._check_alive()
                if time.monotonic() > deadline:
                    raise LoopError(f"no parameter service on {self.ns}/{node} after {timeout_s:.0f} s")

    # -- actions ------------------------------------------------------------------------------

    def set_params(self, node: str, values: Mapping[str, object], timeout_s: float = 30.0) -> list[tuple[bool, str]]:
        """SetParameters on ``node`` (name relative to the namespace), as ``ros2 param set`` does;
        [(successful, reason)] per value, in order."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        self.wait_for_service(node, timeout_s)
        req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
        result = self._future(self._service(node, "set").call_async(req), f"{self.ns}/{node}", timeout_s)
        return [(r.successful, r.reason) for r in result.results]

    def get_params(self, node: str, names: Sequence[str], timeout_s: float = 30.0) -> list[object]:
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        self.wait_for_service(node, timeout_s)
        req = GetParameters.Request(names=list(names))
        result = self._future(self._service(node, "get").call_async(req), f"{self.ns}/{node}", timeout_s)
        return [parameter_value_to_python(v) for v in result.values]

    def sync(self, node: str = CONTROLLER_NODE, timeout_s: float = 30.0) -> None:
        """One parameter round trip: every message sent to ``node`` before it has been taken."""
        self.get_params(node, ["use_sim_time"], timeout_s)

    def publish_setpoint(self, value: float, timeout_s: float = 30.0) -> None:
        """Publish altitude_setpoint once the controller subscribes, and wait for its acknowledgement."""
        from rclpy.duration import Duration

        self.wait_until(lambda: self.setpoint_pub.get_subscription_count() > 0,
                        "the controller never subscribed altitude_setpoint", timeout_s)
        self.setpoint_pub.publish(self._float64(data=float(value)))
        if not self.setpoint_pub.wait_for_all_acked(Duration(seconds=timeout_s)):
            raise LoopError(f"setpoint {value:g} not acknowledged within {timeout_s:.0f} s")

    def paused_at(self, t_s: float) -> bool:
        """Lockstep: the simulator holds at t_s (seen on /clock, else in its diagnostics)."""
        if self._has_clock:
            return self.clock_s >= t_s - DT_S - 1e-6
        return self.sim_diag.get("paused") == "True" and abs(float(self.sim_diag.get("sim_time_s", -1)) - t_s) < 5e-4

    def run_until(self, t_s: float, timeout_s: float | None = None) -> None:
        """Lockstep: release the simulator up to ``t_s`` and wait until it pauses there; real time:
        wait until the ground truth's stamp passes ``t_s``."""
        timeout_s = 60.0 + 5.0 * t_s if timeout_s is None else timeout_s
        if not self.lockstep:
            self.wait_until(lambda: self.truth_s >= t_s, f"simulated time stuck at {self.truth_s:.3f} s", timeout_s)
            return
        self.sync()  # what the controller was sent is taken before the clock goes on
        # and the ground truth reaches this client: samples published before its subscription matched are
        # lost (a second vehicle's observer, discovered late on a loaded machine, once saw none of 0-1 s)
        self.wait_until(lambda: self.truth_publishers() > 0, "no ground-truth publisher matched", timeout_s)
        with self._cond:
            self.sim_diag = {}  # a pause seen before this call is not this one
        ok = self.set_params(SIMULATOR_NODE, {"pause_at_s": float(t_s)})
        if not ok[0][0]:
            raise LoopError(f"the simulator refused pause_at_s = {t_s:g}: {ok[0][1]}")
        self.wait_until(
            lambda: self.paused_at(t_s), f"the simulation did not reach t = {t_s:g} s (at {self.clock_s:.3f} s)",
            timeout_s,
        )

    def wait_for_diagnostic(
        self, pred: Callable[[Diagnostic], bool], timeout_s: float = 30.0, what: str = "diagnostics condition not met"
    ) -> Diagnostic:
        """The latest controller diagnostic that satisfies ``pred`` (waiting for one to arrive)."""
        found: list[Diagnostic] = []

        def ready() -> bool:
            hit = next((d for d in reversed(self.diag) if pred(d)), None)
            if hit is not None:
                found.append(hit)
            return hit is not None

        try:
            self.wait_until(ready, what, timeout_s)
        except LoopError as exc:
            last = self.diag[-1] if self.diag else None
            raise LoopError(f"{exc}; last: {last}") from None
        return found[0]

    def truth_publishers(self) -> int:
        """Publishers matched to the ground-truth subscription (the simulator is up)."""
        return self._truth_sub.get_publisher_count()

    # -- data ---------------------------------------------------------------------------------

    def truth(self) -> tuple[np.ndarray, np.ndarray]:
        """Ground truth: stamps [s] and z [m]."""
        with self._cond:
            a = np.array(self.gt).reshape(-1, 3)
        return a[:, 0], a[:, 1]

    def states(self) -> tuple[np.ndarray, np.ndarray]:
        """controller_state rows: time at arrival [s] (k,) (latest /clock, else ground-truth stamp) and data (k, 8)."""
        with self._cond:
            rows = [(t, *d) for t, d in self.state]
        a = np.array(rows)
        return a[:, 0], a[:, 1:]

    def close(self) -> None:
        self.ctx.try_shutdown()
        self._thread.join(timeout=5)
        try:
            self.node.destroy_node()
        except Exception:  # already gone with the context
            pass
