"""The demo's plots (flight, step, switches) and its summary files, from a read-back flight."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from altitude_lqg.demo.flight_log import FlightData, _held
from altitude_lqg.plant.sensors import SOURCES

if TYPE_CHECKING:
    from altitude_lqg.demo.run import Scenario


def plot(data: FlightData, scenario: Scenario, out: Path, metadata: dict[str, str] | None = None) -> list[Path]:
    """flight.png, step.png, switches.png in ``out`` (``metadata``: PNG text chunks, e.g. the figures drawn)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    order = list(SOURCES)
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True, gridspec_kw={"height_ratios": [3, 2, 1]})
    ax = axes[0]
    held = _held(data.setpoint, -0.5, scenario.end_s)
    if held.t.size:
        ax.step(held.t, held.y, where="post", color="k", lw=1, label="setpoint")
    if data.reference.t.size:
        ax.plot(data.reference.t, data.reference.y, color="0.5", lw=1, ls="--", label="reference (controller)")
    if data.estimate.t.size:
        ax.plot(data.estimate.t, data.estimate.y, color="tab:orange", lw=0.8, label="estimate")
    ax.plot(data.truth.t, data.truth.y, color="tab:blue", lw=1.2, label="true altitude")
    ax.set_ylabel("altitude [m]")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    axes[1].plot(data.thrust.t, data.thrust.y, color="tab:red", lw=0.6)
    axes[1].set_ylabel("thrust command Tc")
    axes[1].set_ylim(-0.05, 1.05)
    axes[1].grid(alpha=0.3)
    if data.source_t.size:
        idx = [order.index(s) if s in order else -1 for s in data.source]
        axes[2].step(data.source_t, idx, where="post", color="tab:green")
    axes[2].set_yticks(range(-1, len(order)), ["none", *order])
    axes[2].set_ylabel("active source")
    axes[2].set_xlabel("time [s]")
    axes[2].grid(alpha=0.3)
    for t, _src in scenario.switches:
        for a in axes:
            a.axvline(t, color="tab:green", lw=0.6, ls=":")
    # the flight only: in real time the nodes also run before the start and after the end
    axes[2].set_xlim(-0.5, scenario.end_s + 0.5)
    fig.suptitle(f"altitude_lqg demo: take-off, hover, {scenario.step_m:g} m step, source switches")
    fig.tight_layout()
    paths.append(out / "flight.png")
    fig.savefig(paths[-1], dpi=110, metadata=metadata)
    plt.close(fig)

    first_switch = scenario.switches[0][0] if scenario.switches else scenario.end_s
    t0, t1 = scenario.step_s - 1.0, min(first_switch, scenario.step_s + 15.0)
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    held = _held(data.setpoint, t0, t1)
    ax[0].step(held.t - scenario.step_s, held.y, where="post", color="k", lw=1, label="setpoint")
    for s, label, kw in (
        (data.estimate, "estimate", {"color": "tab:orange", "lw": 0.8}),
        (data.truth, "true altitude", {"color": "tab:blue", "lw": 1.2}),
    ):
        sel = (s.t >= t0) & (s.t <= t1)
        ax[0].plot(s.t[sel] - scenario.step_s, s.y[sel], label=label, **kw)
    ax[0].set_ylabel("altitude [m]")
    ax[0].legend(fontsize=8)
    ax[0].grid(alpha=0.3)
    sel = (data.thrust.t >= t0) & (data.thrust.t <= t1)
    ax[1].plot(data.thrust.t[sel] - scenario.step_s, data.thrust.y[sel], color="tab:red", lw=0.6)
    ax[1].set_ylabel("thrust command Tc")
    ax[1].set_xlabel("time after the step [s]")
    ax[1].grid(alpha=0.3)
    fig.suptitle(f"{scenario.step_m:g} m step (cf. the paper's Fig. 12)")
    fig.tight_layout()
    paths.append(out / "step.png")
    fig.savefig(paths[-1], dpi=110, metadata=metadata)
    plt.close(fig)

    n = max(1, len(scenario.switches))
    fig, axes = plt.subplots(2, n, figsize=(5 * n, 6), squeeze=False, sharey="row")
    for k, (ts, src) in enumerate(scenario.switches):
        w0, w1 = ts - 3.0, ts + 5.0
        for s, label, kw in (
            (data.estimate, "estimate", {"color": "tab:orange", "lw": 0.8}),
            (data.truth, "true altitude", {"color": "tab:blue", "lw": 1.2}),
        ):
            sel = (s.t >= w0) & (s.t <= w1)
            axes[0][k].plot(s.t[sel] - ts, s.y[sel], label=label, **kw)
        axes[0][k].axhline(scenario.setpoint(ts), color="k", lw=0.8)
        axes[0][k].set_title(f"switch to {src} at {ts:g} s")
        sel = (data.thrust.t >= w0) & (data.thrust.t <= w1)
        axes[1][k].plot(data.thrust.t[sel] - ts, data.thrust.y[sel], color="tab:red", lw=0.6)
        axes[1][k].set_xlabel("time after the switch request [s]")
        for a in (axes[0][k], axes[1][k]):
            a.axvline(0.0, color="tab:green", lw=0.6, ls=":")
            a.grid(alpha=0.3)
    axes[0][0].set_ylabel("altitude [m]")
    axes[0][0].legend(fontsize=8)
    axes[1][0].set_ylabel("thrust command Tc")
    fig.tight_layout()
    paths.append(out / "switches.png")
    fig.savefig(paths[-1], dpi=110, metadata=metadata)
    plt.close(fig)
    return paths


