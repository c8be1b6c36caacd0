"""What both estimators share: the setpoint with its altitude limits, and the tick clock.

:class:`SetpointMixin` keeps the altitude setpoint inside ``config.min_altitude_m`` and
``config.max_altitude_m`` (a NaN is rejected, an out-of-range value clamped, both counted);
:class:`TickClock` turns tick times into whole design periods (1 in lockstep and on time, more after a
late or starved timer) and re-synchronises after a clock jump instead of extrapolating the model.
"""

from __future__ import annotations

import math


class SetpointMixin:
    """``set_setpoint`` / ``setpoint_m`` over ``self.config``'s altitude limits (counters on ``self``)."""

    config: object
    _setpoint_m: float
    setpoints_rejected: int
    setpoints_clamped: int

    def set_setpoint(self, altitude_m: float) -> str | None:
        """New altitude setpoint [m]; returns a reason if rejected ('non_finite') or 'clamped'."""
        if not math.isfinite(altitude_m):
            self.setpoints_rejected += 1
            return "non_finite"
        lo, hi = self.config.min_altitude_m, self.config.max_altitude_m  # type: ignore[attr-defined]
        if altitude_m < lo or altitude_m > hi:
            self.setpoints_clamped += 1
            self._setpoint_m = min(max(altitude_m, lo), hi)
            return "clamped"
        self._setpoint_m = float(altitude_m)
        return None

    @property
    def setpoint_m(self) -> float:
        return self._setpoint_m


MAX_PERIODS = 1000  # a gap longer than this many design periods (1 s at 1 kHz) is a clock jump, not a stall


class TickClock:
    """Model time in whole design periods of ``dt`` [s]; counts multi-period ticks and clock jumps."""

    def __init__(self, dt: float, events: list[str]) -> None:
        self.dt = float(dt)
        self.events = events
        self.model_t: float | None = None
        self.clock_jumps = 0
        self.multi_period_ticks = 0

    def periods(self, now_s: float) -> int:
        """Design periods covered by the tick at ``now_s`` (>= 1)."""
        if self.model_t is None:
            self.model_t = now_s
            return 1
        n = round((now_s - self.model_t) / self.dt)
        if n > MAX_PERIODS or n < -5:
            self.clock_jumps += 1
            self.events.append(f"tick clock jumped by {now_s - self.model_t:+.3f} s; model time re-synchronised")
            self.model_t = now_s
            return 1
        n = max(n, 1)
        self.model_t += n * self.dt
        if n > 1:
            self.multi_period_ticks += 1
        return n
