"""The fused filter's state layout and the constants its parts share (``fusion_filter`` re-exports them)."""

from __future__ import annotations

import numpy as np

from altitude_lqg.plant.sensors import SOURCES

Z, V, T, D = 0, 1, 2, 3
MOTION = 4  # the motion block [z, z', T, d]; the biases follow
BIAS = {name: MOTION + i for i, name in enumerate(SOURCES)}
N_STATES = MOTION + len(SOURCES)
PROPAGATION_TABLE_TICKS = 1000  # powers of the transition kept for the lazy propagation (longer gaps chain)
SCHEDULE_CLASSES = ("precise", "barometer", "gps")
TOUCHDOWN_Z_STD_M = 0.02  # how well "on the ground" says z = 0 at a touchdown (the ground's own unevenness)
TOUCHDOWN_V_STD_MPS = 0.05

Value = float | np.ndarray


def as_mask(mask: Value | bool | None, n: int) -> np.ndarray:
    """A per-vehicle selection of shape (n,) (None: every vehicle)."""
    if mask is None:
        return np.ones(n, dtype=bool)
    return np.broadcast_to(np.asarray(mask, dtype=bool), (n,))
