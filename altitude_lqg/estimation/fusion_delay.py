"""The fused filter's delayed-sample handling: the commands of the last ticks, to extrapolate a late sample's
measurement model back to its stamp (``fusion_filter``'s module docstring: latency)."""

from __future__ import annotations

import numpy as np


class CommandHistory:
    """The applied command deviations of the last ``max_age_ticks`` + 1 ticks (a ring, one column per vehicle)
    and the count of ticks predicted so far."""

    def __init__(self, max_age_ticks: int, n: int) -> None:
        self.du = np.zeros((max_age_ticks + 1, n))
        self.k = 0  # ticks predicted so far

    def record(self, dv: np.ndarray) -> None:
        """One tick predicted with the command deviation ``dv`` (per vehicle)."""
        self.k += 1
        self.du[self.k % self.du.shape[0]] = dv

    def age(self, age_ticks: int, max_age_ticks: int) -> int:
        """The age a sample is fused at: within the buffer and at most the ticks predicted so far."""
        return min(max(int(age_ticks), 0), max_age_ticks, self.k)

    def input_effect(self, w_back: np.ndarray, age: int, row: int) -> np.ndarray:
        """What the commands of the last ``age`` ticks moved ``row`` (0: z, 1: z') by, per vehicle
        (``w_back``: the model's [Phi^-k Gamma]_row by age)."""
        idx = np.arange(self.k - age + 1, self.k + 1) % self.du.shape[0]
        return w_back[1 : age + 1, row] @ self.du[idx]

    def resize(self, old_max_age: int, max_age_ticks: int) -> None:
        """A new buffer length (a new model): the newest commands are kept, by tick."""
        if max_age_ticks == old_max_age:
            return
        ring = np.zeros((max_age_ticks + 1, self.du.shape[1]))
        keep = min(old_max_age, max_age_ticks) + 1
        for j in range(keep):
            ring[(self.k - j) % ring.shape[0]] = self.du[(self.k - j) % self.du.shape[0]]
        self.du = ring
