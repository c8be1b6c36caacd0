"""The flight controller's gains: the LQR gain per schedule class and the gain scheduling on the learnt trim
(``controller``'s module docstring: u_h, c and the filter's input in the design model's units)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from altitude_lqg.synthesis.design import DigitalGains

Value = float | np.ndarray

# the gain ratio c follows the learnt trim through this low-pass [s]: d also carries gusts and, in a
# manoeuvre, the motor-lag and drag errors, which are no change of the plant's input gain
GAIN_SCHEDULE_TIME_CONSTANT_S = 0.5
GAIN_RATIO_LIMITS = (0.5, 2.0)  # learnt hover command over the design's: beyond, the trim is not a plant


def gain_ratio(u_hover: Value, u_trim: float) -> Value:
    """The input-gain ratio c of the gain scheduling: a hover command over the design's, within
    ``GAIN_RATIO_LIMITS`` (the flight controller's from the learnt trim, the analysis's from a plant's)."""
    lo, hi = GAIN_RATIO_LIMITS
    if isinstance(u_hover, np.ndarray):
        return np.minimum(np.maximum(u_hover / u_trim, lo), hi)
    return min(max(u_hover / u_trim, lo), hi)


class GainSchedule:
    """The law's LQR gain ``k`` (per vehicle's schedule class, if a table is set) and the tick's schedule
    ``now`` = (learnt hover command u_h, input-gain ratio c) from the disturbance estimate."""

    def __init__(self, gains: DigitalGains, n: int | None) -> None:
        self.gains = gains
        self.n = n
        self.k = tuple(float(v) for v in gains.kd)
        self._ktab: np.ndarray | None = None  # the LQR gain per schedule class (set_class_gains)
        self._k_cls: np.ndarray | None = None  # the classes k was taken for
        self._u_trim = float(gains.u_trim)
        self._tmax = gains.plant.tmax
        self.d_slow = (0.0 if n is None else np.zeros(n)) + 0.0  # the low-passed disturbance c follows
        self._alpha = 1.0 - math.exp(-float(gains.dt) / GAIN_SCHEDULE_TIME_CONSTANT_S)
        self.now: tuple[Value, Value] = (self._u_trim, 1.0)

    def set_class_gains(self, kd: Sequence[np.ndarray] | None) -> None:
        """The LQR gain per schedule class (rows in SCHEDULE_CLASSES order; the filter's ``cls`` picks a
        vehicle's); None: ``gains.kd`` for every class."""
        self._ktab = None if kd is None else np.array([np.asarray(k, dtype=float) for k in kd])
        self._k_cls = None
        if self._ktab is None:
            self.k = tuple(float(v) for v in self.gains.kd)

    def refresh(self, cls: np.ndarray) -> None:
        """Take the LQR gain of each vehicle's schedule class (only when a class changed)."""
        if self._ktab is None or (self._k_cls is not None and np.array_equal(cls, self._k_cls)):
            return
        self._k_cls = cls.copy()
        k = self._ktab[cls]
        self.k = tuple(float(v) for v in k[0]) if self.n is None else tuple(k[:, j] for j in range(4))

    def advance(self, d: Value) -> tuple[Value, Value]:
        """The tick's schedule from the disturbance estimate ``d`` (its low-pass moves one tick)."""
        self.d_slow = self.d_slow + self._alpha * (d - self.d_slow)
        self.now = self.schedule(d, self.d_slow)
        return self.now

    def schedule(self, d: Value, d_slow: Value | None = None) -> tuple[Value, Value]:
        """(learnt hover command u_h, input-gain ratio c) from the disturbance estimate; c from its low-passed
        value ``d_slow`` when given."""
        u_h = self._u_trim - d / self._tmax
        u_slow = u_h if d_slow is None else self._u_trim - d_slow / self._tmax
        return u_h, gain_ratio(u_slow, self._u_trim)

    def design_input(self, u: Value, sched: tuple[Value, Value]) -> Value:
        """The filter's input for an applied command ``u``: its deviation in the design model's units."""
        u_h, c = sched
        return (u_h - self._u_trim) + (u - u_h) / c

    def hover_command(self, d: Value) -> Value:
        """The command that holds hover with the disturbance estimate ``d`` (the learnt trim)."""
        return self._u_trim - d / self._tmax

    def filter_input(self, u: Value, d: Value) -> Value:
        """:meth:`design_input` at the schedule of ``d`` with the current low-pass (outside a tick)."""
        return self.design_input(u, self.schedule(d, self.d_slow))
