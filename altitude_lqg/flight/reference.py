"""The flight controller's reference handling: the trajectory (one per vehicle, or one a batch shares), the
plan the setpoints ask for, the take-off climb's limits, the reference's rest (with hysteresis) and the leash
that keeps it near the estimate (``controller``'s module docstring)."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from altitude_lqg.estimation.fusion_filter import FusedFilter
from altitude_lqg.flight.trajectory import ReferenceTrajectory, TrajectoryLimits

if TYPE_CHECKING:
    from altitude_lqg.flight.controller import FlightLimits

Value = float | np.ndarray

LANDING_TARGET_BELOW_M = 10.0  # the landing reference aims this far below the ground: it descends until touchdown
# the integrator integrates only while the reference is at rest: in a manoeuvre the feed-forward and d
# carry the vehicle, and a slow integrator wound up by a take-off lag takes tens of seconds to unwind
AT_REST_MPS = 0.05
AT_REST_MPS2 = 0.05
# hysteresis: the reference counts as at rest again only below half those (else the integrator and the leash
# toggled with the trajectory's last creep)
REST_HYSTERESIS = 0.5
# the leash shrinks from the hover's to the manoeuvre's at most this fast [m/s] as the reference leaves rest:
# snapping it pulled the reference by up to 3.5 cm at once
LEASH_SHRINK_MPS = 0.1
LEASH_SIGMAS = 3.0  # the reference's leash is never tighter than this many of the estimate's std


class ReferenceKeeper:
    """The reference a :class:`~altitude_lqg.flight.controller.FlightController` tracks, for one vehicle (``n``
    None) or a batch; ``limits`` the controller's :class:`~altitude_lqg.flight.controller.FlightLimits`."""

    def __init__(
        self, trajectory: TrajectoryLimits, limits: FlightLimits, filt: FusedFilter, dt: float, n: int | None
    ) -> None:
        self.limits = limits
        self.filter = filt
        self.n = n
        self._dt = dt
        zero = 0.0 if n is None else np.zeros(n)
        self.traj = ReferenceTrajectory(trajectory, dt, zero)
        self.traj_limits = self.traj.limits
        self.tko_limits = _takeoff(self.traj_limits, limits.takeoff_accel_mps2)
        self.taking_off = False  # the take-off climb: its own acceleration limit until the plan arrives
        self.shared: ReferenceTrajectory | None = None  # batch: one trajectory all vehicles share
        # the plan's acceleration grows d's random walk (FusionNoise.drag_uncertainty_n_s_per_m): from the
        # setpoints, not the leashed reference, so a batch's vehicles share it as they share the covariance
        self.plan = ReferenceTrajectory(self.traj.limits, dt, 0.0)
        self.rest = zero == 0.0  # the reference at rest (with hysteresis: update_rest)
        self.leash_now = zero + limits.hover_leash_m  # the leash as it shrinks towards the manoeuvre's

    # -- limits ----------------------------------------------------------------------------------

    def set_trajectory_limits(self, limits: TrajectoryLimits) -> None:
        """New trajectory limits in flight: the trajectory and the plan continue from their state under them; a
        landing keeps its own descent."""
        old = (self.traj_limits, self.tko_limits)
        self.traj_limits = limits
        self.tko_limits = _takeoff(limits, self.limits.takeoff_accel_mps2)
        for tr in (self.traj, self.shared, self.plan):
            if tr is not None and any(tr.limits is lim for lim in old):
                tr.set_limits(self.limits_now())

    def limits_now(self) -> TrajectoryLimits:
        """The trajectory's limits in flight: the take-off climb's until its plan has arrived."""
        return self.tko_limits if self.taking_off else self.traj_limits

    def landing_limits(self) -> TrajectoryLimits:
        """The limits of a landing: the descent at ``landing_rate_mps``."""
        return _with_descent(self.traj_limits, self.limits.landing_rate_mps)

    def start_takeoff(self, gps: bool) -> None:
        # not with GPS alone: it learns the trim too slowly to lift a heavy vehicle on the gentler climb (the
        # heaviest corner sat on the ground for 45 s while its estimate climbed)
        self.taking_off = not gps
        self.traj.set_limits(self.limits_now())

    def end_takeoff_when_arrived(self) -> None:
        """The take-off climb's limits end when its plan has arrived."""
        if not (self.taking_off and self.plan.settled()):
            return
        self.taking_off = False
        for tr in (self.traj, self.shared):  # a landing keeps its own limits
            if tr is not None and tr.limits is self.tko_limits:
                tr.set_limits(self.traj_limits)

    # -- the plan --------------------------------------------------------------------------------

    def step_plan(self, setpoint_m: Value, grounded: bool) -> None:
        """The plan: the trajectory the setpoints ask for, never kept on the leash (one for a batch)."""
        plan, lim = self.plan, self.limits
        if grounded:
            plan.reset(0.0)
            return
        # a batch flies one setpoint (the Monte Carlo); else the highest
        setpoint = setpoint_m if isinstance(setpoint_m, float) else float(np.max(setpoint_m))
        if setpoint > lim.takeoff_altitude_m:
            now = self.limits_now()
            if plan.limits is not now:
                plan.set_limits(now)
            plan.step(setpoint)
        else:
            if plan.limits is self.traj_limits or plan.limits is self.tko_limits:
                plan.set_limits(self.landing_limits())
            plan.step(plan.r - LANDING_TARGET_BELOW_M)

    # -- the batch's shared trajectory -----------------------------------------------------------

    @property
    def reference_m(self) -> Value:
        """The trajectory's current altitude [m] (per vehicle in a batch)."""
        if self.shared is not None:
            return np.full(self.n, self.shared.r)
        return self.traj.r

    def share(self) -> None:
        """Batch: one trajectory for every vehicle (they took off together, z = 0 exactly while landed)."""
        self.shared = ReferenceTrajectory(self.traj.limits, self._dt, float(self.traj.r[0]))
        self.shared.v, self.shared.a = float(self.traj.v[0]), float(self.traj.a[0])
        self.shared.target = float(self.traj.target[0])

    def unshare(self) -> None:
        """Batch: the shared trajectory (the fast path) becomes each vehicle's own, from its state."""
        if self.shared is not None:
            for key in ("r", "v", "a", "j"):
                setattr(self.traj, key, np.full(self.n, getattr(self.shared, key)))
            self.traj.target = np.full(self.n, self.shared.target)
            self.shared = None

    # -- rest and leash --------------------------------------------------------------------------

    def keep_on_leash(self, leash: Value, flying: Value | bool) -> None:
        """Batch: each flying vehicle's reference at most ``leash`` from its estimate."""
        tr, z = self.traj, self.filter.z
        tr.r = np.where(flying, z + np.minimum(np.maximum(tr.r - z, -leash), leash), tr.r)

    def leash(self, at_rest: Value) -> Value:
        """How far the reference may be from the estimate in flight: ``tracking_leash_m`` while it moves,
        ``hover_leash_m`` at rest (:func:`at_rest`); never tighter than the estimate's own uncertainty, so noise
        does not drag the reference about."""
        lim = self.limits
        floor = LEASH_SIGMAS * self.filter.z_std_m()
        shrunk = self.leash_now - LEASH_SHRINK_MPS * self._dt
        if self.n is not None:
            target = np.where(at_rest, lim.hover_leash_m, lim.tracking_leash_m)
            self.leash_now = np.where(target < self.leash_now, np.maximum(target, shrunk), target)
            return np.maximum(self.leash_now, floor)
        target = lim.hover_leash_m if at_rest else lim.tracking_leash_m
        self.leash_now = max(target, shrunk) if target < self.leash_now else target
        return max(self.leash_now, floor)

    def update_rest(self, v_r: Value, a_r: Value) -> Value:
        """The reference at rest, with hysteresis (:func:`at_rest`; back at rest only below ``REST_HYSTERESIS``
        of the thresholds)."""
        rest = at_rest(v_r, a_r, np.where(self.rest, 1.0, REST_HYSTERESIS) if self.n is not None
                       else (1.0 if self.rest else REST_HYSTERESIS))
        self.rest = rest if self.n is None or isinstance(rest, np.ndarray) else np.full(self.n, rest)
        return rest


