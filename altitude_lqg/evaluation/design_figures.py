"""PNG figures of the design report, after the paper's Figs. 5, 6, 7 and 9 (matplotlib, Agg backend).

Fig. 5: |L| of the LQR loop (state feedback, broken at the plant input) for q_I swept over [1e-2, 1],
        with bounds (14a) and (14b).
Fig. 6: |1 + L| of the LQG loop for mu swept over [1e-4, 1], bound (15), LQR loop dashed.
Fig. 7: |T| of the LQG loop for the same mu sweep, bound (19) 1/m(w).
Fig. 9: nominal 1 m step with process and measurement noise (offline simulation, barometer).
The chosen design is drawn bold; its 1 kHz sampled-data loop is drawn dotted up to Nyquist.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import control
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from altitude_lqg.analysis.robustness import (
    HIGH_BAND_RAD_S,
    LOW_BAND_RAD_S,
    continuous_loop,
    frequency_grid,
    inverse_uncertainty,
    response,
    sampled_loop,
)
from altitude_lqg.plant.model import PlantBox
from altitude_lqg.plant.sensors import DEFAULT_SENSORS
from altitude_lqg.sim.closed_loop import simulate, step_reference
from altitude_lqg.synthesis.design import ContinuousDesign, DesignWeights, DigitalGains, design_continuous

Q_I_SWEEP = tuple(np.logspace(-2, 0, 5))
MU_SWEEP = tuple(np.logspace(-4, 0, 5))
FIG9_PROCESS_NOISE_N = 1.0  # white force disturbance per tick [N], as the Fig. 9 simulation


def lqr_loop(design: ContinuousDesign) -> control.StateSpace:
    """L(s) = K (sI - A_aug)^-1 B_aug: the LQR loop broken at the plant input (full state measured)."""
    return control.ss(design.a_aug, design.b_aug, design.k[None, :], np.zeros((1, 1)))


def _db(x: np.ndarray) -> np.ndarray:
    return 20.0 * np.log10(np.maximum(np.abs(x), 1e-300))


def _setup(ax: plt.Axes, title: str, ylabel: str) -> None:
    ax.set_xscale("log")
    ax.set_xlabel("w [rad/s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)


def _sweep_colours(n: int) -> list:
    return [plt.cm.viridis(x) for x in np.linspace(0.0, 0.9, n)]


def fig5_lqr_loop(gains: DigitalGains, path: Path) -> Path:
    w = frequency_grid("continuous", n=400)
    fig, ax = plt.subplots(figsize=(7.5, 5))
    base = gains.weights
    for q_i, col in zip(Q_I_SWEEP, _sweep_colours(len(Q_I_SWEEP)), strict=True):
        d = design_continuous(gains.plant, dataclasses.replace(base, q_i=float(q_i)))
        ax.plot(w, _db(response(lqr_loop(d), w)), color=col, lw=1.0, label=f"q_I = {q_i:.3g}")
    chosen = design_continuous(gains.plant, base)
    ax.plot(w, _db(response(lqr_loop(chosen), w)), color="k", lw=2.5, label=f"chosen q_I = {base.q_i:.3g}")
    lo = w[w <= LOW_BAND_RAD_S]
    hi = w[w >= HIGH_BAND_RAD_S]
    ax.plot(lo, _db(10.0 / lo), "r--", lw=2, label="(14a) |L| > 10/w")
    ax.plot(hi, _db(20.0 / hi), "m--", lw=2, label="(14b) |L| < 20/w")
    _setup(ax, "Fig. 5: LQR loop |L(jw)|, q_I sweep", "|L| [dB]")
    ax.set_ylim(-80, 120)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _mu_sweep_figure(gains: DigitalGains, box: PlantBox, path: Path, which: str) -> Path:
    w = frequency_grid("continuous", n=400)
    ws = frequency_grid("sampled", gains.dt, n=400)
    fig, ax = plt.subplots(figsize=(7.5, 5))
    base = gains.weights

    def curve(loop: np.ndarray) -> np.ndarray:
        return _db(1.0 + loop) if which == "S" else _db(loop / (1.0 + loop))

    for mu, col in zip(MU_SWEEP, _sweep_colours(len(MU_SWEEP)), strict=True):
        d = design_continuous(gains.plant, dataclasses.replace(base, mu=float(mu)))
        ax.plot(w, curve(response(continuous_loop(d), w)), color=col, lw=1.0, label=f"mu = {mu:.3g}")
    chosen = design_continuous(gains.plant, base)
    ax.plot(w, curve(response(continuous_loop(chosen), w)), color="k", lw=2.5, label=f"chosen mu = {base.mu:.3g}")
    ax.plot(ws, curve(response(sampled_loop(gains), ws)), color="orange", lw=1.5, ls=":", label="chosen, 1 kHz sampled")
    ax.plot(w, curve(response(lqr_loop(chosen), w)), "k--", lw=1.2, label="LQR (full state)")
    if which == "S":
        ax.axhline(-3.0, color="r", ls="--", lw=2, label="(15) |1+L| > -3 dB")
        _setup(ax, "Fig. 6: LQG loop |1 + L(jw)|, mu sweep", "|1 + L| [dB]")
        ax.set_ylim(-30, 60)
    else:
        ax.plot(w, _db(inverse_uncertainty(box, w)), "r--", lw=2, label="(19) 1/m(w), 16 corners")
        _setup(ax, "Fig. 7: LQG loop |T(jw)|, mu sweep", "|T| [dB]")
        ax.set_ylim(-80, 30)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fig9_step(gains: DigitalGains, path: Path, seed: int = 1) -> Path:
    """Nominal plant in hover at 1 m, 1 m step at 1 s, barometer (50 Hz, 5 cm) and process noise."""
    sensor = DEFAULT_SENSORS["pressure"]
    res = simulate(
        gains.plant,
        gains,
        9.0,
        step_reference(1.0, 1.0, 2.0),
        sensor=sensor,
        seed=seed,
        z0_m=1.0,
        process_noise_n=FIG9_PROCESS_NOISE_N,
    )
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.5, 6), sharex=True, height_ratios=[2, 1])
    ax1.plot(res.t, res.r, "k--", lw=1, label="reference")
    ax1.plot(res.t, res.z_hat[0], color="tab:orange", lw=0.8, alpha=0.8, label="estimate")
    ax1.plot(res.t, res.z[0], color="tab:blue", lw=1.5, label="altitude")
    ax1.set_ylabel("z [m]")
    ax1.set_title(
        f"Fig. 9: nominal 1 m step, barometer {sensor.rate_hz:g} Hz / {sensor.noise_std_m * 100:g} cm, "
        f"process noise {FIG9_PROCESS_NOISE_N:g} N"
    )
    ax1.grid(True, alpha=0.3)
    ax1.legend(fontsize=8)
    ax2.plot(res.t, res.u[0], lw=0.8)
    ax2.set_ylabel("Tc [-]")
    ax2.set_xlabel("t [s]")
    ax2.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_figures(gains: DigitalGains, box: PlantBox, out_dir: str | Path) -> list[Path]:
    """All four figures of ``gains``' design into ``out_dir``; returns the PNG paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [
        fig5_lqr_loop(gains, out / "fig5_lqr_loop.png"),
        _mu_sweep_figure(gains, box, out / "fig6_sensitivity.png", "S"),
        _mu_sweep_figure(gains, box, out / "fig7_complementary.png", "T"),
        fig9_step(gains, out / "fig9_step.png"),
    ]


__all__ = ["MU_SWEEP", "Q_I_SWEEP", "DesignWeights", "lqr_loop", "write_figures"]
