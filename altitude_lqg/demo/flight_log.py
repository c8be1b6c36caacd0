"""The demo's flight read back from its rosbag2 bag, and the figures of its summary (no rclpy).

:func:`read_flight` takes the demo's topics from the bag (rosbags) as :class:`Series` on the flight's
clock; :func:`analyse` turns them into the summary's figures for a
:class:`~altitude_lqg.demo.run.Scenario`: step overshoot and settling, hover RMS per source, the shifts
at each source switch, the achieved controller rate and the messages lost in transport.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from altitude_lqg.analysis.command_quality import command_quality
from altitude_lqg.core.errors import UserError
from altitude_lqg.identification.bags import stamp_ns

if TYPE_CHECKING:
    from altitude_lqg.demo.run import Scenario


@dataclass
class FlightLog:
    """What the demo saw live: start time on the node clock, switch calls, wall duration."""

    t0_ns: int = 0
    wall_s: float = 0.0
    sim_s: float = 0.0
    switches: list[dict[str, object]] = field(default_factory=list)


@dataclass
class Series:
    t: np.ndarray  # [s] since the flight start (header stamp if the type has one, else receive time)
    y: np.ndarray


@dataclass
class FlightData:
    truth: Series  # z [m]
    truth_v: Series  # z' [m/s]
    estimate: Series  # z_hat [m]
    thrust: Series  # Tc [1]
    setpoint: Series  # [m]
    source_t: np.ndarray  # diagnostics times [s]
    source: list[str]  # active source at those times
    reference: Series  # the controller's (possibly shaped) reference, from controller_state
    diagnostics: list[tuple[float, dict[str, str]]] = field(default_factory=list)  # the controller's
    sim_diagnostics: list[tuple[float, dict[str, str]]] = field(default_factory=list)  # the simulator's
    lost: dict[str, int] = field(default_factory=dict)  # messages the recorder saw missing, per topic


def read_flight(bag: Path, t0_ns: int) -> FlightData:
    """The demo's topics from ``bag``, times relative to ``t0_ns`` (UserError if it lacks one)."""
    from rosbags.highlevel import AnyReader

    want = {
        "/ground_truth",
        "/altitude_estimate",
        "/thrust_cmd",
        "/altitude_setpoint",
        "/diagnostics",
        "/controller_state",
    }
    cols: dict[str, list[tuple[float, ...]]] = {k: [] for k in want}
    sources: list[tuple[float, str]] = []
    refs: list[tuple[float, float]] = []
    diag: list[tuple[float, dict[str, str]]] = []
    sim_diag: list[tuple[float, dict[str, str]]] = []
    try:
        reader = AnyReader([bag])
        reader.open()
    except Exception as err:  # rosbags raises several error types for damaged bags
        raise UserError(f"cannot read bag {bag}: {err}") from None
    try:
        conns = [c for c in reader.connections if c.topic in want]
        missing = want - {c.topic for c in conns if c.msgcount > 0}
        if missing - {"/altitude_estimate", "/diagnostics", "/controller_state"}:
            have = ", ".join(sorted(c.topic for c in reader.connections)) or "none"
            raise UserError(f"bag {bag} has no messages on {', '.join(sorted(missing))} (it has: {have})")
        for conn, t_ns, raw in reader.messages(connections=conns):
            t = (t_ns - t0_ns) / 1e9
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/diagnostics":
                ts = stamp_ns(msg.header.stamp)
                t = (ts - t0_ns) / 1e9 if ts > 0 else t
                for status in msg.status:
                    kv = {v.key: v.value for v in status.values}
                    if "active_source" in kv:
                        sources.append((t, kv["active_source"]))
                    if "active_source" in kv:
                        diag.append((t, kv))
                    elif "sim_to_wall_ratio" in kv:
                        sim_diag.append((t, kv))
            elif conn.topic == "/controller_state":
                labels = msg.layout.dim[0].label.split(",") if msg.layout.dim else []
                if "reference_m" in labels and len(msg.data) == len(labels):
                    refs.append((t, float(msg.data[labels.index("reference_m")])))
            elif conn.msgtype == "nav_msgs/msg/Odometry":
                # the state's own stamp (exact simulated time), not when the recorder got it
                ts = stamp_ns(msg.header.stamp)
                t = (ts - t0_ns) / 1e9 if ts > 0 else t
                cols[conn.topic].append((t, msg.pose.pose.position.z, msg.twist.twist.linear.z))
            elif conn.msgtype == "geometry_msgs/msg/PoseStamped":
                cols[conn.topic].append((t, msg.pose.position.z, math.nan))
            elif hasattr(msg, "data"):
                cols[conn.topic].append((t, float(msg.data)))
    finally:
        reader.close()

    def series(topic: str, col: int = 1) -> Series:
        rows = cols[topic]
        if not rows:
            return Series(np.zeros(0), np.zeros(0))
        arr = np.array(rows, dtype=float)
        return Series(arr[:, 0], arr[:, col])

    ref = np.array(refs, dtype=float).reshape(-1, 2)
    return FlightData(
        truth=series("/ground_truth"),
        truth_v=series("/ground_truth", 2),
        estimate=series("/altitude_estimate"),
        thrust=series("/thrust_cmd"),
        setpoint=series("/altitude_setpoint"),
        source_t=np.array([s[0] for s in sources]),
        source=[s[1] for s in sources],
        reference=Series(ref[:, 0], ref[:, 1]),
        diagnostics=diag,
        sim_diagnostics=sim_diag,
        lost=_lost_messages(bag),
    )


