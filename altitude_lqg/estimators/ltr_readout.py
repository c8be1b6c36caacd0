"""What the LTR estimator reports: its diagnostics and the variances of its estimate (the node's
/diagnostics and ``altitude_estimate`` covariance)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from altitude_lqg.estimators.ltr import AltitudeEstimator


class LtrReadout:
    """The read-out of an :class:`~altitude_lqg.estimators.ltr.AltitudeEstimator`."""

    def __init__(self, est: AltitudeEstimator) -> None:
        self.est = est

    def status(self, now_s: float) -> dict[str, object]:
        """Everything the diagnostics report, as plain values."""
        est = self.est
        out: dict[str, object] = {
            "requested_source": est.requested,
            "active_source": est.active or "none",
            "initialised": est.initialised,
            "failsafe": est.info.failsafe,
            "fallback": est.active is not None and est.active != est.requested,
            "fallbacks": est.fallbacks,
            "switches": est.switches,
            "failsafe_entries": est.failsafe_entries,
            "setpoint_m": est._setpoint_m,
            "reference_m": est._r_m,
            "z_hat_m": float(est.ctl.z),
            "v_hat_mps": float(est.ctl.v),
            "thrust_hat_n": float(est.ctl.dt_n + est.gains.hover_thrust_n),
            "integrator_m_s": float(est.ctl.x_i),
            "thrust_cmd": est.u,
            "saturated": est.info.saturated,
            "saturated_fraction": est.saturated_ticks / est.ticks if est.ticks else 0.0,
            "setpoints_rejected": est.setpoints_rejected,
            "setpoints_clamped": est.setpoints_clamped,
            "forced_accepts": est.forced_accepts,
            "model_accepts": est.model_accepts,
            "resyncs": est.resyncs,
            "u_hover": est.u_hover,
            "multi_period_ticks": est.clock.multi_period_ticks,
            "clock_jumps": est.clock.clock_jumps,
            "px4_hold": est.held,
            "holds": est.holds,
        }
        for name, s in est.sources.items():
            age = now_s - s.last_arrival
            out[f"{name}.age_s"] = age if math.isfinite(age) else -1.0
            out[f"{name}.healthy"] = est._healthy(s, now_s)
            out[f"{name}.accepted"] = s.accepted
            out[f"{name}.offset_m"] = s.offset_m
            out[f"{name}.offset_samples"] = s.offset_n
            out[f"{name}.faults"] = s.faults
            out[f"{name}.applied"] = s.applied
            out[f"{name}.offset_resets"] = s.offset_resets
            out[f"{name}.observer_gain"] = list(s.gain.l)
            for reason, n in s.rejected.items():
                out[f"{name}.rejected.{reason}"] = n
        return out

    def estimate_variances(self) -> tuple[float, float]:
        """(z [m^2], z' [(m/s)^2]) as the active source's observer design expects them: the steady-state error
        covariance just before a correction (what it grows to between samples) of that observer with its
        design noise (the LTR intensity and ``noise_std_m``), from the discrete Lyapunov equation of its error
        dynamics with the gain it flies; cached per gain. inf before the first measurement and with no source."""
        est = self.est
        if not est.initialised or est.active is None:
            return math.inf, math.inf
        import scipy.linalg

        from altitude_lqg.synthesis.design import _van_loan, design_continuous

        src = est.sources[est.active]
        g, scale = src.gain, src.settings.spec.input_noise_scale
        cache: dict[tuple, tuple[float, float]] = est.__dict__.setdefault("_variance_cache", {})
        key = (g.l, g.period_s, g.noise_std_m, scale)
        if key not in cache:
            d = design_continuous(est.gains.plant, est.gains.weights)
            phi, qd = _van_loan(d.a, d.weights.mu**2 * d.weights.qn + scale * (d.b @ d.b.T), g.period_s)
            gain = np.array(g.l).reshape(3, 1)
            # e[k+1] = phi (I - L C) e[k] - phi L v[k] + w[k], v ~ noise_std_m^2, w ~ Qd
            a_err = phi @ (np.eye(3) - gain @ d.c)
            drive = g.noise_std_m**2 * (phi @ gain @ gain.T @ phi.T) + qd
            p = scipy.linalg.solve_discrete_lyapunov(a_err, drive)
            cache[key] = (float(p[0, 0]), float(p[1, 1]))
        return cache[key]
