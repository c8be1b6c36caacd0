"""Benchmark (not a test): the controller and simulator nodes as processes, real time and lockstep.

Both modes fly the shipped default (``estimator: fused``) as the node starts it: both nodes on the ground,
then a 2 m setpoint (take-off); the figures are measured once the vehicle hovers there (a landed controller
idles: its tick does less and there is no flight to hold).

Real time (no lockstep): the controller's timer at 1 kHz next to the simulator; figures from the
controller's own /diagnostics (wall-clock periods measured inside the tick with time.monotonic,
sensor-stamp-to-thrust-publish latency) and CPU per node from /proc/<pid>/stat.
Lockstep: the simulated-time / wall-time ratio of the closed loop.

    python benchmarks/bench_nodes.py [--seconds 20] [--lockstep-seconds 20] [--domain 23]

Prints figures; asserts nothing (the machine is shared, so the numbers vary with its load).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

from altitude_lqg.core.procs import ProcessSet, ros_args, ros_env

CLK_TCK = os.sysconf("SC_CLK_TCK")
HOVER_M = 2.0  # the take-off setpoint [m]


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process [s] from /proc/<pid>/stat (psutil is not installed here)."""
    text = Path(f"/proc/{pid}/stat").read_text()
    fields = text[text.rindex(")") + 2 :].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def node_pid(proc) -> int:
    """The node's python process (the group leader is the python interpreter itself)."""
    return proc.pid


class Listener:
    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64

        self.float64 = Float64

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("bench_listener", context=self.ctx)
        self.diag: dict[str, dict[str, str]] = {}
        self.clock = 0.0
        self.truth: list[float] = []
        self.z = float("nan")  # the latest ground truth
        self.recording = False
        self.setpoint_pub = self.node.create_publisher(Float64, "altitude_setpoint", 10)

        def on_diag(m: DiagnosticArray) -> None:
            for s in m.status:
                self.diag[s.name] = {kv.key: kv.value for kv in s.values}

        def on_clock(m: Clock) -> None:
            self.clock = m.clock.sec + 1e-9 * m.clock.nanosec

        self.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
        self.node.create_subscription(Clock, "/clock", on_clock, 10)

        def on_truth(m: Odometry) -> None:
            self.z = m.pose.pose.position.z
            if self.recording:
                self.truth.append(m.pose.pose.position.z)

        self.node.create_subscription(Odometry, "ground_truth", on_truth, 100)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while self.ctx.ok():
            try:
                self.ex.spin_once(timeout_sec=0.05)
            except Exception:
                break

    def take_off(self, altitude_m: float, timeout_s: float) -> float | None:
        """Publish the setpoint (again every 0.5 s until the controller takes it: a reliable publisher
        matched late would lose it) and wait until the vehicle has hovered within 5 cm of it for 3 s; the
        seconds that took, or None."""
        t0 = time.monotonic()
        since = None
        while time.monotonic() - t0 < timeout_s:
            d = self.controller() or {}
            if abs(float(d.get("setpoint_m", "nan")) - altitude_m) > 1e-6:
                self.setpoint_pub.publish(self.float64(data=altitude_m))
            if abs(self.z - altitude_m) <= 0.05 and d.get("phase") == "flight":
                since = since or time.monotonic()
                if time.monotonic() - since >= 3.0:
                    return time.monotonic() - t0
            else:
                since = None
            time.sleep(0.5)
        return None

    def controller(self) -> dict[str, str] | None:
        return next((v for k, v in self.diag.items() if "altitude_controller" in k), None)

    def close(self) -> None:
        self.ctx.try_shutdown()
        self.thread.join(timeout=5)


def start(procs: ProcessSet, lockstep: bool, extra_ctl: dict[str, object]) -> tuple:
    sim_params: dict[str, object] = {"lockstep": lockstep, "initial_altitude_m": 0.0}  # on the ground
    ctl_params: dict[str, object] = {"lockstep": lockstep, "use_sim_time": lockstep, "diagnostics_rate_hz": 2.0}
    ctl_params.update(extra_ctl)
    sim = procs.start("sim", [sys.executable, "-m", "altitude_lqg.nodes.simulator_node", *ros_args(sim_params)])
    ctl = procs.start("ctl", [sys.executable, "-m", "altitude_lqg.nodes.controller_node", *ros_args(ctl_params)])
    return sim, ctl


