"""Reference trajectory from setpoint steps: jerk-limited position, velocity and acceleration.

A setpoint step fed raw into the state feedback asks for an infinite acceleration: the command
saturates at full thrust, then at zero (issue 10 measured 370 ms at 1.0 and 173 ms at 0.0 for a 5 m
step). This generator turns each setpoint into a trajectory r(t), v_r(t), a_r(t), j_r(t) whose
velocity, acceleration and jerk stay inside their limits; the controller tracks [r, v_r] and feeds
the thrust that the reference acceleration needs forward (two degrees of freedom), so the feedback
only corrects what the model does not know.

It is a cascade of saturated proportional loops, one per derivative:

    v_des = sat(k_p (target - r), -v_down, v_up)
    a_des = sat(k_v (v_des - v_r), -a_max, a_max), and at most what the jerk limit can still bring
            to zero before v_r reaches its limit (sqrt(2 j_max (v_up - v_r)), likewise down)
    j     = sat(k_a (a_des - a_r), -j_max, j_max)

integrated exactly over each tick (constant jerk). Inside the limits it is linear with a triple pole at
-p (k_a = 3 p, k_v = p, k_p = p / 3): no overshoot. A new setpoint mid-trajectory needs no planning; the
state is continuous, so the trajectory re-plans smoothly from wherever it is. The position loop's gain
is kept below a_max / (2 v_max), so that braking from full climb rate stays inside the acceleration
limit (the reference then does not overshoot either).

Vectorised: every state may be a numpy array of shape (n,) (one trajectory per vehicle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from altitude_lqg.core.errors import UserError
from altitude_lqg.core.parameters import MAX_RATE_MARGIN as MAX_RATE_MARGIN

Value = float | np.ndarray

# the linear law's pole with the braking curve: it only acts within 2 brake a / kp^2 of the target (10 cm at
# 3 m/s^2), so its tail is short (kp = p / 3 = 4/s) and the approach the curve's
BRAKING_POLE_RAD_S = 12.0  # the reference keeps at least a tenth of each rate limit


@dataclass(frozen=True)
class TrajectoryLimits:
    """Climb / descent rate [m/s], acceleration [m/s^2], jerk [m/s^3]; pole [rad/s] of the linear zone.

    ``pole_rad_s`` 0 takes the fastest pole that keeps braking from the larger rate inside the
    acceleration limit (p = 3 a_max / (2 v_max), at most 3 rad/s).

    The rates are the vehicle's limits: the reference cruises at ``1 - rate_margin`` of them. A vehicle
    tracks the reference's rate with an overshoot, which Table 1's slow motors make 20 % (the filter's thrust
    model has the design's lag, 0.049 s; on a 0.119 s motor the thrust it believes gone is still there
    as the acceleration ends): 1.80 / 1.20 m/s against 1.5 / 1.0 over 1016 plants with no margin, 1.46 /
    0.96 m/s with 0.2 (``evaluate``'s 5 m steps). The pole keeps the limits', so a trajectory that does
    not reach the cruise rate is the same with any margin.
    """

    climb_rate_mps: float = 1.5
    descent_rate_mps: float = 1.0
    accel_mps2: float = 3.0
    jerk_mps3: float = 15.0
    pole_rad_s: float = 0.0
    rate_margin: float = 0.2
    # braking curve: |v_des| <= sqrt(2 brake_fraction a_max |target - r|), a time-optimal approach instead of
    # the linear law's exponential tail (0: the linear law alone); with it the linear gain may be stiffer
    brake_fraction: float = 0.0

    def __post_init__(self) -> None:
        for name in ("climb_rate_mps", "descent_rate_mps", "accel_mps2", "jerk_mps3"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise UserError(f"trajectory limit {name} must be positive, got {v!r}")
        if not (isinstance(self.rate_margin, (int, float)) and 0.0 <= self.rate_margin <= MAX_RATE_MARGIN):
            raise UserError(f"trajectory rate_margin must be in [0, {MAX_RATE_MARGIN:g}], got {self.rate_margin!r}")
        if not (math.isfinite(self.pole_rad_s) and self.pole_rad_s >= 0):
            raise UserError(f"trajectory pole_rad_s must be >= 0, got {self.pole_rad_s!r}")
        if not (math.isfinite(self.brake_fraction) and 0.0 <= self.brake_fraction <= 1.0):
            raise UserError(f"trajectory brake_fraction must be in [0, 1], got {self.brake_fraction!r}")

    @property
    def cruise_climb_mps(self) -> float:
        """The rate the reference climbs at: the limit less the margin (the vehicle's tracking overshoot)."""
        return self.climb_rate_mps * (1.0 - self.rate_margin)

    @property
    def cruise_descent_mps(self) -> float:
        return self.descent_rate_mps * (1.0 - self.rate_margin)

    @property
    def pole(self) -> float:
        if self.pole_rad_s > 0:
            return self.pole_rad_s
        if self.brake_fraction > 0:
            return BRAKING_POLE_RAD_S  # the braking curve keeps the deceleration inside the limit
        v_max = max(self.climb_rate_mps, self.descent_rate_mps)
        return min(3.0, 1.5 * self.accel_mps2 / v_max)


class ReferenceTrajectory:
    """State r [m], v [m/s], a [m/s^2], j [m/s^3] following ``target`` within ``limits``."""

    def __init__(self, limits: TrajectoryLimits, dt: float, r0: Value = 0.0) -> None:
        if not (dt > 0 and math.isfinite(dt)):
            raise UserError(f"trajectory step must be positive, got {dt!r}")
        self.limits = limits
        self.dt = float(dt)
        self.reset(r0)

    def reset(self, r0: Value, v0: Value = 0.0) -> None:
        """Start at rest (or at v0) at r0; the target becomes r0."""
        self.r = r0 + 0.0 * v0
        self.v = v0 + 0.0 * self.r
        self.a = 0.0 * self.r
        self.j = 0.0 * self.r
        self.target = self.r + 0.0

    def set_limits(self, limits: TrajectoryLimits) -> None:
        self.limits = limits

    def step(self, target: Value | None = None) -> None:
        """Advance one tick towards ``target`` (None: the last one)."""
        if target is not None:
            self.target = target
        if isinstance(self.r, np.ndarray):
            self._step_array()
        else:
            self._step_scalar()

    def _step_scalar(self) -> None:
        lim = self.limits
        p = lim.pole
        kp, kv, ka = p / 3.0, p, 3.0 * p
        up_mps, down_mps = lim.cruise_climb_mps, lim.cruise_descent_mps
        e = self.target - self.r
        v_des = _clip(kp * e, -down_mps, up_mps)
        if lim.brake_fraction > 0:
            brake = math.sqrt(2.0 * lim.brake_fraction * lim.accel_mps2 * abs(e))
            v_des = _clip(v_des, -brake, brake)
        a_des = _clip(kv * (v_des - self.v), -lim.accel_mps2, lim.accel_mps2)
        # the acceleration from which the jerk limit can still stop at the rate limit: no rate overshoot
        up = math.sqrt(2.0 * lim.jerk_mps3 * max(up_mps - self.v, 0.0))
        down = math.sqrt(2.0 * lim.jerk_mps3 * max(down_mps + self.v, 0.0))
        a_des = _clip(a_des, -down, up)
        j = _clip(ka * (a_des - self.a), -lim.jerk_mps3, lim.jerk_mps3)
        dt = self.dt
        a_new = _clip(self.a + j * dt, -lim.accel_mps2, lim.accel_mps2)
        # a hard bound too: a lags a_des, and only this keeps v_r inside its limits (it may take a larger
        # jerk for a tick as a_r reaches 0; the controller feeds a_r forward, not j_r)
        a_new = _clip(a_new, -down, up)
        j = (a_new - self.a) / dt
        self.r = self.r + self.v * dt + self.a * dt * dt / 2.0 + j * dt**3 / 6.0
        self.v = self.v + self.a * dt + j * dt * dt / 2.0
        self.a = a_new
        self.j = j

    def _step_array(self) -> None:
        # the scalar step's arithmetic, in the same order (the same values), with numpy's ufuncs called
        # directly: np.clip's dispatch costs more than the arithmetic on a batch ticked 1000 times a second
        lim = self.limits
        p = lim.pole
        kp, kv, ka = p / 3.0, p, 3.0 * p
        up_mps, down_mps = lim.cruise_climb_mps, lim.cruise_descent_mps
        mn, mx, r, v, a = np.minimum, np.maximum, self.r, self.v, self.a
        amax, jmax = lim.accel_mps2, lim.jerk_mps3
        e = self.target - r
        v_des = mn(mx(kp * e, -down_mps), up_mps)
        if lim.brake_fraction > 0:
            brake = np.sqrt(2.0 * lim.brake_fraction * amax * np.abs(e))
            v_des = mn(mx(v_des, -brake), brake)
        a_des = mn(mx(kv * (v_des - v), -amax), amax)
        up = np.sqrt(2.0 * jmax * mx(up_mps - v, 0.0))
        down = np.sqrt(2.0 * jmax * mx(down_mps + v, 0.0))
        a_des = mn(mx(a_des, -down), up)
        j = mn(mx(ka * (a_des - a), -jmax), jmax)
        dt = self.dt
        a_new = mn(mx(mn(mx(a + j * dt, -amax), amax), -down), up)
        j = (a_new - a) / dt
        self.r = r + v * dt + a * dt * dt / 2.0 + j * dt**3 / 6.0
        self.v = v + a * dt + j * dt * dt / 2.0
        self.a = a_new
        self.j = j

    def settled(self, tol_m: float = 0.005, tol_mps: float = 0.01) -> Value:
        """Whether the trajectory has arrived (within tol of the target, nearly at rest)."""
        return (abs(self.target - self.r) <= tol_m) & (abs(self.v) <= tol_mps)


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x