def at_rest(v_r: Value, a_r: Value, scale: Value = 1.0) -> Value:
    """The reference is at rest (not in a manoeuvre): the integrator integrates, and the leash is the hover's.
    In hover the manoeuvres' tight leash moved the reference with the estimate's noise (10.7 % of the
    command above 10 Hz over 1016 draws at 2 cm, every source fused); with none, a payload picked up in
    hover was left to the slow position pole (not within 5 cm 6 s after it)."""
    return (abs(v_r) < scale * AT_REST_MPS) & (abs(a_r) < scale * AT_REST_MPS2)


def _takeoff(limits: TrajectoryLimits, accel_mps2: float) -> TrajectoryLimits:
    """The take-off climb's limits: the trajectory's, with the acceleration at most ``accel_mps2``."""
    return dataclasses.replace(limits, accel_mps2=min(limits.accel_mps2, accel_mps2))


def _with_descent(limits: TrajectoryLimits, rate_mps: float) -> TrajectoryLimits:
    return TrajectoryLimits(
        climb_rate_mps=limits.climb_rate_mps,
        descent_rate_mps=rate_mps,
        accel_mps2=limits.accel_mps2,
        jerk_mps3=limits.jerk_mps3,
        pole_rad_s=limits.pole,
        rate_margin=0.0,
    )