def _lost_messages(bag: Path) -> dict[str, int]:
    """The recorder's count of messages lost in transport (custom data of metadata.yaml)."""
    import yaml

    from altitude_lqg.identification.bags import LOST_KEY

    try:
        meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        return {str(k): int(v) for k, v in json.loads((meta.get("custom_data") or {})[LOST_KEY]).items()}
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError):
        return {}


def _window(s: Series, t0: float, t1: float) -> np.ndarray:
    return s.y[(s.t >= t0) & (s.t < t1)]


def _mean(x: np.ndarray) -> float | None:
    return float(np.mean(x)) if x.size else None


def _rms(x: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(x**2))) if x.size else None


def step_figures(truth: Series, t_step: float, t_end: float, before_m: float, after_m: float) -> dict[str, object]:
    """Overshoot [%], 10-90 % rise time [s], settling time [s] into +-2 % of the step (at least 10 cm)."""
    sel = (truth.t >= t_step) & (truth.t < t_end)
    t, z = truth.t[sel] - t_step, truth.y[sel]
    size = after_m - before_m
    band = max(0.02 * abs(size), 0.1)
    if t.size < 2 or size == 0:
        return {"step_m": size, "overshoot_pct": None, "rise_time_s": None, "settling_time_s": None}
    frac = (z - before_m) / size
    overshoot = max(0.0, float(np.max(frac) - 1.0) * 100.0)
    t10 = t[np.argmax(frac >= 0.1)] if np.any(frac >= 0.1) else None
    t90 = t[np.argmax(frac >= 0.9)] if np.any(frac >= 0.9) else None
    outside = np.nonzero(np.abs(z - after_m) > band)[0]
    if outside.size == 0:
        settling: float | None = 0.0
    elif outside[-1] + 1 < t.size:
        settling = float(t[outside[-1] + 1])
    else:
        settling = None  # never settled inside the window
    return {
        "step_m": size,
        "band_m": band,
        "overshoot_pct": overshoot,
        "rise_time_s": None if t10 is None or t90 is None else float(t90 - t10),
        "settling_time_s": settling,
        "peak_m": float(np.max(z)),
    }


GAP_PERIODS = 2.0  # commands further apart than this many periods, with losses reported: some lost between