def wait_for(pred, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return False


def real_time(seconds: float, log_dir: Path) -> None:
    listener = Listener()
    with ProcessSet(log_dir / "rt", env=ros_env()) as procs:
        sim, ctl = start(procs, False, {})
        if not wait_for(lambda: (d := listener.controller()) is not None and int(d["tick.count"]) > 2000, 120):
            print("real time: the controller did not start", procs.procs[-1].last_line())
            listener.close()
            return
        took = listener.take_off(HOVER_M, 120.0)
        if took is None:
            print(f"real time: no hover at {HOVER_M:g} m within 120 s of the setpoint (truth {listener.z:.2f} m)")
            listener.close()
            return
        print(f"real time: took off and hovered at {HOVER_M:g} m {took:.1f} s after the setpoint")
        c0 = {p.name: cpu_seconds(node_pid(p)) for p in (sim, ctl)}
        w0 = time.monotonic()
        listener.recording = True
        time.sleep(seconds)
        listener.recording = False
        wall = time.monotonic() - w0
        c1 = {p.name: cpu_seconds(node_pid(p)) for p in (sim, ctl)}
        time.sleep(1.2)  # one more diagnostics message covering the window
        d = listener.controller() or {}
    listener.close()
    print(f"real time, {seconds:g} s in hover at {HOVER_M:g} m on the default (estimator "
          f"{d.get('estimator')}, phase {d.get('phase')}), rate_hz 1000 (controller timer), simulator at 1 kHz:")
    print(f"  controller achieved rate       {d.get('tick.rate_hz')} Hz")
    print(
        f"  tick period p50 / p99 / max    {d.get('tick.period_p50_ms')} / {d.get('tick.period_p99_ms')} / "
        f"{d.get('tick.period_max_ms')} ms (last 5000 ticks)"
    )
    print(
        f"  missed deadlines (periods >= 2 ms, counted as lost ticks) {d.get('tick.missed_deadlines')} of "
        f"{d.get('tick.count')} ticks; late (> 1.5 ms) {d.get('tick.late_1.5T')}"
    )
    print(f"  tick compute p50 / p99         {d.get('tick.compute_p50_us')} / {d.get('tick.compute_p99_us')} us")
    print(
        f"  sensor message arrival -> thrust publish p50 / p99 {d.get('latency.sensor_to_thrust_p50_ms')} / "
        f"{d.get('latency.sensor_to_thrust_p99_ms')} ms ({d.get('latency.samples')} samples)"
    )
    print(
        f"  stamp age at arrival p50 / p99 {d.get('latency.stamp_age_at_arrival_p50_ms')} / "
        f"{d.get('latency.stamp_age_at_arrival_p99_ms')} ms (DDS transport + the simulated sensor latency:"
        " 0 baro, 30 ms SLAM, 100 ms GPS)"
    )
    for name in ("ctl", "sim"):
        print(f"  CPU {name:<4}                       {100 * (c1[name] - c0[name]) / wall:.0f} % of one core")
    z = listener.truth
    if z:
        mean = sum(z) / len(z)
        rms = (sum((x - mean) ** 2 for x in z) / len(z)) ** 0.5
        print(f"  hover over the window (estimator {d.get('estimator')}, reference {d.get('active_source')}): "
              f"truth mean {mean:.3f} m, RMS about it {100 * rms:.1f} cm")


def lockstep(seconds: float, log_dir: Path) -> None:
    listener = Listener()
    with ProcessSet(log_dir / "ls", env=ros_env()) as procs:
        sim, ctl = start(procs, True, {})
        if not wait_for(lambda: listener.clock > 1.0, 120):
            print("lockstep: the loop did not start", procs.procs[0].last_line())
            listener.close()
            return
        if listener.take_off(HOVER_M, 300.0) is None:
            print(f"lockstep: no hover at {HOVER_M:g} m within 300 s of the setpoint (truth {listener.z:.2f} m)")
            listener.close()
            return
        t0, w0 = listener.clock, time.monotonic()
        c0 = {p.name: cpu_seconds(node_pid(p)) for p in (sim, ctl)}
        wait_for(lambda: listener.clock - t0 >= seconds, 10 * seconds + 60)
        wall = time.monotonic() - w0
        sim_s = listener.clock - t0
        c1 = {p.name: cpu_seconds(node_pid(p)) for p in (sim, ctl)}
    listener.close()
    print(f"lockstep, {sim_s:.1f} s simulated in hover in {wall:.1f} s wall: sim/wall ratio {sim_s / wall:.2f}")
    for name in ("ctl", "sim"):
        print(f"  CPU {name:<4}                       {100 * (c1[name] - c0[name]) / wall:.0f} % of one core")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="real-time measurement window [s]")
    ap.add_argument("--lockstep-seconds", type=float, default=20.0, help="simulated seconds in lockstep")
    ap.add_argument("--domain", type=int, default=23, help="ROS_DOMAIN_ID of the run")
    args = ap.parse_args()
    os.environ["ROS_DOMAIN_ID"] = str(args.domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} (shared: figures vary with load)")
    with tempfile.TemporaryDirectory() as tmp:
        real_time(args.seconds, Path(tmp))
        lockstep(args.lockstep_seconds, Path(tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
