"""The digital LQG/LTR controller of Fig. 8: observer, integrator channel, trim, anti-windup.

One implementation serves a single vehicle (Python floats, a few microseconds a step: numpy's
per-call overhead on 3-vectors would dominate at 1 kHz) and a batch of vehicles (numpy arrays of
shape (n,), for Monte Carlo): every line is elementwise arithmetic with scalar coefficients taken
from the matrices in :class:`~altitude_lqg.synthesis.design.DigitalGains`. ``test_controller`` checks this
against a direct matrix transcription.

Per tick, in this order:
    1. ``correct(y, gain)`` whenever a measurement arrived (any number of times, any source);
    2. ``update(r)``: control from the corrected estimate, integrator with anti-windup,
       observer prediction with the command actually applied (after saturation).

The integrator integrates r - y (eq. 9) with y the latest measurement, held between samples. An
integrator of r - z_hat would not be one: through the observer it becomes a leaky state (pole at
about -0.015 rad/s with the paper's weights), so a plant unlike the design model (a heavy corner of
Table 1) would hover below the setpoint for good.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from altitude_lqg.synthesis.design import DigitalGains, ObserverGain

Value = float | np.ndarray


@dataclass
class Estimate:
    """Controller state for output: altitude [m], climb rate [m/s], thrust [N], integrator [m s]."""

    z: Value
    v: Value
    thrust_n: Value
    x_i: Value
    u: Value
    saturated: Value


def _clip_scalar(x: float, lo: float, hi: float) -> float:
    if x != x:  # NaN: never fly it; the caller counts this as a fault
        return lo
    return lo if x < lo else hi if x > hi else x


def _clip_array(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return np.clip(np.nan_to_num(x, nan=lo), lo, hi)


class DigitalController:
    """Discrete LQG/LTR altitude controller; scalar when ``batch`` is None, else arrays of size batch."""

    def __init__(
        self,
        gains: DigitalGains,
        u_min: float = 0.0,
        u_max: float = 1.0,
        batch: int | None = None,
        ref_time_constant_s: float | None = None,
    ) -> None:
        """``ref_time_constant_s``: reference prefilter; None takes the design's (``gains.ref_time_constant_s``)."""
        if ref_time_constant_s is None:
            ref_time_constant_s = float(getattr(gains, "ref_time_constant_s", 0.0))
        if not 0.0 <= u_min < u_max <= 1.0:
            raise ValueError(f"need 0 <= u_min < u_max <= 1, got {u_min}, {u_max}")
        if ref_time_constant_s < 0 or not math.isfinite(ref_time_constant_s):
            raise ValueError(f"reference time constant must be >= 0, got {ref_time_constant_s}")
        self.gains = gains
        self.u_min = float(u_min)
        self.u_max = float(u_max)
        self.batch = batch
        self._clip = _clip_scalar if batch is None else _clip_array
        p = gains.phi
        self._p = tuple(float(v) for v in p.ravel())
        self._g = tuple(float(v) for v in gains.gamma)
        self._k = tuple(float(v) for v in gains.kd)
        self._dt = float(gains.dt)
        self._u_trim = float(gains.u_trim)
        self._t_hover = float(gains.hover_thrust_n)
        self._aw = float(gains.anti_windup_gain)
        # first-order reference prefilter (0: plain error feed-forward, as in the paper)
        self._ref_alpha = 1.0 if ref_time_constant_s == 0 else 1.0 - math.exp(-self._dt / ref_time_constant_s)
        self.reset()

    def _zeros(self) -> Value:
        return 0.0 if self.batch is None else np.zeros(self.batch)

    def reset(self, z: Value = 0.0, v: Value = 0.0, thrust_n: Value | None = None, x_i: Value = 0.0) -> None:
        """Initial estimate; thrust defaults to the trim thrust, so u starts at u_trim (the paper's guess)."""
        zero = self._zeros()
        self.z = zero + z
        self.v = zero + v
        self.dt_n = zero + (0.0 if thrust_n is None else thrust_n - self._t_hover)
        self.x_i = zero + x_i
        self.y_last = self.z  # the integrator's measurement until the first one arrives
        self.u = zero + self._u_trim
        self.u_cmd = zero + self._u_trim
        self.r_filtered: Value | None = None

    def correct(self, y: Value, gain: ObserverGain) -> Value:
        """Measurement update with altitude y [m]; returns the innovation y - z_hat (before update)."""
        e = y - self.z
        self.y_last = y + 0.0  # a copy: the caller may reuse its array
        l0, l1, l2 = gain.l
        self.z = self.z + l0 * e
        self.v = self.v + l1 * e
        self.dt_n = self.dt_n + l2 * e
        return e

    def shift(self, dz: Value) -> None:
        """Move the altitude estimate and the reference frame by dz (bumpless re-referencing)."""
        self.z = self.z + dz
        self.y_last = self.y_last + dz

    def update(self, r: Value) -> Value:
        """Control for this tick with reference r [m]; returns the applied command Tc in [u_min, u_max]."""
        if self.r_filtered is None:
            self.r_filtered = self._zeros() + r
        else:
            self.r_filtered = self.r_filtered + self._ref_alpha * (r - self.r_filtered)
        rf = self.r_filtered
        kz, kv, kt, ki = self._k
        z, v, dtn = self.z, self.v, self.dt_n
        u_cmd = self._u_trim - (kz * (z - rf) + kv * v + kt * dtn + ki * self.x_i)
        u = self._clip(u_cmd, self.u_min, self.u_max)
        # integrator channel of r - y (eq. 9) with back-calculation anti-windup (the paper's Delta = [0 0 delta]')
        self.x_i = self.x_i + self._dt * ((rf - self.y_last) + self._aw * (u - u_cmd))
        du = u - self._u_trim
        p = self._p
        g0, g1, g2 = self._g
        self.z = p[0] * z + p[1] * v + p[2] * dtn + g0 * du
        self.v = p[3] * z + p[4] * v + p[5] * dtn + g1 * du
        self.dt_n = p[6] * z + p[7] * v + p[8] * dtn + g2 * du
        self.u = u
        self.u_cmd = u_cmd
        return u

    def estimate(self) -> Estimate:
        sat = self.u_cmd != self.u
        return Estimate(z=self.z, v=self.v, thrust_n=self.dt_n + self._t_hover, x_i=self.x_i, u=self.u, saturated=sat)