def _command_figures(thrust: Series, t0: float, t1: float, lost: int = 0) -> dict[str, float | None]:
    """Command quality over a window (``command_quality``), on the recorded commands' median period.

    None when the window's commands are not a series to take a step or a spectrum of: too few, stamps
    that do not increase (a recorder that fell behind stamps a drained burst with one clock tick: the median
    period was 0 and the spectrum divided by it), or, with ``lost`` commands reported by the recorder, a gap
    of more than ``GAP_PERIODS`` periods (the step across it would be no step of the controller's).
    How many the recorder kept is in ``controller_rate``."""
    none = dict.fromkeys(("u_std", "u_step_max", "u_hf_fraction"), None)
    inside = (thrust.t >= t0) & (thrust.t < t1)
    u, t = thrust.y[inside], thrust.t[inside]
    if u.size < 100:
        return none
    dt = np.diff(t)
    period = float(np.median(dt))
    if not (period > 0 and dt.min() > 0) or (lost > 0 and dt.max() > GAP_PERIODS * period):
        return none
    return command_quality(u, period)


AIRBORNE_M = 0.05  # [m] true altitude above which the vehicle counts as airborne for the command limits


def command_limits(thrust: Series, truth: Series, t0: float, t1: float) -> dict[str, float | int | None]:
    """The command's extremes while airborne over [t0, t1) and how many commands sat at or beyond the
    controller's default in-flight limits (``FlightLimits``: attitude headroom, no zero thrust in flight)."""
    from altitude_lqg.flight.controller import FlightLimits

    lim = FlightLimits()
    inside = (thrust.t >= t0) & (thrust.t < t1)
    u, t = thrust.y[inside], thrust.t[inside]
    if truth.t.size < 2 or u.size == 0:
        return {"u_min_airborne": None, "u_max_airborne": None, "limit_samples": None}
    up = np.interp(t, truth.t, truth.y) > AIRBORNE_M
    u = u[up]
    if u.size == 0:
        return {"u_min_airborne": None, "u_max_airborne": None, "limit_samples": 0}
    at_limit = (u <= lim.min_flight_thrust + 1e-9) | (u >= lim.max_flight_thrust - 1e-9)
    return {"u_min_airborne": float(u.min()), "u_max_airborne": float(u.max()), "limit_samples": int(at_limit.sum())}