def _fmt(v: object, unit: str = "", digits: int = 3) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.{digits}g}{unit}"
    return f"{v}{unit}"


def _lost_text(lost: dict[str, int]) -> str:
    return ", ".join(f"{n} on {topic}" for topic, n in sorted(lost.items())) if lost else "none"


def write_summary(summary: dict[str, object], out: Path) -> tuple[Path, Path]:
    """summary.json (everything) and summary.md (the same figures as tables)."""
    js = out / "summary.json"
    js.write_text(json.dumps(summary, indent=2, default=float) + "\n")
    f = summary["figures"]
    run = summary["run"]
    lines = [
        "# altitude_lqg demo",
        "",
        f"Mode: {run['mode']}, plant: {run['plant_draw']} (seed {run['seed']}), first source: {run['first_source']}, "
        f"simulated {_fmt(run['sim_s'], ' s')} in {_fmt(run['wall_s'], ' s')} wall "
        f"(real-time factor {_fmt(run['real_time_factor'])}). Bag: `{run['bag']}`.",
        "",
        "## Take-off and step (true altitude)",
        "",
        "| manoeuvre | step | overshoot | rise 10-90 % | settling (band) | command while airborne: min / max "
        "| commands at an in-flight limit |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in ("takeoff", "step"):
        s = f[name]
        lines.append(
            f"| {name} | {_fmt(s['step_m'], ' m')} | {_fmt(s['overshoot_pct'], ' %')} | {_fmt(s['rise_time_s'], ' s')} "
            f"| {_fmt(s['settling_time_s'], ' s')} (+-{_fmt(s.get('band_m'), ' m')}) | "
            f"{_fmt(s.get('u_min_airborne'), '')} / {_fmt(s.get('u_max_airborne'), '')} | "
            f"{_fmt(s.get('limit_samples'), '')} |"
        )
    lines += [
        "",
        "## Hover (true altitude minus setpoint; thrust command quality)",
        "",
        "| source | window | RMS | mean | max abs | command std | largest step | above 10 Hz |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for h in f["hover"]:
        hf = h.get("u_hf_fraction")
        lines.append(
            f"| {h['source']} | {h['from_s']:g}-{h['to_s']:g} s | {_fmt(h['rms_m'], ' m')} | "
            f"{_fmt(h['mean_error_m'], ' m')} | {_fmt(h['max_abs_error_m'], ' m')} | {_fmt(h.get('u_std'), '')} | "
            f"{_fmt(h.get('u_step_max'), '')} | {_fmt(None if hf is None else 100 * hf, ' %')} |"
        )
    lines += ["", "## Source switches (SetParameters on /altitude_controller)", ""]
    lines.append(
        "| to | accepted | reported active | after | mean altitude shift | mean thrust shift | estimate jump "
        "| max abs dev. |"
    )
    lines.append("|---|---|---|---|---|---|---|---|")
    for s in f["switches"]:
        lines.append(
            f"| {s['source']} | {s.get('successful')} | {s['active_after']} "
            f"| {_fmt(s['first_reported_after_s'], ' s')} | {_fmt(s['mean_altitude_shift_m'], ' m')} "
            f"| {_fmt(s['mean_thrust_shift'])} | {_fmt(s['estimate_jump_m'], ' m')} "
            f"| {_fmt(s['max_abs_deviation_after_m'], ' m')} |"
        )
    r = f["controller_rate"]
    lines += [
        "",
        "## Controller rate",
        "",
        f"Recorded: {r['thrust_messages']} thrust commands (the simulator counted {_fmt(r['simulator_commands'])}; "
        f"lost in transport, by publisher sequence gaps: {_lost_text(r['recorder_lost'])}), "
        f"{_fmt(r['commands_per_s'], ' per second', 4)} of {run['clock']} time. "
        f"The controller's own tick statistics (wall clock): {_fmt(r['tick_rate_hz_wall'], ' Hz', 4)}, "
        f"period p50 {_fmt(r['tick_period_p50_ms'], ' ms')}, p99 {_fmt(r['tick_period_p99_ms'], ' ms')}, "
        f"max {_fmt(r['tick_period_max_ms'], ' ms')}, missed deadlines {_fmt(r['tick_missed_deadlines'])}, "
        f"compute p50 {_fmt(r['tick_compute_p50_us'], ' us')}, p99 {_fmt(r['tick_compute_p99_us'], ' us')}"
        + (
            " (in lockstep the tick rate is the simulation speed, not a deadline).\n"
            if run["mode"] == "lockstep"
            else ".\n"
        ),
        "Plots: `flight.png`, `step.png`, `switches.png`. Node logs: `logs/`.",
        "",
    ]
    md = out / "summary.md"
    md.write_text("\n".join(lines))
    return js, md
