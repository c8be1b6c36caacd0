"""The adaptation of the fused filter's force model: quiet in still air, fast when the air moves.

A filter that learns the disturbance force slowly keeps the thrust command quiet in calm air, and is pushed
far off by a gust; one that learns it fast rejects the gust and makes the command noisy (a linear design sits
on a front between the two, docs/nodes.md). The adaptation flies the calm setting until the innovations say
a force acts that the filter does not follow, and the fastest setting while they do.

The evidence: the accepted samples' innovations e_i with their predicted stds s_i, of every source,
information weighted and exponentially forgotten (time constant tau):

    M = sum_i g_i e_i / s_i^2,   I = sum_i g_i^2 / s_i^2,   g_i = exp(-(t - t_i) / tau),   lambda = |M| / sqrt(I)

Under the filter's own model the innovations are white with those stds, so lambda is a standard normal's
magnitude at every instant; a force the filter does not know biases them, and lambda grows. Two time
constants: ``time_constant_s`` (a gust's onset: its innovations grow within a fraction of a second) and
``slow_time_constant_s`` (a slow gust or a trim walk: a small bias held for seconds, which the short window
cannot tell from noise); the larger evidence counts. The level

    w = clip((lambda - threshold) / (full - threshold), 0, 1)

jumps up with the evidence (and the filter's z' and d variances are opened to the fastest setting's steady
state at once: raising the process noise alone takes seconds to open them) and decays with ``release_s``
once the evidence is gone, so it does not chatter between the settings while a gust lasts. The level is
updated at the ticks that fuse a sample (the filter's covariance is propagated there anyway).

Vectorised over the vehicles of a batch; one vehicle is a batch of one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from altitude_lqg.core.errors import UserError


@dataclass(frozen=True)
class AdaptationSettings:
    """The detector and the level's dynamics (module docstring); ``enabled`` False flies the calm setting."""

    time_constant_s: float = 0.2
    slow_time_constant_s: float = 1.0
    # 3.5 / 5.0 rose in calm hover on slow-motor draws (the model's lag error biases the innovations): the
    # command std reached 0.022 with the barometer, and take-offs touched the in-flight limit; 4.5 / 6.0 keep
    # every draw of 400 below 0.011 and off the limits, for 5-10 % larger gust peaks
    threshold: float = 4.5
    full: float = 6.0
    release_s: float = 1.5
    enabled: bool = True

    def __post_init__(self) -> None:
        for name in ("time_constant_s", "slow_time_constant_s", "threshold", "release_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise UserError(f"adaptation {name} must be positive, got {v!r}")
        if not (math.isfinite(self.full) and self.full > self.threshold):
            raise UserError(f"adaptation full ({self.full!r}) must be above its threshold ({self.threshold!r})")


class DisturbanceAdaptation:
    """The evidence and the level of ``n`` vehicles."""

    def __init__(self, settings: AdaptationSettings, n: int) -> None:
        self.settings = settings
        self.n = n
        self.taus = (settings.time_constant_s, settings.slow_time_constant_s)
        self.m = np.zeros((2, n))  # per time constant
        self.info = np.zeros((2, n))
        self.w = np.zeros(n)
        self.evidence = np.zeros(n)  # lambda at the last update
        self.t = -math.inf  # when the sums were last decayed
        self.rises = np.zeros(n, dtype=int)  # times the level rose from 0 (counted for the diagnostics)

    def _decay_to(self, now_s: float) -> None:
        if self.t == -math.inf:
            self.t = now_s
            return
        for j, tau in enumerate(self.taus):
            g = math.exp(-(now_s - self.t) / tau)
            self.m[j] *= g
            self.info[j] *= g * g
        self.t = now_s

    def observe(self, e: np.ndarray, std: np.ndarray, mask: np.ndarray, now_s: float) -> None:
        """Accepted innovations of one sample (``mask``: the vehicles that fused it)."""
        self._decay_to(now_s)
        inv = np.where(mask, 1.0 / (std * std), 0.0)
        self.m += (np.where(mask, e, 0.0) * inv)[None, :]
        self.info += inv[None, :]

    def update(self, now_s: float, dt_s: float) -> np.ndarray:
        """The level after ``dt_s`` since the last update; returns the vehicles whose level rose (their filter
        is to be opened to ``w`` of the fastest setting)."""
        st = self.settings
        self._decay_to(now_s)
        if not st.enabled:
            return np.zeros(self.n, dtype=bool)
        lam = (np.abs(self.m) / np.sqrt(np.where(self.info > 0, self.info, np.inf))).max(axis=0)
        self.evidence = lam
        target = np.clip((lam - st.threshold) / (st.full - st.threshold), 0.0, 1.0)
        rose = target > self.w
        self.rises += rose & (self.w == 0)
        decayed = self.w + (target - self.w) * (1.0 - math.exp(-dt_s / st.release_s))
        self.w = np.where(rose, target, decayed)
        self.w[self.w < 1e-3] = 0.0  # back to the calm setting, exactly
        return rose
