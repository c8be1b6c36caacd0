"""Multi-process closed-loop harness: node processes (via altitude_lqg.procs) and an rclpy observer.

The observer is an rclpy node in the test process, in a Context of its own, spun in a background
thread: it records ground truth, controller state, diagnostics and /clock, publishes setpoints and
calls the nodes' parameter services (SetParameters, as `ros2 param set` does). Lockstep runs are
advanced with the simulator's ``pause_at_s`` parameter, so that setpoints and source switches take
effect at exact simulated times whatever the machine load.
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from altitude_lqg.paths import config_file
from altitude_lqg.procs import NodeProcess, ProcessSet, ros_args

CTL_MODULE = "altitude_lqg.nodes.controller_node"
SIM_MODULE = "altitude_lqg.nodes.simulator_node"
DT = 1e-3


def node_argv(
    module: str,
    params: dict[str, object],
    ns: str | None = None,
    remap: dict[str, str] | None = None,
    params_file: Path | None = None,
) -> list[str]:
    rm = dict(remap or {})
    if ns:
        rm["__ns"] = ns
    return [sys.executable, "-m", module, *ros_args(params=params, params_file=params_file, remap=rm)]


@dataclass
class Record:
    gt: list[tuple[float, float, float]] = field(default_factory=list)  # t, z, v
    state: list[tuple[float, tuple[float, ...]]] = field(default_factory=list)
    diag: list[tuple[float, int, str, dict[str, str]]] = field(default_factory=list)
    clock: float = -1.0


class Observer:
    """rclpy test node for one vehicle namespace ('' or '/uav1')."""

    def __init__(self, ns: str = "", clock_topic: str = "/clock") -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64, Float64MultiArray

        from altitude_lqg.nodes.common import reliable_qos, stamp_to_s

        self.ns = ns.rstrip("/")
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("test_observer", namespace=self.ns or "/", context=self.ctx)
        self.rec = Record()
        self._lock = threading.Lock()
        qos = reliable_qos(1000)
        p = self.ns + "/"

        def on_gt(m: Odometry) -> None:
            with self._lock:
                self.rec.gt.append((stamp_to_s(m.header.stamp), m.pose.pose.position.z, m.twist.twist.linear.z))

        def on_state(m: Float64MultiArray) -> None:
            with self._lock:
                self.rec.state.append((self.rec.clock, tuple(m.data)))

        def on_diag(m: DiagnosticArray) -> None:
            for s in m.status:
                if s.name.startswith(f"{self.ns}/altitude_controller"):
                    with self._lock:
                        level = s.level if isinstance(s.level, int) else ord(s.level)
                        self.rec.diag.append(
                            (stamp_to_s(m.header.stamp), level, s.message, {kv.key: kv.value for kv in s.values})
                        )

        def on_clock(m: Clock) -> None:
            self.rec.clock = stamp_to_s(m.clock)

        self.node.create_subscription(Odometry, p + "ground_truth", on_gt, qos)
        self.node.create_subscription(Float64MultiArray, p + "controller_state", on_state, qos)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, qos)
        self.node.create_subscription(Clock, clock_topic, on_clock, reliable_qos(10))
        self.setpoint_pub = self.node.create_publisher(Float64, p + "altitude_setpoint", qos)
        self._Float64 = Float64
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self.ctx.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # the context is shut down under us at close()
                break

    def close(self) -> None:
        self.ctx.try_shutdown()
        self._thread.join(timeout=5)
        try:
            self.node.destroy_node()
        except Exception:
            pass

    # -- actions ----------------------------------------------------------------------------

    def set_params(self, node: str, values: dict[str, Any], timeout_s: float = 30.0) -> list[tuple[bool, str]]:
        """SetParameters on ``node`` (name relative to the namespace); [(successful, reason)] per value."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        client = self.node.create_client(SetParameters, f"{self.ns}/{node}/set_parameters")
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                raise AssertionError(f"no parameter service for {self.ns}/{node}")
            req = SetParameters.Request(
                parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
            )
            fut = client.call_async(req)
            deadline = time.monotonic() + timeout_s
            while not fut.done():
                if time.monotonic() > deadline:
                    raise AssertionError(f"set_parameters on {node} timed out")
                time.sleep(0.01)
            return [(r.successful, r.reason) for r in fut.result().results]
        finally:
            self.node.destroy_client(client)

    def publish_setpoint(self, value: float, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.setpoint_pub.get_subscription_count() < 1:
            if time.monotonic() > deadline:
                raise AssertionError("the controller never subscribed altitude_setpoint")
            time.sleep(0.05)
        self.setpoint_pub.publish(self._Float64(data=float(value)))
        time.sleep(0.3)  # delivery on loopback takes well under a millisecond; the run is paused meanwhile

    def wait_clock(self, t_s: float, procs: ProcessSet, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while self.rec.clock < t_s - 1e-6:
            dead = procs.dead()
            if dead:
                raise AssertionError(f"{dead[0].name} exited: {dead[0].last_line()}\n{logs(procs)}")
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"simulated time stuck at {self.rec.clock:.3f} s (waiting for {t_s} s)\n{logs(procs)}"
                )
            time.sleep(0.02)

    def run_to(self, t_s: float, procs: ProcessSet, sim: str = "plant_simulator") -> None:
        """Lockstep: let the simulator run until t_s and pause there."""
        res = self.set_params(sim, {"pause_at_s": float(t_s)})
        assert res[0][0], res
        self.wait_clock(t_s - DT, procs, timeout_s=60.0 + 5.0 * t_s)

    def wait_diag(self, pred, procs: ProcessSet, timeout_s: float = 30.0) -> tuple[float, int, str, dict[str, str]]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                for d in reversed(self.rec.diag):
                    if pred(d):
                        return d
            time.sleep(0.05)
        last = self.rec.diag[-1] if self.rec.diag else None
        raise AssertionError(f"diagnostics condition not met; last: {last}\n{logs(procs)}")

    # -- data -------------------------------------------------------------------------------

    def truth(self) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            a = np.array(self.rec.gt)
        return a[:, 0], a[:, 1]

    def states(self) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            rows = [(t, *d) for t, d in self.rec.state]
        a = np.array(rows)
        return a[:, 0], a[:, 1:]


def logs(procs: ProcessSet, lines: int = 15) -> str:
    out = []
    for p in procs.procs:
        text = p.log_text().splitlines()[-lines:]
        out.append(f"--- {p.name} ---\n" + "\n".join(text))
    return "\n".join(out)


def start_pair(
    procs: ProcessSet,
    sim_params: dict[str, object] | None = None,
    ctl_params: dict[str, object] | None = None,
    ns: str | None = None,
    lockstep: bool = True,
    remap: dict[str, str] | None = None,
    tag: str = "",
    config_files: bool = False,
) -> tuple[NodeProcess, NodeProcess]:
    """Simulator and controller processes; ``config_files``: load config/*.yaml with --params-file too."""
    sp = {"lockstep": lockstep, "initial_altitude_m": 2.0, "seed": 1, "pause_at_s": 0.001 if lockstep else 0.0}
    sp.update(sim_params or {})
    cp: dict[str, object] = {"lockstep": lockstep, "use_sim_time": lockstep}
    cp.update(ctl_params or {})
    sim_yaml = config_file("simulator.yaml") if config_files else None
    ctl_yaml = config_file("controller.yaml") if config_files else None
    sim = procs.start(f"sim{tag}", node_argv(SIM_MODULE, sp, ns, remap, sim_yaml))
    ctl = procs.start(f"ctl{tag}", node_argv(CTL_MODULE, cp, ns, remap, ctl_yaml))
    return sim, ctl


def window(t: np.ndarray, x: np.ndarray, a: float, b: float) -> np.ndarray:
    return x[(t > a) & (t <= b)]


def log_dir(tmp_path: Path) -> Path:
    d = tmp_path / "logs"
    d.mkdir(parents=True, exist_ok=True)
    return d
