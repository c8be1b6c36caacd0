"""The fused filter's frame and ground contact: which source's bias is pinned (the height reference), lift-off
and touchdown (``fusion_filter``'s module docstring: the height reference, ground contact)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from altitude_lqg.core.errors import UserError
from altitude_lqg.estimation.fusion_states import (
    BIAS,
    MOTION,
    N_STATES,
    TOUCHDOWN_V_STD_MPS,
    TOUCHDOWN_Z_STD_M,
    D,
    V,
    Value,
    Z,
    as_mask,
)
from altitude_lqg.plant.sensors import SOURCES

if TYPE_CHECKING:
    from altitude_lqg.estimation.fusion_filter import FusedFilter


class FrameKeeper:
    """The height reference and the ground phase of a :class:`~altitude_lqg.estimation.fusion_filter.FusedFilter`
    (its ``ref`` and ``landed_mask``), and what they do to its state and covariance."""

    def __init__(self, filt: FusedFilter) -> None:
        self.f = filt

    def set_reference(self, source: str, mask: Value | bool | None = None) -> None:
        """Make ``source`` the height reference of the selected vehicles: pin its bias (conditioning; no
        estimate moves)."""
        f = self.f
        if source not in BIAS:
            raise UserError(f"unknown altitude source {source!r} (one of: {', '.join(SOURCES)})")
        sel = as_mask(mask, f._n) & (f.ref != BIAS[source])
        if not sel.any():
            return
        f.sync()
        f.ref = np.where(sel, BIAS[source], f.ref)
        self.pin(BIAS[source], sel & ~f.landed_mask)

    def anchor(
        self, source: str, y: Value, age_ticks: int = 0, mask: Value | bool | None = None, r_m2: Value | None = None
    ) -> None:
        """First sample of a source: its bias is what it reads minus the estimate (std of both; the sample's
        own variance ``r_m2`` when it carries one, else the source's)."""
        f = self.f
        sel = as_mask(mask, f._n)
        if not sel.any():
            return
        f.sync()
        j = BIAS[source]
        z_then = f._z_then(f.age_ticks(age_ticks))
        f.x[sel, j] = (f._vec(y) - z_then)[sel]
        r = f.model.r[source] if r_m2 is None else f._vec(r_m2)[sel]
        p = f.p[sel]
        row = -p[:, Z, :].copy()
        row[:, j] = p[:, Z, Z] + r
        p[:, j, :] = row
        p[:, :, j] = row
        f.p[sel] = p
        f.bias_known[sel, j - MOTION] = True
        self.pin(j, sel & (f.ref == j) & ~f.landed_mask)

    def pin(self, j: int, sel: np.ndarray) -> None:
        """Condition the selected vehicles' covariance on state ``j`` (a bias) being what it is estimated to be."""
        if not sel.any():
            return
        f = self.f
        p = f.p[sel]
        pjj = p[:, j, j]
        col = p[:, :, j]
        safe = np.where(pjj > 0, pjj, 1.0)
        p = p - np.where(pjj[:, None, None] > 0, col[:, :, None] * col[:, None, :] / safe[:, None, None], 0.0)
        p[:, j, :] = 0.0
        p[:, :, j] = 0.0
        f.p[sel] = p

    def set_landed(self, landed: Value | bool, gps_home: Value | bool = False) -> None:
        """On the ground (z = z' = 0 known, d frozen) or airborne (the reference's bias pinned), per vehicle.

        ``gps_home``: at lift-off with GPS alone the frame becomes the reference's home as estimated (z takes
        the home's uncertainty); with precise sources the ground's z = 0 stays exact (see :meth:`move_frame`)."""
        f = self.f
        new = as_mask(landed, f._n)
        change = new != f.landed_mask
        if not change.any():
            return
        f.sync()
        down = change & new
        up = change & ~new
        f.landed_mask = new.copy()
        f._any_landed = bool(new.any())
        if down.any():
            self.ground(down)
        if up.any():
            home = up & as_mask(gps_home, f._n)
            for j in np.unique(f.ref[up]):
                self.move_frame(int(j), home & (f.ref == j))
                self.pin(int(j), up & ~home & (f.ref == j))

    def touch_down(self, mask: Value | bool | None = None) -> None:
        """The selected vehicles landed (the flight controller's staged detection): "on the ground" is fused as
        measurements, z = 0 within ``TOUCHDOWN_Z_STD_M`` and z' = 0 within ``TOUCHDOWN_V_STD_MPS`` (the estimate
        and the biases move by their Kalman shares, not by a reset), then the filter holds z = z' = 0."""
        f = self.f
        sel = as_mask(mask, f._n) & ~f.landed_mask
        if not sel.any():
            return
        f.sync()
        for idx, std in ((Z, TOUCHDOWN_Z_STD_M), (V, TOUCHDOWN_V_STD_MPS)):
            h = np.zeros(N_STATES)
            h[idx] = 1.0
            s = f.p[:, idx, idx] + std * std
            f.update(-f.x[:, idx], np.sqrt(s), h, sel)
        self.set_landed(f.landed_mask | sel)

    def move_frame(self, j: int, sel: np.ndarray) -> None:
        """Lift-off with GPS alone: the frame becomes the reference's home as estimated, so z takes the
        home's uncertainty (z' = z + the home's error; the other known biases relative to it), and the bias
        is pinned. Pinning alone (conditioning, as with precise sources, whose homes are known to millimetres)
        kept z = 0 exact beside an uncertain home: the fixes then moved the estimate to the home's frame
        over the first minute of hover (a 1.1 m home error crept in over 50 s)."""
        f = self.f
        for i in np.flatnonzero(sel):
            dz = np.zeros(N_STATES)
            dz[Z] = 1.0
            for s in SOURCES:
                if BIAS[s] != j and f.bias_known[i, BIAS[s] - MOTION]:
                    dz[BIAS[s]] = -1.0
            tr = np.eye(N_STATES)
            tr[:, j] += dz
            p = tr @ f.p[i] @ tr.T
            p[j, :] = 0.0
            p[:, j] = 0.0
            f.p[i] = 0.5 * (p + p.T)

    def ground(self, sel: np.ndarray) -> None:
        """The selected vehicles on the ground: z = z' = 0 known, d frozen (uncorrelated with what the samples
        see now)."""
        f = self.f
        f.x[sel, Z] = 0.0
        f.x[sel, V] = 0.0
        p = f.p[sel]
        p[:, [Z, V], :] = 0.0
        p[:, :, [Z, V]] = 0.0
        d = p[:, D, D].copy()
        p[:, D, :] = 0.0
        p[:, :, D] = 0.0
        p[:, D, D] = d
        f.p[sel] = p
