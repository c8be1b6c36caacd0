"""One closed-loop flight across the two-namespace link (test/netns.py), shared by
``test_two_hosts.py`` and ``benchmarks/bench_two_hosts.py``.

Controller in namespace a, plant simulator and a driver in namespace b, real time at 1 kHz. The
driver (next to the simulator, so its own topics never cross the lossy link) records ground truth
and both nodes' diagnostics and streams one setpoint per phase across the link (10 Hz); before each phase
the link's random loss (both directions, iptables) is set. At the end every process gets SIGINT.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
from netns import NetnsPair

DOMAIN_ID = 63  # the namespaces have their own network stacks; a fixed id cannot meet other runs
START_ALTITUDE_M = 2.0

# (name, link loss, setpoint [m above the start point], duration [s]); the vehicle starts hovering at 2 m
PHASES = [
    ("settle", 0.0, 0.0, 4.0),
    ("clean", 0.0, 1.0, 12.0),
    ("loss10", 0.10, 0.0, 12.0),
    ("loss30", 0.30, 1.0, 12.0),
    ("loss50", 0.50, 0.0, 12.0),
]

DRIVER = textwrap.dedent(
    '''
    """Runs in namespace b next to the simulator: records ground_truth and diagnostics, sends setpoints.

    argv: JSON list of phases [name, setpoint_m, duration_s], the start altitude [m] (the setpoints are
    relative to it; the controller's frame is the ground's). Before each phase it prints
    "PHASE <name>" and waits for a line on stdin (the test sets the link's loss meanwhile).
    Prints one JSON line at the end.
    """
    import json, sys, threading, time
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64

    phases = json.loads(sys.argv[1])
    start_m = float(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node("two_hosts_driver")
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
    gt, sim_diag, ctl_diag = [], [], []
    lock = threading.Lock()

    def on_gt(m):
        with lock:
            gt.append((m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, m.pose.pose.position.z))

    def on_diag(m):
        for s in m.status:
            kv = {k.key: k.value for k in s.values}
            kv["_message"] = s.message
            kv["_stamp"] = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
            with lock:
                if "plant_simulator" in s.name:
                    sim_diag.append((time.time(), kv))
                elif "altitude_controller" in s.name:
                    ctl_diag.append((time.time(), kv))

    node.create_subscription(Odometry, "ground_truth", on_gt, qos)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    # streamed: only the newest setpoint matters, so a history of 1 (a deep reliable history would
    # repair every lost sample in order first and hold the newest back at high loss)
    latest = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Float64, "altitude_setpoint", latest)
    ex = SingleThreadedExecutor()
    ex.add_node(node)

    def spin():
        try:
            while rclpy.ok():
                ex.spin_once(timeout_sec=0.05)
        except ExternalShutdownException:
            pass

    threading.Thread(target=spin, daemon=True).start()
    give_up = time.monotonic() + 90.0
    while not (pub.get_subscription_count() and gt and ctl_diag):
        if time.monotonic() > give_up:
            print(json.dumps({"error": "controller not discovered across the link in 90 s"}), flush=True)
            sys.exit(1)
        time.sleep(0.1)
    marks = []
    for name, setpoint, duration in phases:
        print(f"PHASE {name}", flush=True)
        sys.stdin.readline()
        t0 = time.time()
        marks.append([name, t0, float(setpoint), float(duration)])
        # streamed at 10 Hz, as a ground station streams setpoints (one lost or late sample is no matter)
        while time.time() < t0 + float(duration):
            pub.publish(Float64(data=start_m + float(setpoint)))
            time.sleep(0.1)
    with lock:
        print(json.dumps({"gt": gt, "phases": marks, "sim_diag": sim_diag, "ctl_diag": ctl_diag}), flush=True)
    rclpy.try_shutdown()
    '''
)

LOG_LINE = re.compile(r"^\[(DEBUG|INFO|WARN|ERROR|FATAL)\] \[\d+\.\d+\] \[")
EVENT = re.compile(r"^\[\w+\] \[(\d+\.\d+)\] \[[^\]]*\]: (.*)$")


def fly(link: NetnsPair, workdir: Path, phases: list = PHASES) -> dict:
    """Fly ``phases`` across ``link``; returns the driver's record plus the processes' exit codes,
    stderr texts, dropped packet count and the controller's log events (epoch time, text)."""
    driver_py = workdir / "driver.py"
    driver_py.write_text(DRIVER)
    err = {side: workdir / f"{side}.stderr" for side in ("ctl", "sim")}
    files = {side: open(path, "wb") for side, path in err.items()}
    py = [sys.executable, "-m", "altitude_lqg.cli"]
    ctl = link.popen(
        "a",
        [*py, "controller", "--ros-args", "-p", f"initial_altitude_m:={START_ALTITUDE_M}"],
        env=link.ros_env("a", DOMAIN_ID),
        stdout=files["ctl"],
        stderr=files["ctl"],
    )
    sim = link.popen(
        "b",
        [*py, "plant_simulator", "--ros-args", "-p", f"initial_altitude_m:={START_ALTITUDE_M}", "-p", "seed:=1"],
        env=link.ros_env("b", DOMAIN_ID),
        stdout=files["sim"],
        stderr=files["sim"],
    )
    drv = link.popen(
        "b",
        [sys.executable, str(driver_py), json.dumps([[n, sp, d] for n, _, sp, d in phases]), str(START_ALTITUDE_M)],
        env=link.ros_env("b", DOMAIN_ID),
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    record: dict = {}
    alive = {}
    try:
        for name, loss, _, _ in phases:
            line = drv.stdout.readline()
            if not line.startswith("PHASE"):
                record = {"error": f"driver said {line!r} before phase {name}"}
                break
            link.set_loss("a", loss)
            link.set_loss("b", loss)
            drv.stdin.write("go\n")
            drv.stdin.flush()
        else:
            record = json.loads(drv.stdout.readline())
            drv.wait(timeout=30)
        record["dropped_packets"] = link.dropped_packets("a") + link.dropped_packets("b")
        alive = {"ctl": ctl.poll() is None, "sim": sim.poll() is None}
    finally:
        link.set_loss("a", 0.0)
        link.set_loss("b", 0.0)
        for p in (drv, ctl, sim):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        codes = {}
        for name, p in (("driver", drv), ("ctl", ctl), ("sim", sim)):
            try:
                codes[name] = p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                codes[name] = f"killed after SIGINT: {p.wait()}"
        for f in files.values():
            f.close()
    record["alive_at_end"] = alive
    record["exit_codes"] = codes
    record["stderr"] = {side: path.read_text(errors="replace") for side, path in err.items()}
    record["ctl_events"] = [
        (float(m.group(1)), m.group(2)) for m in map(EVENT.match, record["stderr"]["ctl"].splitlines()) if m
    ]
    return record


def non_log_lines(text: str) -> list[str]:
    """Lines of a node's stderr that are not ROS log lines (a traceback, 'terminate called ...')."""
    return [ln for ln in text.splitlines() if ln.strip() and not LOG_LINE.match(ln)]


def frame_offset_m(record: dict) -> float:
    """Mean altitude error over the last 2 s of the first (settle) phase: the controller's frame zero.

    The start in the air takes its frame from the reference's first samples (the barometer's 5 cm noise):
    that offset is the frame's, not the link's, so the phase figures are taken relative to it."""
    gt = np.array(record["gt"])
    _name, t0, sp, dur = record["phases"][0]
    t, z = gt[:, 0], gt[:, 1] - START_ALTITUDE_M
    m = (t >= t0 + dur - 2.0) & (t < t0 + dur)
    return float(np.mean(z[m] - sp))


def phase_figures(record: dict, name: str, frame_m: float = 0.0) -> dict[str, float]:
    """Step response of phase ``name`` on ground truth (less the frame offset ``frame_m``), failsafe
    entries from the controller's log."""
    gt = np.array(record["gt"])
    marks = {m[0]: m for m in record["phases"]}
    names = [m[0] for m in record["phases"]]
    _, t0, sp, dur = marks[name]
    i = names.index(name)
    prev_sp = marks[names[i - 1]][2] if i > 0 else sp
    t, z = gt[:, 0], gt[:, 1] - START_ALTITUDE_M - frame_m
    m = (t >= t0) & (t < t0 + dur)
    late = (t >= t0 + 5.0) & (t < t0 + 10.0)
    step = sp - prev_sp
    over = 0.0 if step == 0 else 100.0 * max(0.0, float(np.max((z[m] - sp) * np.sign(step)))) / abs(step)
    err = z[late] - sp
    fs = [e for w, e in record["ctl_events"] if t0 <= w < t0 + dur and "failsafe" in e]
    fallbacks = [e for w, e in record["ctl_events"] if t0 <= w < t0 + dur and "fallback" in e]
    cmds = [(w, int(d.get("commands", 0))) for w, d in record["sim_diag"] if t0 <= w < t0 + dur]
    rate = (cmds[-1][1] - cmds[0][1]) / (cmds[-1][0] - cmds[0][0]) if len(cmds) >= 2 else float("nan")
    return {
        "overshoot_pct": round(over, 1),
        "late_max_err_m": round(float(np.max(np.abs(err))), 3) if err.size else float("nan"),
        "late_mean_err_m": round(float(np.mean(err)), 3) if err.size else float("nan"),
        "max_dev_m": round(float(np.max(np.abs(z[m] - sp))), 3),
        "failsafe_entries": len(fs),
        "fallbacks": len(fallbacks),
        "thrust_cmds_per_s_at_sim": round(rate, 0),
        "samples": int(np.sum(m)),
    }


def last_diag(record: dict, who: str, before: float) -> dict[str, str]:
    """The last diagnostics of ``who`` ('ctl' or 'sim') the driver received before epoch time ``before``."""
    rows = [d for w, d in record[f"{who}_diag"] if w < before]
    return rows[-1] if rows else {}


def clean_latency_ms(record: dict) -> dict[str, float]:
    """The controller's latency figures at the end of the clean phase (settle + clean: clean link)."""
    _, t0, _, dur = next(m for m in record["phases"] if m[0] == "clean")
    d = last_diag(record, "ctl", t0 + dur)
    keys = (
        "latency.pressure.stamp_to_thrust_p50_ms",
        "latency.pressure.stamp_to_thrust_p99_ms",
        "latency.sensor_to_thrust_p99_ms",
        "tick.rate_hz",
        "tick.compute_p50_us",
        "tick.compute_p99_us",
        "tick.missed_deadlines",
    )
    return {k: float(d.get(k, "nan")) for k in keys}
