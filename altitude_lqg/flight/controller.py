"""The control law over the fused estimate, with the reference trajectory and the flight phases.

Per tick, after the samples of this tick were fused into the filter:

    trajectory -> r, v_r, a_r (jerk-limited, ``trajectory.py``), r kept within the leash of z_hat
    u_h   = u_trim - d_hat / Tmax                    the learnt hover command (the trim)
    c     = u_h / u_trim                             the plant's input gain against the design's
    t_ref = m a_r + zeta v_r                         thrust deviation the reference needs (feed-forward)
    u_cmd = u_h + c (t_ref / Tmax - K [z_hat - r, v_hat - v_r, T_hat + d_hat - t_ref, x_I])
    u     = clip(u_cmd, in-flight limits)            (after a first-order roll-off, inside the loop)
    x_I  += dt ((r - z_hat) + delta (u - u_cmd))     eq. (9) with the paper's anti-reset-windup, while
                                                     the reference is at rest (conditional integration)
    filter input: (u_h - u_trim) + (u - u_h) / c     the command in the design model's units

K is the paper's discrete LQR with integrator (``DigitalGains.kd``): with the reference states
subtracted it regulates the tracking error. The four bounds that ``design`` checks ((14a), (14b), (15),
(19)) are those of the paper's design loop, this LQR with the LTR observer (:mod:`altitude_lqg.analysis.robustness`),
not of this loop; the loop flown here, the fused filter under this law, is analysed by
:mod:`altitude_lqg.analysis.fused_loop` (linearised at hover: stability and margins on the Table 1 corners with
each source's latency, see there for what it leaves out) and held to its margin targets by
:mod:`altitude_lqg.evaluation.design_search`. The integrator integrates r - z_hat: the filter's disturbance
state makes the estimate offset-free (a standing innovation would move d), so unlike the paper's observer it
does not leak.

Gain scheduling on the learnt trim: at hover Tmax u_h = m g, so the plant's thrust-to-acceleration gain
Tmax / m equals g / u_h. Scaling the law's deviation by c and dividing the filter's input by c leaves the
filter and the gains the design loop on every Table 1 corner (``fused_analysis`` linearises the same):
without it, Table 1's heaviest corner (44 % more weight) responds to each correction a third more
weakly than the filter predicts, which overshot the 1 m step by 20 % on the barometer.

The leash (``tracking_leash_m``, never tighter than 3 sigma of the estimate), while the reference moves:
a vehicle that cannot follow its trajectory (a heavy one that is still learning its trim at lift-off) is
not left behind by it; the trajectory waits instead of leaving a position error to the slow position
loop and the integrator (the take-off of Table 1's heaviest corner lagged 0.5 m, then crept in over 8 s).
At rest (in hover) the leash is ``hover_leash_m`` (5 cm): the estimate's noise does not move the
reference, and a vehicle pushed away returns along the trajectory.

Flight phases (``PHASES``; the number is what ``controller_state`` publishes):

    0 landed   idle command; the filter knows z = z' = 0, d, x_I and the biases' drift are frozen, the
               frame zero averages; a setpoint above ``takeoff_altitude_m`` starts a take-off (with GPS
               alone once its home is known to ``takeoff_frame_std_m``, or after ``takeoff_frame_wait_s``:
               a home from the fixes of the first second was 0.38 m off (1 sigma), and GPS alone hovers
               in its home's frame; precise sources' homes are known to millimetres at once)
    1 takeoff  spool-up: the command ramps from idle to ``SPOOL_FRACTION`` of the learnt hover command
               over ``spool_time_s``
    2 flight   the control law; the command stays in [min_flight_thrust, max_flight_thrust]
    3 landing  a setpoint at or below ``takeoff_altitude_m``: the reference descends at
               ``landing_rate_mps``; touchdown is a staged detection (as PX4's land detector): ground
               contact (the reference ``TOUCHDOWN_GAP_M`` below the estimate while the command sits at the
               in-flight minimum, within ``TOUCHDOWN_THRUST_BAND``: the commanded descent is not followed),
               no vertical movement (the altitude estimate within ``TOUCHDOWN_STILL_M`` of where the window
               began: at most 0.17 m/s on average; the filter's z' is not checked: at the floor command its
               model accelerates the vehicle the ground holds, and z' stays biased until d has learnt the
               ground's reaction, so 32 of 1016 draws did not land within 8 s with the barometer), and a low
               height (below ``TOUCHDOWN_HEIGHT_M`` in the frame), all held for ``touchdown_s`` -> landed, with
               the disturbance learnt in flight. The filter fuses "on the ground" as measurements (z = 0 and
               z' = 0 with their own noise), so the estimate and the biases take their Kalman shares, before it
               holds z = z' = 0. A command held at the floor in the air drops the vehicle: its speed is neither
               small nor steady, and it never lands there.

Vectorised like the filter: each vehicle of a batch has its own phase (arrays of shape (n,)); the
batch's filter is landed only while every vehicle is.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from altitude_lqg.core.errors import UserError
from altitude_lqg.estimation.fusion_filter import MOTION, FusedFilter
from altitude_lqg.flight.batch_phases import BatchPhases
from altitude_lqg.flight.phases import (
    FLIGHT,
    GROUND_HOLD_M,
    LANDED,
    LANDING,
    SPOOL_FRACTION,
    TAKEOFF,
)
from altitude_lqg.flight.phases import PHASES as PHASES
from altitude_lqg.flight.phases import TOUCHDOWN_GAP_M as TOUCHDOWN_GAP_M
from altitude_lqg.flight.phases import TOUCHDOWN_HEIGHT_M as TOUCHDOWN_HEIGHT_M
from altitude_lqg.flight.phases import TOUCHDOWN_STILL_M as TOUCHDOWN_STILL_M
from altitude_lqg.flight.phases import TOUCHDOWN_THRUST_BAND as TOUCHDOWN_THRUST_BAND
from altitude_lqg.flight.phases import touching as _touching
from altitude_lqg.flight.reference import AT_REST_MPS as AT_REST_MPS
from altitude_lqg.flight.reference import AT_REST_MPS2 as AT_REST_MPS2
from altitude_lqg.flight.reference import LANDING_TARGET_BELOW_M, ReferenceKeeper
from altitude_lqg.flight.reference import LEASH_SHRINK_MPS as LEASH_SHRINK_MPS
from altitude_lqg.flight.reference import LEASH_SIGMAS as LEASH_SIGMAS
from altitude_lqg.flight.reference import REST_HYSTERESIS as REST_HYSTERESIS
from altitude_lqg.flight.scheduling import GAIN_RATIO_LIMITS as GAIN_RATIO_LIMITS
from altitude_lqg.flight.scheduling import GAIN_SCHEDULE_TIME_CONSTANT_S as GAIN_SCHEDULE_TIME_CONSTANT_S
from altitude_lqg.flight.scheduling import GainSchedule
from altitude_lqg.flight.scheduling import gain_ratio as gain_ratio
from altitude_lqg.flight.trajectory import ReferenceTrajectory, TrajectoryLimits
from altitude_lqg.synthesis.design import DigitalGains

Value = float | np.ndarray


@dataclass(frozen=True)
class FlightLimits:
    """Command limits and phase thresholds (the node's parameters of the same names)."""

    idle_thrust: float = 0.10
    min_flight_thrust: float = 0.12
    max_flight_thrust: float = 0.90
    takeoff_altitude_m: float = 0.1
    spool_time_s: float = 0.5
    landing_rate_mps: float = 0.7
    touchdown_s: float = 0.3
    rolloff_hz: float = 10.0  # corner of the command's first-order roll-off (0 = none); part of the analysed loop
    # farthest the reference runs from the estimate in a manoeuvre [m]: a vehicle that lags its trajectory
    # arrives at most this far from the setpoint, and the design's slow position pole (kv / kz, 3.8 s) takes
    # seconds to remove what is left (at 0.05, 7 of 1016 draws were not within 5 cm 1 s after a 5 m step
    # down; at 0.02, 1; at 0.015 and 0.01, none)
    tracking_leash_m: float = 0.015
    # the same at rest (in hover): wide enough that the estimate's noise does not move the reference, and a
    # vehicle pushed away (a payload, a gust) returns along the trajectory, not on the slow position pole
    hover_leash_m: float = 0.05
    # with GPS alone a take-off waits on the ground until the GPS home (the frame zero) is known to this std
    # (1 m at 5 Hz: 16 fixes, 3.2 s), at most takeoff_frame_wait_s (then it flies the frame it has)
    takeoff_frame_std_m: float = 0.25
    takeoff_frame_wait_s: float = 10.0
    # the take-off climb's acceleration limit (at most the trajectory's): d learns the trim at lift-off
    takeoff_accel_mps2: float = 1.5

    def __post_init__(self) -> None:
        for name in ("idle_thrust", "min_flight_thrust", "max_flight_thrust"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise UserError(f"{name} must be in [0, 1], got {v!r}")
        if not self.min_flight_thrust < self.max_flight_thrust:
            raise UserError(
                f"min_flight_thrust {self.min_flight_thrust} must be below max_flight_thrust {self.max_flight_thrust}"
            )
        if self.idle_thrust > self.min_flight_thrust:
            raise UserError(
                f"idle_thrust {self.idle_thrust} must not exceed min_flight_thrust {self.min_flight_thrust}"
            )
        for name in (
            "spool_time_s",
            "landing_rate_mps",
            "touchdown_s",
            "tracking_leash_m",
            "hover_leash_m",
            "takeoff_frame_std_m",
            "takeoff_accel_mps2",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise UserError(f"{name} must be positive, got {v!r}")
        if not (math.isfinite(self.rolloff_hz) and self.rolloff_hz >= 0):
            raise UserError(f"rolloff_hz must be >= 0, got {self.rolloff_hz!r}")
        if not (math.isfinite(self.takeoff_frame_wait_s) and self.takeoff_frame_wait_s >= 0):
            raise UserError(f"takeoff_frame_wait_s must be >= 0, got {self.takeoff_frame_wait_s!r}")
        if not (math.isfinite(self.takeoff_altitude_m) and self.takeoff_altitude_m >= 0):
            raise UserError(f"takeoff_altitude_m must be >= 0, got {self.takeoff_altitude_m!r}")


class FlightController:
    """Trajectory, control law, integrator with anti-windup and flight phases over a :class:`FusedFilter`."""

    def __init__(
        self,
        gains: DigitalGains,
        filt: FusedFilter,
        trajectory: TrajectoryLimits | None = None,
        limits: FlightLimits | None = None,
        u_min: float = 0.0,
        u_max: float = 1.0,
    ) -> None:
        if not 0.0 <= u_min < u_max <= 1.0:
            raise UserError(f"need 0 <= u_min < u_max <= 1, got {u_min}, {u_max}")
        self.gains = gains
        self.filter = filt
        self.limits = limits or FlightLimits()
        self.u_min, self.u_max = float(u_min), float(u_max)
        self.n = filt.n
        zero = 0.0 if self.n is None else np.zeros(self.n)
        # the controller's parts: the reference it tracks and the gains (per class, scheduled on the trim)
        self.reference = ReferenceKeeper(trajectory or TrajectoryLimits(), self.limits, filt, float(gains.dt), self.n)
        self.traj = self.reference.traj
        self.sched = GainSchedule(gains, self.n)
        self.batch = BatchPhases(self)  # the phase logic of n vehicles (one vehicle's: _tick_one)
        p = gains.plant
        self._m, self._zeta, self._tmax, self._g = p.m, p.zeta, p.tmax, p.g
        self._aw = float(gains.anti_windup_gain)
        self._dt = float(gains.dt)
        self.x_i = zero + 0.0
        self.phase = LANDED if self.n is None else np.full(self.n, LANDED)
        self.u = zero + self.limits.idle_thrust
        self.u_cmd = self.u + 0.0
        self.u_roll = self.u + 0.0
        self._roll_alpha = rolloff_alpha(self.limits.rolloff_hz, self._dt)
        self._phase_t = zero + 0.0  # time in the phase [s]
        self._touch_t = zero + 0.0
        self._touch_z = zero + 0.0  # the altitude estimate as the touchdown window began
        self._wait_t = zero + 0.0  # time a take-off has waited for the frame zero [s]
        self._d_flight = zero + 0.0  # disturbance learnt in flight, kept through landing
        self._spool_from = zero + self.limits.idle_thrust
        self._all_flying = False  # batch: every vehicle in flight (the fast path)

    # -- configuration ---------------------------------------------------------------------------

    def set_class_gains(self, kd: Sequence[np.ndarray] | None) -> None:
        """The LQR gain per schedule class (:meth:`GainSchedule.set_class_gains`)."""
        self.sched.set_class_gains(kd)

    def set_trajectory_limits(self, limits: TrajectoryLimits) -> None:
        """New trajectory limits in flight (``max_climb_rate_mps`` set at run time): the trajectory and the
        plan continue from their state under them; a landing keeps its own descent."""
        self.reference.set_trajectory_limits(limits)

    def start_airborne(self, z_m: Value) -> None:
        """Start in flight at z (a start in the air: no ground phase)."""
        self.phase = FLIGHT if self.n is None else np.full(self.n, FLIGHT)
        self._all_flying = self.n is not None
        # a batch's trajectory holds one state per vehicle (a scalar one would not step with them)
        self.traj.reset(z_m if self.n is None else np.full(self.n, z_m, dtype=float))
        self.reference.plan.reset(float(np.max(z_m)))
        self.filter.x[..., 0] = z_m
        self.filter.set_landed(False)
        self.u = self.u_cmd = self.u_roll = self.hover_command()

    # -- read-out --------------------------------------------------------------------------------

    @property
    def reference_m(self) -> Value:
        """The trajectory's current altitude [m] (per vehicle in a batch)."""
        return self.reference.reference_m

    @property
    def _plan(self) -> ReferenceTrajectory:
        return self.reference.plan

    @property
    def _traj_limits(self) -> TrajectoryLimits:
        return self.reference.traj_limits

    def frame_ready(self) -> Value:
        """The height reference's frame zero is known well enough to take off (``takeoff_frame_std_m``), per
        vehicle; precise sources hold the ground's frame (their biases are learnt against z = 0)."""
        f = self.filter
        gps = f.gps_class
        if not np.any(gps):
            return True if self.n is None else np.ones(self.n, dtype=bool)
        known = f.bias_known[np.arange(f.ref.size), f.ref - MOTION]
        ok = ~np.asarray(gps) | (known & (np.asarray(f.frame_std_m()) <= self.limits.takeoff_frame_std_m))
        return bool(ok[0]) if self.n is None else ok

    def hover_command(self) -> Value:
        """The command that holds hover with the estimated disturbance (the learnt trim)."""
        return self.sched.hover_command(self.filter.disturbance_n)

    # -- the tick --------------------------------------------------------------------------------

    def tick(self, setpoint_m: Value, override: Value | None = None, override_u: Value | None = None) -> Value:
        """Command for this tick (the filter already fused this tick's samples); predicts the filter.

        ``override`` (per vehicle) / ``override_u``: the command flown instead of the law's (the estimator's
        failsafe); the law's state follows it (bumpless when the law takes over again), its integrator holds."""
        self.sched.refresh(self.filter.cls)
        self.sched.advance(self.filter.disturbance_n)  # d does not change within the tick
        x_i = self.x_i
        if self.n is None:
            u = self._tick_one(float(setpoint_m))
            if override:
                u = self.u = self.u_cmd = self.u_roll = float(override_u)  # type: ignore[arg-type]
                self.x_i = x_i
        else:
            sp = np.asarray(setpoint_m, dtype=float)
            uniform = sp.ndim == 0  # one setpoint for the batch (the Monte Carlo)
            u = self.batch.tick(np.full(self.n, float(sp)) if uniform else np.broadcast_to(sp, (self.n,)), uniform)
            if override is not None:
                m = np.asarray(override, dtype=bool)
                u = np.where(m, override_u, u)
                self.u, self.u_cmd, self.u_roll = u, np.where(m, u, self.u_cmd), np.where(m, u, self.u_roll)
                self.x_i = np.where(m, x_i, self.x_i)
        ref = self.reference
        self.filter.predict(self.sched.design_input(u, self.sched.now), abs(ref.plan.a))
        ref.step_plan(setpoint_m, self._grounded())
        ref.end_takeoff_when_arrived()
        return u

    def _grounded(self) -> bool:
        """Every vehicle on the ground (the plan waits there); the batch's fast path: none is."""
        if self.n is None:
            return self.phase == LANDED or self.phase == TAKEOFF
        return not self._all_flying and bool(((self.phase == LANDED) | (self.phase == TAKEOFF)).all())

    def filter_input(self, u: Value) -> Value:
        """The filter's input for an applied command ``u``: its deviation in the design model's units
        (module docstring); for whoever predicts the filter outside :meth:`tick` (a late tick, the
        failsafe)."""
        return self.sched.filter_input(u, self.filter.disturbance_n)

    def _law(self, z, v, t_dev, d, r, v_r, a_r, lo, hi):
        kz, kv, kt, ki = self.sched.k
        u_h, c = self.sched.now
        t_ref = self._m * a_r + self._zeta * v_r  # in the design model's units (the filter's)
        feedback = kz * (z - r) + kv * (v - v_r) + kt * (t_dev + d - t_ref) + ki * self.x_i
        # first-order roll-off of the command inside the analysed loop: each sample's correction would
        # otherwise step the thrust (50 Hz barometer -> power above 10 Hz)
        law = u_h + c * (t_ref / self._tmax - feedback)
        u_cmd = self.u_roll + self._roll_alpha * (law - self.u_roll)
        if isinstance(u_cmd, np.ndarray):
            u = np.fmin(np.fmax(u_cmd, lo), hi)  # fmax takes lo for a NaN: never fly one
        else:
            u = lo if u_cmd != u_cmd else min(max(u_cmd, lo), hi)
        # the roll-off's state is the command flown: it does not wind up past the limits (the anti-windup of
        # the integrator still sees u - u_cmd)
        self.u_roll = u
        return u_cmd, u

    def flight_bounds(self) -> tuple[float, float]:
        """The command's bounds in flight: the in-flight limits inside the hard output limits."""
        lim = self.limits
        return max(self.u_min, lim.min_flight_thrust), min(self.u_max, lim.max_flight_thrust)

    def _tick_one(self, setpoint: float) -> float:
        lim, f, dt = self.limits, self.filter, self._dt
        self._phase_t += dt
        if self.phase == LANDED:
            self._wait_t = self._wait_t + dt if setpoint > lim.takeoff_altitude_m else 0.0
            if setpoint > lim.takeoff_altitude_m and (self.frame_ready() or self._wait_t >= lim.takeoff_frame_wait_s):
                self.phase, self._phase_t = TAKEOFF, 0.0
                self._spool_from = self.u
            else:
                self.u = self.u_cmd = self.u_roll = min(max(lim.idle_thrust, self.u_min), self.u_max)
                return self.u
        if self.phase == TAKEOFF:
            if setpoint <= lim.takeoff_altitude_m:
                self.phase = LANDED
                return self._tick_one(setpoint)
            frac = min(1.0, self._phase_t / lim.spool_time_s)
            lo, hi = self.flight_bounds()
            target = min(max(SPOOL_FRACTION * float(self.hover_command()), lo), hi)
            self.u = self.u_cmd = self.u_roll = self._spool_from + frac * (target - self._spool_from)
            if frac >= 1.0:
                self.phase, self._phase_t = FLIGHT, 0.0
                f.set_landed(False, gps_home=f.gps_class)
                self.traj.reset(float(f.z))
                self.reference.start_takeoff(bool(np.any(self.filter.gps_class)))
            return self.u
        if self.phase == FLIGHT and setpoint <= lim.takeoff_altitude_m:
            self.phase, self._phase_t, self._touch_t = LANDING, 0.0, 0.0
            self._d_flight = float(f.disturbance_n)
            self.traj.set_limits(self.reference.landing_limits())
            self.traj.target = float(f.z) - LANDING_TARGET_BELOW_M
        elif self.phase == LANDING and setpoint > lim.takeoff_altitude_m:
            self.phase = FLIGHT
            self.traj.set_limits(self.reference.limits_now())
        self.traj.step(None if self.phase == LANDING else setpoint)
        lo, hi = self.flight_bounds()
        tr = self.traj
        z, v = float(f.z), float(f.v)
        at_rest = self.reference.update_rest(tr.v, tr.a)  # the leash's and the integrator's (the leash moves r only)
        if self.phase == FLIGHT:
            leash = self.reference.leash(at_rest)
            tr.r = z + min(max(tr.r - z, -leash), leash)
            if z < GROUND_HOLD_M:
                f.hold_trim_uncertainty()
        u_cmd, u = self._law(z, v, float(f.thrust_dev_n), float(f.disturbance_n), tr.r, tr.v, tr.a, lo, hi)
        if self.phase == FLIGHT:
            if at_rest:
                self.x_i += dt * ((tr.r - float(f.z)) + self._aw * (u - u_cmd))
        else:  # landing: the trim is d's; an integrator would wind up against the ground
            z = float(f.z)
            if self._touch_t == 0.0:
                self._touch_z = z
            touching = bool(_touching(tr.r, z, self._touch_z, u, lo))
            self._touch_t = self._touch_t + dt if touching else 0.0
            if self._touch_t >= lim.touchdown_s:
                self._touchdown_one()
                return self._tick_one(setpoint)
        self.u, self.u_cmd = u, u_cmd
        return u

    def _touchdown_one(self) -> None:
        f = self.filter
        self.phase, self._phase_t = LANDED, 0.0
        f.x[..., 3] = self._d_flight
        f.touch_down(True)
        self.traj.set_limits(self.reference.traj_limits)
        self.traj.reset(0.0)


def rolloff_alpha(rolloff_hz: float, dt: float) -> float:
    """Per-tick gain of the command roll-off u_roll += alpha (u_law - u_roll); 1 = no roll-off."""
    return 1.0 if rolloff_hz <= 0 else 1.0 - math.exp(-2.0 * math.pi * rolloff_hz * dt)
