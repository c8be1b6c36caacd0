"""The fused estimator's sources: which are healthy, and the height reference among them (the requested source
while it is healthy, else the first healthy one of ``source_priority``: a fallback moves the reference, not the
estimate), and whether the reference's frame zero allows a take-off (``fused``'s module docstring)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from altitude_lqg.flight.phases import LANDED
from altitude_lqg.plant.sensors import SOURCES

if TYPE_CHECKING:
    from altitude_lqg.estimators.fused import FusedCore

NONE = -1  # no height reference (every source lost)


def _idx(source: str) -> int:
    return SOURCES.index(source)


class SourceSelector:
    """The health of a :class:`~altitude_lqg.estimators.fused.FusedCore`'s sources and its height reference
    (its ``active``, per vehicle); recomputed only when something it depends on changed."""

    def __init__(self, core: FusedCore) -> None:
        self.core = core

    def fresh(self, source: str, now_s: float) -> bool:
        """``source`` delivered within its timeout."""
        core = self.core
        return now_s - core.last_arrival[source] <= core.timeout_s[source]

    def healthy(self, now_s: float) -> np.ndarray:
        """(sources, n): delivering within its timeout, not faulted, its bias known."""
        core = self.core
        fresh = np.array([self.fresh(s, now_s) for s in SOURCES])[:, None]
        return fresh & (now_s >= core.faulted_until) & core.filter.bias_known.T

    def eligible(self, healthy: np.ndarray) -> np.ndarray:
        """(sources, n): healthy and fit to be the height reference: a source faulted in flight is fused again
        once re-anchored, and is the reference again after ``min_switch_samples`` samples (one sample's noise
        would be the frame otherwise)."""
        core = self.core
        return healthy & ~core.reanchoring

    def health_now(self, now_s: float) -> bool:
        """Recompute the health if anything it depends on changed; True if it was recomputed."""
        core = self.core
        key = tuple(now_s - core.last_arrival[s] <= core.timeout_s[s] for s in SOURCES)
        if not core._dirty and key == core._fresh_key and now_s < core._next_recovery:
            return False
        core._dirty = False
        core._fresh_key = key
        core._healthy = self.healthy(now_s)
        later = core.faulted_until[core.faulted_until > now_s]
        core._next_recovery = float(later.min()) if later.size else math.inf
        core._unselected = True
        return True

    def select(self, now_s: float, healthy: np.ndarray) -> None:
        """The height reference per vehicle: the requested source while eligible, else the first eligible one
        of ``source_priority``, else none (the failsafe); a change pins the new reference's bias."""
        core = self.core
        cfg, f = core.config, core.filter
        healthy = self.eligible(healthy)
        req = _idx(core.requested)
        idx = np.arange(core._n)
        act = core.active
        keep = (act >= 0) & healthy[np.maximum(act, 0), idx]
        target = np.where(healthy[req], req, np.where(keep, act, NONE))
        for s in reversed(cfg.source_priority):  # the first healthy one of the priority wins
            k = _idx(s)
            target = np.where(~healthy[req] & ~keep & healthy[k], k, target)
        change = target != act
        if not change.any():
            return
        flying = core.phase != LANDED
        lost = change & (target == NONE) & flying & core.seen
        core.failsafe_entries += lost
        core._event(lost, "no altitude source left: failsafe, braking to a slow descent")
        for k in np.unique(target[change & (target != NONE)]):
            sel = change & (target == k)
            f.set_reference(SOURCES[int(k)], sel)
            moved = sel & (act != NONE)
            core.switches += moved
            fell = sel & (k != req)
            core.fallbacks += fell
            if core.n is None and sel.any():
                old = "none" if act[0] == NONE else SOURCES[int(act[0])]
                why = "" if k == req else f" (fallback; {core.requested} unavailable)"
                core.events.append(f"height reference {old} -> {SOURCES[int(k)]}{why}")
        core.active = target

    def can_take_off(self) -> np.ndarray:
        """Per vehicle: a reference, and on the ground its frame zero averaged over ``frame_samples``."""
        core = self.core
        act = core.active
        idx = np.arange(core._n)
        landed = core.phase == LANDED
        k = np.maximum(act, 0)
        known = core.filter.bias_known[idx, k]
        enough = core.ground_samples[k, idx] >= core.fused.frame_samples
        return (act != NONE) & (~landed | (known & enough))

    def fault(self, source: str, mask: np.ndarray, now_s: float) -> None:
        """``source`` faulted on the selected vehicles: unhealthy for ``recovery_s``, then re-anchored."""
        core = self.core
        k = _idx(source)
        core._dirty = True
        core.faults[k] += mask
        core.faulted_until[k] = np.where(mask, now_s + core.config.recovery_s, core.faulted_until[k])
        core.reanchoring[k] |= mask & (core.phase != LANDED)
        core.filter.forget_bias(source, mask)  # re-anchored at its first sample after recovery
        core.monitor.reset(source, mask)
        core._event(mask, f"{source}: faulted (its gated samples disagree with the other sources or with the model),"
                    f" re-anchored after {core.config.recovery_s:g} s")
