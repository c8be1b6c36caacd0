"""The fused estimator's force model: each vehicle's schedule class from its healthy sources, at the
disturbance adaptation's level, and the filter opened to the fastest setting's steady state when the level
rises (``fusion_filter``'s module docstring: the force model is scheduled and adapted)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from altitude_lqg.estimation.fusion_filter import SCHEDULE_CLASSES, D, V, steady_state
from altitude_lqg.estimators.fused_sources import _idx

if TYPE_CHECKING:
    from altitude_lqg.estimators.fused import FusedCore

# the source each schedule class is designed with alone (its fastest setting's steady state opens the filter)
CLASS_SOURCE = {"precise": "slam", "barometer": "pressure", "gps": "gps"}


class ForceScheduler:
    """The force model a :class:`~altitude_lqg.estimators.fused.FusedCore`'s filter flies, per vehicle."""

    def __init__(self, core: FusedCore) -> None:
        self.core = core

    def schedule(self, healthy: np.ndarray, now_s: float, changed: bool) -> None:
        """The force model of each vehicle's healthy class, at its adaptation level."""
        core = self.core
        f = core.filter
        if changed:
            precise = healthy[_idx("slam")] | healthy[_idx("px4")]
            cls = np.where(precise, 0, np.where(healthy[_idx("pressure")], 1, 2))
            core._cls = np.where(healthy.any(axis=0), cls, f.cls)  # nothing healthy: keep the last class
        elif not core._sampled:
            return
        cls = core._cls
        if core._sampled:
            rose = core.adaptation.update(now_s, now_s - core._last_adapt_s if core._last_adapt_s > -math.inf else 0.0)
            core._last_adapt_s = now_s
            core._sampled = False
            if rose.any():
                self.open_to_fast(cls, rose)
        w = core.adaptation.w
        sched = core.fused.schedule
        qf = np.empty(core._n)
        qd = np.empty(core._n)
        for c, name in enumerate(SCHEDULE_CLASSES):
            sel = cls == c
            if sel.any():
                a, b = sched[name].intensities(w[sel])
                qf[sel], qd[sel] = a, b
        f.set_noise(cls, qf, qd, cls != 2)

    def open_to_fast(self, cls: np.ndarray, rose: np.ndarray) -> None:
        core = self.core
        w = core.adaptation.w
        var_v = np.zeros(core._n)
        var_d = np.zeros(core._n)
        for c, name in enumerate(SCHEDULE_CLASSES):
            sel = rose & (cls == c)
            if sel.any():
                fv, fd = self.fast_variances(name)
                var_v[sel], var_d[sel] = w[sel] * fv, w[sel] * fd
        core.filter.floor_variances(var_v, var_d, rose)

    def fast_variances(self, cls: str) -> tuple[float, float]:
        """z' and d variances of class ``cls``'s fastest setting in steady state (its source alone)."""
        core = self.core
        if cls not in core._fast_floor:
            if not core.fused.schedule[cls].adapts:
                core._fast_floor[cls] = (0.0, 0.0)
            else:
                src = CLASS_SOURCE[cls]
                _, p = steady_state(core.model, (src,), src, cls, 1.0)
                core._fast_floor[cls] = (float(p[V, V]), float(p[D, D]))
        return core._fast_floor[cls]
