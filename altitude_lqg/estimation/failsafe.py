"""The LTR estimator's failsafe and multi-period prediction: dead-reckoning with no source left.

A mixin of :class:`~altitude_lqg.estimators.ltr.AltitudeEstimator` (its module docstring describes the
behaviour): the observer's prediction over several design periods with a held command (a late tick, a
stall, the failsafe), the failsafe command itself and the rate-limited reference.
"""

from __future__ import annotations

import math

FAILSAFE_BRAKE_TIME_S = 0.5  # failsafe: time constant of the velocity loop on the dead-reckoned velocity
HOVER_CORRECTION_MAX = 0.25  # failsafe: largest deviation of the learnt hover command from trim believed


class FailsafeMixin:
    """Held-command prediction, the failsafe command and the reference rate limit."""

    def _hold_previous(self, periods: int) -> None:
        """Advance over ``periods`` design periods in which the plant held the last command."""
        if self.info.failsafe:
            self._hold(self.u, periods, integrate=False, u_ref=self._fs_u_ref)
        else:
            self._hold(self.u, periods, integrate=True)

    def _hold(self, u: float, periods: int, integrate: bool, u_ref: float | None = None) -> None:
        """Observer prediction over ``periods`` design periods with the applied command u held;
        with ``integrate`` also the integrator of eq. (9) (as DigitalController.update does).
        ``u_ref``: the command the model takes as hover (default the design trim)."""
        ctl = self.ctl
        p = self._phi
        g0, g1, g2 = self._gam
        du = u - (self.gains.u_trim if u_ref is None else u_ref)
        z, v, d = ctl.z, ctl.v, ctl.dt_n
        for _ in range(periods):
            z, v, d = (
                p[0] * z + p[1] * v + p[2] * d + g0 * du,
                p[3] * z + p[4] * v + p[5] * d + g1 * du,
                p[6] * z + p[7] * v + p[8] * d + g2 * du,
            )
        ctl.z, ctl.v, ctl.dt_n = z, v, d
        if integrate:
            rf = ctl.r_filtered if ctl.r_filtered is not None else self._r_m
            ctl.x_i = ctl.x_i + self.gains.dt * periods * (
                (rf - ctl.y_last) + self.gains.anti_windup_gain * (u - ctl.u_cmd)
            )

    def _failsafe(self, now_s: float, periods: int) -> float:
        """No usable source. In flight: brake to a slow descent on the dead-reckoned velocity for
        ``failsafe_dead_reckoning_s``, then ramp to the hover command minus ``failsafe_margin``; the
        observer keeps predicting with the applied command, so the estimate stays continuous.
        Before the first measurement: ramp from trim to ``u_trim - failsafe_margin``."""
        cfg = self.config
        if self._fs_since is None:
            self._fs_since = now_s
            self._fs_ramp_start = now_s
            self._fs_from_u = self._clip(self.u if math.isfinite(self.u) else self.gains.u_trim)
        self.failsafe_ticks += 1
        if not self.initialised:
            frac = min(1.0, (now_s - self._fs_since) / cfg.failsafe_ramp_s)
            return self._clip(self._fs_from_u + frac * (self._u_failsafe - self._fs_from_u))
        ctl = self.ctl
        # the learnt hover command, bounded (Table 1's heaviest corner needs about +0.19 over trim); the
        # model dead-reckons around it, so its velocity is consistent with the real vehicle's trim
        u_trim = self.gains.u_trim
        u_hover = min(max(self.u_hover, u_trim - HOVER_CORRECTION_MAX), u_trim + HOVER_CORRECTION_MAX)
        elapsed = now_s - self._fs_since
        if elapsed < cfg.failsafe_dead_reckoning_s:
            u = self._clip(u_hover - self._k_brake * (ctl.v + cfg.failsafe_descent_mps))
            self._fs_from_u = u
            self._fs_ramp_start = now_s
        else:
            frac = min(1.0, (now_s - self._fs_ramp_start) / cfg.failsafe_ramp_s)
            target = u_hover - cfg.failsafe_margin
            u = self._clip(self._fs_from_u + frac * (target - self._fs_from_u))
        if not (math.isfinite(u)):
            u = self._u_failsafe
        self._fs_u_ref = u_hover
        self._hold(u, periods, integrate=False, u_ref=u_hover)
        return u

    def _advance_reference(self, dt: float) -> None:
        target = self._setpoint_m
        rate = self.config.max_climb_rate_mps
        if rate <= 0 or not self.initialised:
            self._r_m = target
            return
        step = rate * dt
        self._r_m += min(max(target - self._r_m, -step), step)
