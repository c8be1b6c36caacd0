"""The flight phases' numbering and thresholds (``controller``'s module docstring: flight phases), shared by the
one-vehicle and the batch phase logic."""

from __future__ import annotations

import numpy as np

PHASES = ("landed", "takeoff", "flight", "landing")
LANDED, TAKEOFF, FLIGHT, LANDING = range(4)
TOUCHDOWN_GAP_M = 0.1
TOUCHDOWN_THRUST_BAND = 0.01
TOUCHDOWN_STILL_M = 0.05  # a vehicle falling at the floor command moves 0.3 m in the 0.3 s window
TOUCHDOWN_HEIGHT_M = 1.0
# below this estimated height the ground may still hold a vehicle in flight: the trim's uncertainty is held
# (FusedFilter.hold_trim_uncertainty); it was the leash's 5 cm until the leash became 2 cm
GROUND_HOLD_M = 0.05
# the spool-up ends below the learnt hover command, so a vehicle lighter than the estimate (Table 1's
# lightest needs 7 % less than the design trim) does not lift off while the filter still holds it landed
SPOOL_FRACTION = 0.85

Value = float | np.ndarray


def touching(r: Value, z: Value, z0: Value, u: Value, lo: float) -> Value:
    """The touchdown conditions of one tick (module docstring: flight phase 3); ``z0`` the altitude estimate as
    the window began."""
    contact = (r < z - TOUCHDOWN_GAP_M) & (u <= lo + TOUCHDOWN_THRUST_BAND)
    still = abs(z - z0) < TOUCHDOWN_STILL_M
    return contact & still & (z < TOUCHDOWN_HEIGHT_M)
