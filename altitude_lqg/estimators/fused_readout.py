"""What the fused estimator reports on /diagnostics: its state, counters and each source's health (keys as the
LTR estimator's where they carry over)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from altitude_lqg.estimation.fusion_filter import SCHEDULE_CLASSES
from altitude_lqg.estimation.innovation_monitor import VERDICTS
from altitude_lqg.estimation.validation import REASONS
from altitude_lqg.flight.phases import LANDED
from altitude_lqg.plant.sensors import SOURCES

if TYPE_CHECKING:
    from altitude_lqg.estimators.fused import FusedEstimator


class FusedReadout:
    """The diagnostics of a :class:`~altitude_lqg.estimators.fused.FusedEstimator`."""

    def __init__(self, est: FusedEstimator) -> None:
        self.est = est

    def status(self, now_s: float) -> dict[str, object]:
        """Everything the diagnostics report, as plain values (keys as the LTR estimator's where they carry over)."""
        est = self.est
        core, f = est.core, est.filter
        z, v, thrust, x_i = est.state_vector()
        landed = est.flight.phase == LANDED
        out: dict[str, object] = {
            "estimator": est.kind,
            "requested_source": est.requested,
            "active_source": est.active or "none",
            "initialised": bool(f.known(est.active)) if est.active else False,
            "failsafe": est.info.failsafe,
            "fallback": est.active is not None and est.active != est.requested,
            "fallbacks": est.fallbacks,
            "switches": est.switches,
            "failsafe_entries": est.failsafe_entries,
            "setpoint_m": est._setpoint_m,
            "reference_m": float(est.flight.traj.r),
            "z_hat_m": z,
            "v_hat_mps": v,
            "thrust_hat_n": thrust,
            "integrator_m_s": x_i,
            "thrust_cmd": est.u,
            "saturated": est.info.saturated,
            "setpoints_rejected": est.setpoints_rejected,
            "setpoints_clamped": est.setpoints_clamped,
            "u_hover": float(est.flight.hover_command()),
            "clock_jumps": est.clock.clock_jumps,
            "phase": est.phase,
            "disturbance_n": float(f.disturbance_n),
            "model_resets": est.model_resets,
            "frame_resets": int(core.frame_resets[0]),
            "adaptation_level": float(core.adaptation.w[0]),
            "adaptation_evidence": float(core.adaptation.evidence[0]),
            "adaptation_rises": int(core.adaptation.rises[0]),
            "schedule_class": SCHEDULE_CLASSES[int(f.cls[0])],
            "frame_std_m": float(f.frame_std_m()) if landed else float(core.frame_std[0]),
            "z_std_m": float(f.state_std(0)),
            "px4_hold": est.held,
            "holds": est.holds,
        }
        healthy = core.healthy(now_s)
        mon = core.monitor.counts
        for k, name in enumerate(SOURCES):
            val = est.valid[name]
            age = now_s - val.last_arrival
            out[f"{name}.age_s"] = age if math.isfinite(age) else -1.0
            out[f"{name}.healthy"] = bool(healthy[k, 0])
            out[f"{name}.accepted"] = val.accepted
            out[f"{name}.applied"] = int(core.applied[k, 0])
            out[f"{name}.offset_m"] = float(f.bias_m(name)) if f.known(name) else 0.0
            out[f"{name}.bias_std_m"] = float(f.bias_std_m(name))
            out[f"{name}.faults"] = int(core.faults[k, 0])
            for reason in REASONS:
                out[f"{name}.rejected.{reason}"] = val.rejected[reason]
            out[f"{name}.rejected.gated"] = int(mon["gated"][k, 0] + mon["fault"][k, 0])
            for verdict in VERDICTS[2:]:
                out[f"{name}.{verdict}s"] = int(mon[verdict][k, 0])
        for k, name in ((k, s) for k, s in enumerate(SOURCES) if est.fuses_velocity(s)):
            out[f"{name}.velocity_applied"] = int(core.velocity_applied[k, 0])
            for reason in REASONS:
                out[f"{name}.velocity_rejected.{reason}"] = est.velocity_valid[name].rejected[reason]
            out[f"{name}.velocity_rejected.gated"] = int(core.velocity_gated[k, 0])
        return out
