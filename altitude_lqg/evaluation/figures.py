"""Figures of the evaluation (matplotlib, Agg): Monte Carlo overlay (Fig. 10), steps (Fig. 9/12), gusts."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from altitude_lqg.evaluation.ltr_loop import CONTROLLERS, EvaluationReport

LABELS = {"lqg_ltr": "LQG/LTR", "baseline": "PX4-style baseline"}
COLORS = {"lqg_ltr": "tab:blue", "baseline": "tab:orange"}


def monte_carlo_figure(report: EvaluationReport, path: Path) -> Path:
    """Fig. 10-like: altitude of every kept draw (corners first) for both controllers, side by side."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, kind in zip(axes, CONTROLLERS, strict=True):
        mc = report.mc[kind]
        for z in mc.z:
            ax.plot(mc.t, z, color=COLORS[kind], lw=0.5, alpha=0.25)
        ax.plot(mc.t, mc.r, "k--", lw=1.0, label="reference")
        s = mc.summary
        ax.set_title(
            f"{LABELS[kind]}: {len(mc.z)} of {s['draws']} draws\n"
            f"stable {100 * (s['stable_fraction'] or 0):.1f} %, overshoot max {_pct(s['overshoot_max'])}",
            fontsize=9,
        )
        ax.set_xlabel("t [s]")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("altitude z [m]")
    axes[0].legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def steps_figure(report: EvaluationReport, path: Path) -> Path:
    """Fig. 9 / Fig. 12: nominal 1 m and 5 m steps, altitude and thrust command, both controllers."""
    names = list(report.step_traces)
    fig, axes = plt.subplots(2, len(names), figsize=(5.5 * len(names), 6), sharex="col", squeeze=False)
    for col, name in enumerate(names):
        for kind in CONTROLLERS:
            tr = report.step_traces[name][kind]
            axes[0, col].plot(tr.t, tr.z, color=COLORS[kind], lw=1.0, label=LABELS[kind])
            axes[1, col].plot(tr.t, tr.u, color=COLORS[kind], lw=0.6, alpha=0.8, label=LABELS[kind])
        tr = report.step_traces[name][CONTROLLERS[0]]
        axes[0, col].plot(tr.t, tr.r, "k--", lw=1.0, label="reference")
        axes[0, col].set_title(f"nominal plant, {name.replace('step_', '')} step, process + sensor noise", fontsize=9)
        axes[0, col].set_ylabel("z [m]")
        axes[1, col].set_ylabel("thrust command Tc [-]")
        axes[1, col].set_xlabel("t [s]")
        for ax in axes[:, col]:
            ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def gust_figure(report: EvaluationReport, path: Path) -> Path:
    """The nominal plant in the gust of the table that moves the air furthest: altitude deviation, wind."""
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for kind in CONTROLLERS:
        tr = report.gust_traces[kind]
        ax0.plot(tr.t, tr.z - tr.r, color=COLORS[kind], lw=0.8, label=LABELS[kind])
    tr = report.gust_traces[CONTROLLERS[0]]
    ax1.plot(tr.t, tr.wind_mps, "k", lw=1.0)
    ax0.set_ylabel("z - r [m]")
    ax1.set_ylabel("vertical wind [m/s]")
    ax1.set_xlabel("t [s]")
    ax0.set_title("1-cosine gust, nominal plant hovering at 10 m", fontsize=9)
    ax0.legend(fontsize=8)
    for ax in (ax0, ax1):
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.1f} %"


def write_figures(report: EvaluationReport, out_dir: Path) -> list[Path]:
    """Write every figure into out_dir; returns the paths."""
    paths = [
        monte_carlo_figure(report, out_dir / "monte_carlo.png"),
        steps_figure(report, out_dir / "steps.png"),
    ]
    if report.gust_traces:
        paths.append(gust_figure(report, out_dir / "gust.png"))
    return paths
