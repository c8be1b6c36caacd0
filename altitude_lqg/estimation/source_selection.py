"""The LTR estimator's sources: run-time state, offsets, gating, cross-checks, selection and fallback.

A mixin of :class:`~altitude_lqg.estimators.ltr.AltitudeEstimator` (it works on the estimator's state; the
module docstring there describes the behaviour): each source's sample at the tick (``_apply``: the active
source corrects the observer, an inactive one learns its offset), the cross-check of a large innovation
against the other sources (``_corroborated``), the first initialisation, faults, health and the selection
of the active source with its fallbacks and bumpless frame hand-over (``_select``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from altitude_lqg.estimation.validation import SampleValidator
from altitude_lqg.synthesis.design import ObserverGain

if TYPE_CHECKING:
    from altitude_lqg.estimators.ltr import SourceSettings

# A source's offset is learnt only against an active source at most this many times noisier: an
# estimate flown on GPS (1 m) wanders by tens of centimetres, and barometer or SLAM offsets learnt
# against it would carry that error into the frame for good after switching back (measured by
# test_estimator.py::test_frame_returns_after_flying_on_gps and scripts/soak.py).
OFFSET_LEARN_NOISE_RATIO = 10.0
# Switching from such a noisy source to a precise one takes the frame error over (bumpless) and
# returns it to the precise source's own offset with this time constant [s].
OFFSET_SLEW_S = 10.0


class _Source:
    """Run-time state of one source."""

    def __init__(self, name: str, settings: SourceSettings, gain: ObserverGain) -> None:
        self.name = name
        self.settings = settings
        self.gain = gain
        self.alpha_min = 1.0 - math.exp(-settings.spec.period_s / settings.offset_time_constant_s)
        self.valid = SampleValidator(settings.timeout_s, settings.freeze_samples)  # arrival checks, freshness
        self.offset_m = 0.0
        self.offset_n = 0
        self.gate_streak = 0
        self.faulted = False
        self.applied = 0
        self.offset_resets = 0
        self.faults = 0
        # latest (y - b) - z_hat of this source at arrival, for cross-checking the sources
        self.residual_m = math.nan
        self.residual_t = -math.inf
        self.slew_m = 0.0  # part of offset_m taken over from a noisier source at a switch, decaying

    def fresh(self, now: float) -> bool:
        return self.valid.fresh(now)

    @property
    def last_arrival(self) -> float:
        return self.valid.last_arrival

    @last_arrival.setter
    def last_arrival(self, t: float) -> None:
        self.valid.last_arrival = t

    @property
    def fresh_since(self) -> float:
        return self.valid.fresh_since

    @fresh_since.setter
    def fresh_since(self, t: float) -> None:
        self.valid.fresh_since = t

    @property
    def accepted(self) -> int:
        return self.valid.accepted

    @property
    def rejected(self) -> dict[str, int]:
        return self.valid.rejected

    def set_settings(self, settings: SourceSettings) -> None:
        self.settings = settings
        self.valid.timeout_s = settings.timeout_s
        self.valid.freeze_samples = settings.freeze_samples
        self.alpha_min = 1.0 - math.exp(-settings.spec.period_s / settings.offset_time_constant_s)

    def reset_offset(self) -> None:
        self.offset_m = 0.0
        self.offset_n = 0
        self.gate_streak = 0
        self.residual_t = -math.inf
        self.slew_m = 0.0


class SourceSelection:
    """Per-source gating, offsets, faults and the active-source selection (see the module docstring)."""

    def _apply(self, s: _Source, y: float, now_s: float) -> None:
        ctl = self.ctl
        if not self.initialised:
            if self.active is not None and s.name == self.active:
                self._initialise(s, y)
            return
        cfg = self.config
        if s.name == self.active:
            e = (y - s.offset_m) - ctl.z
            if self._resync:
                self._resync = False
                if s.offset_n == 0:
                    s.offset_n = 1
                if abs(e) > cfg.gate_sigma * s.gain.innovation_std_m:
                    ctl.shift(e)  # the dead-reckoned altitude drifted: take the measurement's
                    self.resyncs += 1
                    self.events.append(f"estimate re-synchronised to {s.name} by {e:+.3f} m")
                self._gate_open_at = now_s + cfg.gate_settle_s
                e = (y - s.offset_m) - ctl.z
            s.residual_m, s.residual_t = e, now_s
            if (
                now_s >= self._gate_open_at
                and abs(e) > cfg.gate_sigma * s.gain.innovation_std_m
                and not self._corroborated(s, e, now_s)
            ):
                s.rejected["gated"] += 1
                s.gate_streak += 1
                if s.gate_streak >= cfg.gate_max_consecutive:
                    self._fault(s, now_s)
                return
            s.gate_streak = 0
            self.active_residual_m = e
            ctl.correct(y - s.offset_m, s.gain)
            if s.slew_m:
                step = s.slew_m * min(1.0, s.settings.spec.period_s / OFFSET_SLEW_S)
                if abs(s.slew_m - step) < 1e-4:
                    step = s.slew_m
                s.offset_m -= step
                s.slew_m -= step
            if s.settings.integrate_estimate:
                ctl.y_last = ctl.z
            s.applied += 1
            return
        # inactive source: learn its offset against the current estimate (not against a dead-reckoned one)
        if self.active is None:
            return
        if s.offset_n > 0:
            s.residual_m, s.residual_t = y - s.offset_m - ctl.z, now_s
        # offsets are learnt against the active sensor (the estimate plus its latest accepted
        # innovation), so an estimate error (model error, a stalled controller) that moves the
        # estimate off every sensor alike does not leak into the offsets, and the sources stay
        # comparable with each other; against a much noisier active source they are not learnt
        d = y - ctl.z - self.active_residual_m
        noisier = self.sources[self.active].settings.spec.noise_std_m
        if s.offset_n >= cfg.min_switch_samples and noisier > OFFSET_LEARN_NOISE_RATIO * s.settings.spec.noise_std_m:
            return  # keep the offset learnt against a precise reference (see OFFSET_LEARN_NOISE_RATIO)
        if s.offset_n >= 10 and self.active is not None:
            active_std = self.sources[self.active].gain.innovation_std_m
            gate = cfg.gate_sigma * math.hypot(s.settings.spec.noise_std_m, active_std)
            if abs(d - s.offset_m) > gate:
                s.rejected["gated"] += 1
                s.gate_streak += 1
                if s.gate_streak >= cfg.gate_max_consecutive:
                    s.offset_resets += 1
                    s.reset_offset()
                    self.events.append(f"{s.name}: {cfg.gate_max_consecutive} samples off its offset, re-learning it")
                return
        s.gate_streak = 0
        s.faulted = False
        s.offset_n += 1
        alpha = max(1.0 / s.offset_n, s.alpha_min)
        s.offset_m += alpha * (d - s.offset_m)
        s.applied += 1

    def _corroborated(self, s: _Source, e: float, now_s: float) -> bool:
        """Whether the other sources see the active one's large innovation too.

        A sensor fault is one sensor's; a model error (a Table 1 corner far from the design plant, at
        full thrust 8 m/s^2 off) moves the estimate away from every sensor alike. So a gated sample is
        accepted when every other recent, aligned, healthy source has a residual within its gate of e.
        """
        cfg = self.config
        others = [
            o
            for o in self.sources.values()
            if o is not s
            and not o.faulted
            and o.offset_n >= cfg.min_switch_samples
            and now_s - o.residual_t <= max(3.0 * o.settings.spec.period_s, 0.5)
        ]
        if not others:
            return False
        for o in others:
            tol = cfg.gate_sigma * math.hypot(s.gain.innovation_std_m, o.settings.spec.noise_std_m)
            if abs(e - o.residual_m) > tol:
                return False
        self.model_accepts += 1
        return True

    def _initialise(self, s: _Source, y: float) -> None:
        """First estimate (or re-initialisation after failsafe) from source s: z = y - b_s."""
        ctl = self.ctl
        # after a failsafe keep the integrator (it holds the trim correction) and start from the thrust
        # being commanded; at the very first initialisation start at hover trim (the paper's guess)
        x_i = ctl.x_i if self._ever_initialised else 0.0
        thrust_n = self.u * self.gains.thrust_max_n if self._ever_initialised else None
        ctl.reset(z=y - s.offset_m, v=0.0, thrust_n=thrust_n, x_i=x_i)
        if s.offset_n == 0:
            s.offset_n = self.config.min_switch_samples  # defines the frame: as good as a learnt offset
        self.initialised = True
        self._ever_initialised = True
        self._gate_open_at = -math.inf
        self.events.append(f"estimate initialised from {s.name} at {y - s.offset_m:.3f} m")

    def _fault(self, s: _Source, now_s: float) -> None:
        others = [n for n in self.config.source_priority if n != s.name and self._healthy(self.sources[n], now_s)]
        if not others:
            # nothing to fall back to: the model is more likely wrong than the only sensor (a vehicle heavier
            # than the design on the ground: the estimate climbs away from it). Accepting one sample does not
            # pull the slow observer back; take the measurement's altitude, as after a failsafe, and let the
            # observer settle without the gate
            self.forced_accepts += 1
            s.gate_streak = 0
            self._resync = True
            self.events.append(
                f"{s.name}: innovation gate exceeded with no other source; taking its altitude again"
            )
            return
        s.faults += 1
        s.faulted = True
        s.fresh_since = now_s  # if it was requested, it takes over again only after recovery_s
        s.reset_offset()
        self.events.append(f"{s.name}: {self.config.gate_max_consecutive} gated samples in a row, source faulted")

    def _healthy(self, s: _Source, now_s: float) -> bool:
        if s.faulted or not s.fresh(now_s):
            return False
        # a source without a learnt offset can only serve to initialise the estimate
        return s.offset_n > 0 or not self.initialised or s.name == self.active or self.active is None

    def _select(self, now_s: float) -> None:
        req = self.sources[self.requested]
        active = self.sources.get(self.active) if self.active else None
        target: str | None
        # a planned switch (user request, recovery) waits until the source's offset is averaged over
        # min_switch_samples samples; a fallback takes any source with a learnt offset
        ready = not self.initialised or self.active == req.name or req.offset_n >= self.config.min_switch_samples
        if (
            self._healthy(req, now_s)
            and ready
            and (
                self.active == req.name
                or self._user_switch
                or not self.initialised
                or now_s - req.fresh_since >= self.config.recovery_s
            )
        ):
            target = req.name
        elif active is not None and self._healthy(active, now_s):
            target = active.name
        else:
            target = next((n for n in self.config.source_priority if self._healthy(self.sources[n], now_s)), None)
        if self._user_switch and target == self.requested:
            self._user_switch = False
        if target == self.active:
            return
        old = self.active
        self.active = target
        self.active_residual_m = 0.0  # the new source's offset was learnt against the old one's residual
        if target is None:
            if self.initialised:
                self.failsafe_entries += 1
                self._fs_since = None
                self.events.append(f"no altitude source left (last: {old}): failsafe, braking to a slow descent")
            return
        new = self.sources[target]
        new.gate_streak = 0
        if (
            old is not None
            and self.initialised
            and new.offset_n > 0
            and self.sources[old].settings.spec.noise_std_m > OFFSET_LEARN_NOISE_RATIO * new.settings.spec.noise_std_m
            and now_s - new.residual_t <= max(3.0 * new.settings.spec.period_s, 0.5)
        ):
            # the estimate carries the noisy source's frame error: take it over, then return it
            new.offset_m += new.residual_m
            new.slew_m += new.residual_m
            self.events.append(
                f"{target}: {new.residual_m:+.3f} m of {old}'s frame error taken over, returned in {OFFSET_SLEW_S:g} s"
            )
        if old is None and self.initialised:
            # back from failsafe: the estimate was dead-reckoned; re-synchronise it to this source
            self._resync = True
            if target != self.requested:
                self.fallbacks += 1
            self.events.append(f"altitude source {target} available again: control resumes")
        elif old is not None and self.initialised:
            self.switches += 1
            if target != self.requested:
                self.fallbacks += 1
                # the old source failed: the estimate may have followed it for a while, so align to
                # the new one if it is outside the gate instead of blaming it
                self._resync = True
            self.events.append(
                f"altitude source {old} -> {target}"
                + ("" if target == self.requested else f" (fallback; {self.requested} unavailable)")
            )
        elif not self.initialised and (old is not None or self._ever_initialised):
            if target != self.requested:
                self.fallbacks += 1
            self.events.append(f"altitude source {target} selected")
