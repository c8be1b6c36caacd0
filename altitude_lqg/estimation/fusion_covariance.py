"""The fused filter's covariance bookkeeping: the lazy propagation to the current tick, what the estimator's
logic does to the covariance (floors, opening it to a model error) and the standard deviations read from it.

The state prediction runs every tick; the covariance only when a sample is fused or it is read, with the
model's precomputed powers of the transition (``fusion_filter``'s module docstring)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from altitude_lqg.estimation.fusion_states import (
    MOTION,
    N_STATES,
    PROPAGATION_TABLE_TICKS,
    SCHEDULE_CLASSES,
    D,
    V,
    Value,
    Z,
    as_mask,
)
from altitude_lqg.plant.sensors import SOURCES

if TYPE_CHECKING:
    from altitude_lqg.estimation.fusion_filter import FusedFilter


class CovarianceBook:
    """The covariance ``filt.p`` of a :class:`~altitude_lqg.estimation.fusion_filter.FusedFilter`: the tick it
    is at and the planned acceleration accumulated since (d's manoeuvre noise over the interval)."""

    def __init__(self, filt: FusedFilter) -> None:
        self.f = filt
        self.a2 = np.zeros(filt._n)  # sum of the squared planned acceleration since the covariance's tick
        self.kp = 0  # the tick the covariance is at

    # -- propagation -----------------------------------------------------------------------------

    def sync(self) -> None:
        """Bring the covariance to the current tick (exact for the intensities held since it was last here)."""
        k = self.f.history.k
        while self.kp < k:
            m = min(k - self.kp, PROPAGATION_TABLE_TICKS)
            self._propagate(m, self.a2 * (m / (k - self.kp)))
            self.a2 *= 1.0 - m / (k - self.kp)
            self.kp += m

    def _propagate(self, m: int, a2: np.ndarray) -> None:
        f = self.f
        tab, mdl = f.model.tab, f.model
        p = f.p
        flying = ~f.landed_mask
        q_dist = f.q_dist + mdl.q_manoeuvre * a2 / m  # the interval's mean squared acceleration
        th = mdl.noise.thrust_noise_n**2
        if flying.all():
            phi = tab["phi"][m]
            q = (f.q_force[:, None, None] * tab["force"][m] + th * tab["thrust"][m]
                 + q_dist[:, None, None] * tab["dist"][m])
            mm = phi @ p[:, :MOTION, :MOTION] @ phi.T + q
            mb = phi @ p[:, :MOTION, MOTION:]
        else:
            phi = np.where(flying[:, None, None], tab["phi"][m], tab["gphi"][m])
            qf = (f.q_force[:, None, None] * tab["force"][m] + th * tab["thrust"][m]
                  + q_dist[:, None, None] * tab["dist"][m])
            q = np.where(flying[:, None, None], qf, th * tab["gthrust"][m])
            mm = phi @ p[:, :MOTION, :MOTION] @ np.swapaxes(phi, 1, 2) + q
            mb = phi @ p[:, :MOTION, MOTION:]
        p[:, :MOTION, :MOTION] = mm
        p[:, :MOTION, MOTION:] = mb
        p[:, MOTION:, :MOTION] = np.swapaxes(mb, 1, 2)
        bias = np.broadcast_to(mdl.bias_var_per_tick * m, (f._n, len(SOURCES))).copy()
        bias[np.arange(MOTION, N_STATES)[None, :] == f.ref[:, None]] = 0.0  # the reference's: pinned / averaged
        idx = np.arange(MOTION, N_STATES)
        p[:, idx, idx] += bias

    # -- what the estimator's logic does to the covariance ------------------------------------------

    def hold_trim_uncertainty(self, mask: Value | bool | None = None) -> None:
        """The ground still holds a vehicle in flight (thrust below its weight): its not moving says only
        that the trim is at least this far off, so d's uncertainty is kept from collapsing (at least
        ``GROUND_TRIM_STD_FRACTION`` of the hover thrust) until the vehicle lifts. Not with GPS alone: its
        1 m noise cannot tell the ground from a climb (the reason for its slow schedule)."""
        f = self.f
        sel = as_mask(mask, f._n) & (f.cls != SCHEDULE_CLASSES.index("gps")) & ~f.landed_mask
        if sel.any():
            self.sync()
            f.p[sel, D, D] = np.maximum(f.p[sel, D, D], f.d_ground_var)

    def floor_variances(self, var_v: Value, var_d: Value, mask: Value | bool | None = None) -> None:
        """z' and d at least this uncertain [(m/s)^2, N^2] (the adaptation opens the filter to its fastest
        setting's steady state at once, not over the seconds its process noise would take)."""
        f = self.f
        sel = as_mask(mask, f._n) & ~f.landed_mask
        if not sel.any():
            return
        self.sync()
        f.p[sel, V, V] = np.maximum(f.p[sel, V, V], f._vec(var_v)[sel])
        f.p[sel, D, D] = np.maximum(f.p[sel, D, D], f._vec(var_d)[sel])

    def open_motion_uncertainty(self, error_m: Value, window_s: Value, mask: Value | bool | None = None) -> None:
        """Model error of ``error_m`` in z, built over ``window_s``: z as uncertain as that error, z' as the
        speed that builds it in that time, d as the force that does (2 m e / t^2), so the next samples pull
        them back at once."""
        f = self.f
        sel = as_mask(mask, f._n) & ~f.landed_mask
        if not sel.any():
            return
        self.sync()
        e = f._vec(error_m)[sel]
        t = np.maximum(f._vec(window_s)[sel], 0.05)
        f.p[sel, Z, Z] += e * e
        f.p[sel, V, V] += (e / t) ** 2
        f.p[sel, D, D] += (2.0 * f.model.plant.m * e / (t * t)) ** 2

    # -- read-out --------------------------------------------------------------------------------

    def frame_std_m(self) -> Value:
        """Uncertainty of the frame zero: the reference bias's std while landed (pinned in flight: that
        std at take-off, kept by the filter's users)."""
        f = self.f
        self.sync()
        idx = np.arange(f._n)
        return f._out(np.sqrt(np.maximum(f.p[idx, f.ref, f.ref], 0.0)))

    def covariance(self) -> np.ndarray:
        """The error covariance now: (8, 8) for one vehicle, (n, 8, 8) for a batch (a copy)."""
        f = self.f
        self.sync()
        return f.p[0].copy() if f.n is None else f.p.copy()

    def state_std(self, index: int) -> Value:
        """Std of state ``index`` now."""
        self.sync()
        return self.f._out(np.sqrt(np.maximum(self.f.p[:, index, index], 0.0)))

    def z_std_m(self) -> Value:
        """The altitude estimate's std as of the last propagation (a sample's tick: at most a sample period old)."""
        return self.f._out(np.sqrt(np.maximum(self.f.p[:, Z, Z], 0.0)))
