#!/usr/bin/env python3
"""Soak: the controller node at 1 kHz and the plant simulator in real time, closed loop, for a long time.

    python scripts/soak.py                 # 30 minutes (the default)
    python scripts/soak.py --minutes 5     # shorter
    python scripts/soak.py --minutes 5 --json soak.json

Both nodes run as separate processes (DDS on loopback, ROS domain --domain), the controller with its
default configuration (``estimator: fused``, every source) and both starting on the ground, as the node
does: the script sends a 2 m setpoint (take-off), then keeps the vehicle busy: a setpoint step every
``--step-s`` seconds (2 m <-> 3 m above the ground) and a source switch (pressure -> slam -> gps ->
pressure) every ``--switch-s`` seconds, as ``ros2 param set`` does. Every ``--sample-s`` seconds it
samples each node's resident memory (VmRSS from /proc) and the controller's diagnostics. At the end it
prints: memory growth per node (first sample after the warm-up to last, and the fitted slope in MB/h),
the controller's missed deadlines, tick rate and period percentiles, rejections, failsafe entries, the
hover error, and any error found in the logs or any node exit; ``trace.csv`` in the log directory has
truth, estimate and thrust at 50 Hz.
Exit status 1 if a node died, an error was logged or the hover error exceeded 1 m, else 0.
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from altitude_lqg.core.procs import NodeProcess, command, ros_args, ros_env  # noqa: E402
from altitude_lqg.demo.client import CONTROLLER_NODE, LoopClient, LoopError  # noqa: E402

ERROR_PATTERN = re.compile(r"\[(ERROR|FATAL)\]|Traceback|Exception")
SOURCE_CYCLE = ("slam", "gps", "pressure")
HOVER_M, STEP_M = 2.0, 1.0  # take-off to 2 m, then steps 2 m <-> 3 m
TAKE_OFF_S = 20.0  # without steps, the hover error counts from then on


def rss_mb(pid: int) -> float:
    """Resident set size of process ``pid`` [MB] from /proc/<pid>/status (nan if gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def _trace(watcher: LoopClient) -> np.ndarray:
    """Rows (ground-truth time [s], true z, z_hat, thrust command) at the controller_state rate."""
    if not watcher.state or not watcher.gt:
        return np.zeros((0, 4))
    t_gt, z_gt = watcher.truth()
    t_st, st = watcher.states()
    return np.column_stack([t_st, np.interp(t_st, t_gt, z_gt), st[:, 0], st[:, 4]])


def _slope_mb_per_h(samples: list[tuple[float, float]]) -> float:
    if len(samples) < 3:
        return float("nan")
    t, m = np.array(samples).T
    return float(np.polyfit(t / 3600.0, m, 1)[0])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="soak duration (default 30)")
    ap.add_argument("--domain", type=int, default=65, help="ROS_DOMAIN_ID (default 65)")
    ap.add_argument("--sample-s", type=float, default=10.0, help="memory/diagnostics sampling period [s]")
    ap.add_argument("--warmup-s", type=float, default=30.0, help="memory baseline taken after this [s]")
    ap.add_argument("--step-s", type=float, default=20.0, help="setpoint step period [s] (0 = none)")
    ap.add_argument("--switch-s", type=float, default=60.0, help="source switch period [s] (0 = none)")
    ap.add_argument("--json", help="also write the summary as JSON to this file")
    ap.add_argument("--log-dir", help="node logs here (default: a temporary directory)")
    args = ap.parse_args(argv)
    if not (args.minutes > 0 and args.sample_s > 0):
        print("soak: --minutes and --sample-s must be positive", file=sys.stderr)
        return 2
    duration = 60.0 * args.minutes
    env = ros_env(args.domain)
    import os

    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    os.environ.pop("ROS_STATIC_PEERS", None)
    log_dir = Path(args.log_dir or tempfile.mkdtemp(prefix="soak_"))
    log_dir.mkdir(parents=True, exist_ok=True)
    sim = NodeProcess(
        "plant_simulator",
        command("plant_simulator", *ros_args({"initial_altitude_m": 0.0, "seed": 1})),  # on the ground
        log_dir / "simulator.log",
        env=env,
    )
    ctl = NodeProcess("controller", command("controller"), log_dir / "controller.log", env=env)
    procs = {"controller": ctl, "plant_simulator": sim}
    # the package's one ROS client, in real time: diagnostics and ground truth in, setpoints and parameters out
    watcher = LoopClient(name="soak_watcher", clock_topic=None, lockstep=False)
    setpoint_m = HOVER_M
    print(f"soak: {args.minutes:g} min, domain {args.domain}, logs in {log_dir}", flush=True)
    events: list[str] = []
    memory: dict[str, list[tuple[float, float]]] = {n: [] for n in procs}
    exits: dict[str, int | None] = {}
    hover_err: list[float] = []
    t_start = time.monotonic()
    try:
        try:
            watcher.wait_until(
                lambda: (bool(watcher.diag and watcher.gt) or not all(p.alive() for p in procs.values())),
                "no diagnostics and ground truth",
                120.0,
            )
            if not all(p.alive() for p in procs.values()):
                raise LoopError("a node exited")
            watcher.publish_setpoint(setpoint_m)  # take-off
        except LoopError as exc:
            print(f"soak: the nodes did not come up ({exc}):", {n: p.last_line() for n, p in procs.items()})
            return 1
        t0 = time.monotonic()
        next_sample, next_step, next_switch, k_switch, high = t0, t0 + args.step_s, t0 + args.switch_s, 0, False
        while (now := time.monotonic()) - t0 < duration:
            for n, p in procs.items():
                if not p.alive():
                    exits[n] = p.returncode
            if exits:
                events.append(f"node exited: {exits}")
                break
            if args.step_s > 0 and now >= next_step:
                high = not high
                setpoint_m = HOVER_M + (STEP_M if high else 0.0)
                watcher.publish_setpoint(setpoint_m)
                next_step += args.step_s
            if args.switch_s > 0 and now >= next_switch:
                src = SOURCE_CYCLE[k_switch % len(SOURCE_CYCLE)]
                try:
                    ((ok, reason),) = watcher.set_params(CONTROLLER_NODE, {"sensor_source": src}, timeout_s=10.0)
                except LoopError as exc:
                    ok, reason = False, str(exc)
                if not ok:
                    events.append(f"switch to {src} rejected: {reason}")
                k_switch += 1
                next_switch += args.switch_s
            if now >= next_sample:
                el = now - t0
                for n, p in procs.items():
                    memory[n].append((el, rss_mb(p.pid)))
                with watcher.lock:
                    last = watcher.diag[-1]
                    d, message = dict(last.values), last.message
                    gt = watcher.gt[-500:]
                z_now = gt[-1][1] if gt else float("nan")
                if gt:
                    z = np.array([g[1] for g in gt])
                    # error against the commanded altitude, in the hover part of each step (> 8 s after it),
                    # from the first step on (the take-off before it needs about 10 s)
                    since_step = (now - (next_step - args.step_s)) if args.step_s > 0 else 1e9
                    after_take_off = el >= (args.step_s if args.step_s > 0 else TAKE_OFF_S)
                    if since_step > 8.0 and after_take_off:
                        hover_err.append(float(np.sqrt(np.mean((z - setpoint_m) ** 2))))
                print(
                    f"  t={el:7.0f} s  rss ctl {memory['controller'][-1][1]:6.1f} MB  sim "
                    f"{memory['plant_simulator'][-1][1]:6.1f} MB  rate {d.get('tick.rate_hz', '?')} Hz  "
                    f"missed {d.get('tick.missed_deadlines', '?')}  p99 {d.get('tick.period_p99_ms', '?')} ms  "
                    f"z {z_now:6.2f} m (cmd {setpoint_m:.1f}, z_hat {float(d.get('z_hat_m', 'nan')):6.2f}, "
                    f"{d.get('phase', '?')})  reference {d.get('active_source', '?')}  "
                    f"{message}",
                    flush=True,
                )
                next_sample += args.sample_s
            time.sleep(0.05)
    finally:
        # stop the nodes first and let a second Ctrl-C not interrupt that: orphaned nodes would keep
        # flying in this domain and corrupt the next soak
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        codes = {n: p.stop(grace_s=10.0) for n, p in procs.items()}
        with watcher.lock:
            final = dict(watcher.diag[-1].values) if watcher.diag else {}
            sim_final = dict(watcher.sim_diag)
        # post-mortem: truth, estimate and thrust at 50 Hz, with the controller log
        np.savetxt(log_dir / "trace.csv", _trace(watcher), delimiter=",", header="t_s,z_true_m,z_hat_m,thrust_cmd",
                   fmt="%.4f")
        watcher.close()
    errors = []
    for n, p in procs.items():
        for line in p.log_text().splitlines():
            if ERROR_PATTERN.search(line):
                errors.append(f"{n}: {line.strip()[:200]}")
    if hover_err and max(hover_err) > 1.0:
        events.append(f"hover error {max(hover_err):.2f} m RMS (over 0.5 s windows) exceeded 1 m")
    summary = {
        "minutes": round((time.monotonic() - t_start) / 60.0, 2),
        "memory": {},
        "controller": {
            k: final.get(k)
            for k in (
                "estimator",
                "phase",
                "tick.count",
                "tick.rate_hz",
                "tick.missed_deadlines",
                "tick.late_1.5T",
                "tick.period_p50_ms",
                "tick.period_p99_ms",
                "tick.period_max_ms",
                "tick.compute_p50_us",
                "tick.compute_p99_us",
                "latency.sensor_to_thrust_p50_ms",
                "latency.sensor_to_thrust_p99_ms",
                "switches",
                "fallbacks",
                "failsafe_entries",
                "model_resets",
                "frame_resets",
                "saturated_fraction",
            )
        },
        "rejections": {k: v for k, v in final.items() if ".rejected." in k and v not in ("0", 0)},
        "simulator": {k: sim_final.get(k) for k in ("sim_to_wall_ratio", "commands", "nonfinite_commands")},
        "hover_rms_err_m": {
            "median": round(float(np.median(hover_err)), 4) if hover_err else None,
            "max": round(float(np.max(hover_err)), 4) if hover_err else None,
        },
        "events": events,
        "errors_in_logs": errors[:20],
        "error_lines": len(errors),
        "exit_codes": codes,
        "log_dir": str(log_dir),
    }
    for n, samples in memory.items():
        base = [s for s in samples if s[0] >= args.warmup_s] or samples
        if base:
            summary["memory"][n] = {
                "rss_start_mb": round(base[0][1], 1),
                "rss_end_mb": round(base[-1][1], 1),
                "growth_mb": round(base[-1][1] - base[0][1], 2),
                "slope_mb_per_h": round(_slope_mb_per_h(base), 2),
            }
    print("soak summary:")
    for key, value in summary.items():
        print(f"  {key}: {value}")
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2))
    failed = bool(events or errors or exits)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