def analyse(data: FlightData, scenario: Scenario, log: FlightLog) -> dict[str, object]:
    """The summary's figures (plain JSON values)."""
    first_switch = scenario.switches[0][0] if scenario.switches else scenario.end_s
    takeoff = step_figures(data.truth, scenario.takeoff_s, scenario.step_s, 0.0, scenario.hover_m)
    takeoff.update(command_limits(data.thrust, data.truth, scenario.takeoff_s, scenario.step_s))
    step = step_figures(data.truth, scenario.step_s, first_switch, scenario.hover_m, scenario.step_to_m)
    step.update(command_limits(data.thrust, data.truth, scenario.step_s, first_switch))
    hover = []
    for source, t0, t1, r in scenario.hover_windows():
        err = _window(data.truth, t0, t1) - r
        est_err = _window(data.estimate, t0, t1) - r
        hover.append(
            {
                "source": source,
                "from_s": t0,
                "to_s": t1,
                "rms_m": _rms(err),
                "mean_error_m": _mean(err),
                "max_abs_error_m": float(np.max(np.abs(err))) if err.size else None,
                "estimate_rms_m": _rms(est_err),
                **_command_figures(data.thrust, t0, t1, data.lost.get("/thrust_cmd", 0)),
            }
        )
    switches = []
    for rec in log.switches:
        ts = float(rec.get("done_s", rec["requested_s"]))
        window = 2.0 if scenario.end_s < 30 else 3.0
        before, after = (ts - window, ts), (ts, ts + window)
        z_b, z_a = _mean(_window(data.truth, *before)), _mean(_window(data.truth, *after))
        u_b, u_a = _mean(_window(data.thrust, *before)), _mean(_window(data.thrust, *after))
        e_b = _window(data.estimate, ts - 0.05, ts)
        e_a = _window(data.estimate, ts, ts + 0.05)
        r = scenario.setpoint(ts)
        dev = _window(data.truth, *after) - r
        # the source the controller reports until the next event (diagnostics come at a few Hz)
        next_event = min([t for t, _ in scenario.switches if t > ts + 1e-6] + [scenario.end_s])
        reported = [(t, src) for t, src in zip(data.source_t, data.source, strict=True) if ts < t < next_event]
        new_seen = [t for t, src in reported if src == rec["source"]]
        switches.append(
            {
                **rec,
                "active_after": reported[-1][1] if reported else None,
                "first_reported_after_s": new_seen[0] - ts if new_seen else None,
                "window_s": window,
                "mean_altitude_shift_m": None if z_b is None or z_a is None else z_a - z_b,
                "mean_thrust_shift": None if u_b is None or u_a is None else u_a - u_b,
                "estimate_jump_m": float(e_a[0] - e_b[-1]) if e_a.size and e_b.size else None,
                "max_abs_deviation_after_m": float(np.max(np.abs(dev))) if dev.size else None,
            }
        )
    return {
        "takeoff": takeoff,
        "step": step,
        "hover": hover,
        "switches": switches,
        "controller_rate": rate_figures(data, scenario),
    }


def _diag_float(values: dict[str, str], key: str) -> float | None:
    try:
        v = float(values[key])
    except (KeyError, ValueError):
        return None
    return v if math.isfinite(v) else None


def rate_figures(data: FlightData, scenario: Scenario) -> dict[str, object]:
    """Commands per second of the bag's clock, and the controller's own tick statistics (wall clock)."""
    t = data.thrust.t
    # away from the start and the end, where the nodes come up and are stopped
    a, b = 1.0, scenario.end_s - 1.0
    n_inside = int(np.count_nonzero((t >= a) & (t < b)))
    ctl = data.diagnostics[-1][1] if data.diagnostics else {}
    sim = data.sim_diagnostics[-1][1] if data.sim_diagnostics else {}
    sim_commands = _diag_float(sim, "commands")
    return {
        "thrust_messages": int(t.size),
        "recorder_lost": dict(data.lost),
        "commands_per_s": n_inside / (b - a) if b > a else None,
        "simulator_commands": None if sim_commands is None else int(sim_commands),
        "simulator_sim_to_wall": _diag_float(sim, "sim_to_wall_ratio"),
        "tick_rate_hz_wall": _diag_float(ctl, "tick.rate_hz"),
        "tick_period_p50_ms": _diag_float(ctl, "tick.period_p50_ms"),
        "tick_period_p99_ms": _diag_float(ctl, "tick.period_p99_ms"),
        "tick_period_max_ms": _diag_float(ctl, "tick.period_max_ms"),
        "tick_missed_deadlines": _diag_float(ctl, "tick.missed_deadlines"),
        "tick_compute_p50_us": _diag_float(ctl, "tick.compute_p50_us"),
        "tick_compute_p99_us": _diag_float(ctl, "tick.compute_p99_us"),
    }


def _held(s: Series, t0: float, t1: float) -> Series:
    """``s`` as a zero-order hold on [t0, t1]: the value before t0, the samples inside, the last at t1."""
    before = s.t < t0
    inside = (s.t >= t0) & (s.t <= t1)
    t = list(s.t[inside])
    y = list(s.y[inside])
    if np.any(before):
        t.insert(0, t0)
        y.insert(0, float(s.y[before][-1]))
    if y:
        t.append(t1)
        y.append(y[-1])
    return Series(np.array(t, dtype=float), np.array(y, dtype=float))


