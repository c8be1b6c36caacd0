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

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from altitude_lqg.core.errors import UserError
from altitude_lqg.estimation.fusion_filter import MOTION, FusedFilter
from altitude_lqg.flight.trajectory import ReferenceTrajectory, TrajectoryLimits
from altitude_lqg.synthesis.design import DigitalGains

PHASES = ("landed", "takeoff", "flight", "landing")
LANDED, TAKEOFF, FLIGHT, LANDING = range(4)
TOUCHDOWN_GAP_M = 0.1
TOUCHDOWN_THRUST_BAND = 0.01
TOUCHDOWN_STILL_M = 0.05  # a vehicle falling at the floor command moves 0.3 m in the 0.3 s window
TOUCHDOWN_HEIGHT_M = 1.0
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
# the gain ratio c follows the learnt trim through this low-pass [s]: d also carries gusts and, in a
# manoeuvre, the motor-lag and drag errors, which are no change of the plant's input gain
GAIN_SCHEDULE_TIME_CONSTANT_S = 0.5
LEASH_SIGMAS = 3.0  # the reference's leash is never tighter than this many of the estimate's std
# below this estimated height the ground may still hold a vehicle in flight: the trim's uncertainty is held
# (FusedFilter.hold_trim_uncertainty); it was the leash's 5 cm until the leash became 2 cm
GROUND_HOLD_M = 0.05
GAIN_RATIO_LIMITS = (0.5, 2.0)  # learnt hover command over the design's: beyond, the trim is not a plant
# the spool-up ends below the learnt hover command, so a vehicle lighter than the estimate (Table 1's
# lightest needs 7 % less than the design trim) does not lift off while the filter still holds it landed
SPOOL_FRACTION = 0.85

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
        self.traj = ReferenceTrajectory(trajectory or TrajectoryLimits(), gains.dt, zero)
        self._traj_limits = self.traj.limits
        self._tko_limits = _takeoff(self._traj_limits, self.limits.takeoff_accel_mps2)
        self._taking_off = False  # the take-off climb: its own acceleration limit until the plan arrives
        p = gains.plant
        self._m, self._zeta, self._tmax, self._g = p.m, p.zeta, p.tmax, p.g
        self._k = tuple(float(v) for v in gains.kd)
        self._ktab: np.ndarray | None = None  # the LQR gain per schedule class (set_class_gains)
        self._k_cls: np.ndarray | None = None  # the classes _k was taken for
        self._aw = float(gains.anti_windup_gain)
        self._dt = float(gains.dt)
        self._u_trim = float(gains.u_trim)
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
        self._shared: ReferenceTrajectory | None = None  # batch: one trajectory all vehicles share
        # the plan's acceleration grows d's random walk (FusionNoise.drag_uncertainty_n_s_per_m): from the
        # setpoints, not the leashed reference, so a batch's vehicles share it as they share the covariance
        self._plan = ReferenceTrajectory(self.traj.limits, gains.dt, 0.0)
        self._rest = zero == 0.0  # the reference at rest (with hysteresis: _update_rest)
        self._leash_now = zero + self.limits.hover_leash_m  # the leash as it shrinks towards the manoeuvre's
        self._d_sched = zero + 0.0  # the low-passed disturbance the gain ratio follows
        self._sched_alpha = 1.0 - math.exp(-self._dt / GAIN_SCHEDULE_TIME_CONSTANT_S)

    # -- configuration ---------------------------------------------------------------------------

    def set_class_gains(self, kd: Sequence[np.ndarray] | None) -> None:
        """The LQR gain per schedule class (rows in SCHEDULE_CLASSES order; the filter's ``cls`` picks a
        vehicle's); None: ``gains.kd`` for every class."""
        self._ktab = None if kd is None else np.array([np.asarray(k, dtype=float) for k in kd])
        self._k_cls = None
        if self._ktab is None:
            self._k = tuple(float(v) for v in self.gains.kd)

    def _gains_now(self) -> None:
        """Take the LQR gain of each vehicle's schedule class (only when a class changed)."""
        cls = self.filter.cls
        if self._k_cls is not None and np.array_equal(cls, self._k_cls):
            return
        self._k_cls = cls.copy()
        k = self._ktab[cls]  # type: ignore[index]
        self._k = tuple(float(v) for v in k[0]) if self.n is None else tuple(k[:, j] for j in range(4))

    def set_trajectory_limits(self, limits: TrajectoryLimits) -> None:
        """New trajectory limits in flight (``max_climb_rate_mps`` set at run time): the trajectory and the
        plan continue from their state under them; a landing keeps its own descent."""
        old = (self._traj_limits, self._tko_limits)
        self._traj_limits = limits
        self._tko_limits = _takeoff(limits, self.limits.takeoff_accel_mps2)
        for tr in (self.traj, self._shared, self._plan):
            if tr is not None and any(tr.limits is lim for lim in old):
                tr.set_limits(self._limits_now())

    def start_airborne(self, z_m: Value) -> None:
        """Start in flight at z (a start in the air: no ground phase)."""
        self.phase = FLIGHT if self.n is None else np.full(self.n, FLIGHT)
        self._all_flying = self.n is not None
        # a batch's trajectory holds one state per vehicle (a scalar one would not step with them)
        self.traj.reset(z_m if self.n is None else np.full(self.n, z_m, dtype=float))
        self._plan.reset(float(np.max(z_m)))
        self.filter.x[..., 0] = z_m
        self.filter.set_landed(False)
        self.u = self.u_cmd = self.u_roll = self.hover_command()

    # -- read-out --------------------------------------------------------------------------------

    @property
    def reference_m(self) -> Value:
        """The trajectory's current altitude [m] (per vehicle in a batch)."""
        if self._shared is not None:
            return np.full(self.n, self._shared.r)
        return self.traj.r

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
        return self._u_trim - self.filter.disturbance_n / self._tmax

    # -- the tick --------------------------------------------------------------------------------

    def tick(self, setpoint_m: Value, override: Value | None = None, override_u: Value | None = None) -> Value:
        """Command for this tick (the filter already fused this tick's samples); predicts the filter.

        ``override`` (per vehicle) / ``override_u``: the command flown instead of the law's (the estimator's
        failsafe); the law's state follows it (bumpless when the law takes over again), its integrator holds."""
        if self._ktab is not None:
            self._gains_now()
        d = self.filter.disturbance_n
        self._d_sched = self._d_sched + self._sched_alpha * (d - self._d_sched)
        self._sched = self._schedule(d, self._d_sched)  # d does not change within the tick
        x_i = self.x_i
        if self.n is None:
            u = self._tick_one(float(setpoint_m))
            if override:
                u = self.u = self.u_cmd = self.u_roll = float(override_u)  # type: ignore[arg-type]
                self.x_i = x_i
        else:
            sp = np.asarray(setpoint_m, dtype=float)
            uniform = sp.ndim == 0  # one setpoint for the batch (the Monte Carlo)
            u = self._tick_batch(np.full(self.n, float(sp)) if uniform else np.broadcast_to(sp, (self.n,)), uniform)
            if override is not None:
                m = np.asarray(override, dtype=bool)
                u = np.where(m, override_u, u)
                self.u, self.u_cmd, self.u_roll = u, np.where(m, u, self.u_cmd), np.where(m, u, self.u_roll)
                self.x_i = np.where(m, x_i, self.x_i)
        self.filter.predict(self._design_input(u, self._sched), abs(self._plan.a))
        self._step_plan(setpoint_m)
        if self._taking_off and self._plan.settled():
            self._end_takeoff()
        return u

    def _limits_now(self) -> TrajectoryLimits:
        """The trajectory's limits in flight: the take-off climb's until its plan has arrived."""
        return self._tko_limits if self._taking_off else self._traj_limits

    def _start_takeoff(self) -> None:
        # not with GPS alone: it learns the trim too slowly to lift a heavy vehicle on the gentler climb (the
        # heaviest corner sat on the ground for 45 s while its estimate climbed)
        self._taking_off = not np.any(self.filter.gps_class)
        self.traj.set_limits(self._limits_now())

    def _end_takeoff(self) -> None:
        self._taking_off = False
        for tr in (self.traj, self._shared):  # a landing keeps its own limits
            if tr is not None and tr.limits is self._tko_limits:
                tr.set_limits(self._traj_limits)

    def _step_plan(self, setpoint_m: Value) -> None:
        """The plan: the trajectory the setpoints ask for, never kept on the leash (one for a batch)."""
        plan, lim = self._plan, self.limits
        if self.n is None:
            grounded = self.phase == LANDED or self.phase == TAKEOFF
        else:  # the batch's fast path: every vehicle in flight
            grounded = not self._all_flying and bool(((self.phase == LANDED) | (self.phase == TAKEOFF)).all())
        if grounded:
            plan.reset(0.0)
            return
        # a batch flies one setpoint (the Monte Carlo); else the highest
        setpoint = setpoint_m if isinstance(setpoint_m, float) else float(np.max(setpoint_m))
        if setpoint > lim.takeoff_altitude_m:
            now = self._limits_now()
            if plan.limits is not now:
                plan.set_limits(now)
            plan.step(setpoint)
        else:
            if plan.limits is self._traj_limits or plan.limits is self._tko_limits:
                plan.set_limits(_with_descent(self._traj_limits, lim.landing_rate_mps))
            plan.step(plan.r - LANDING_TARGET_BELOW_M)

    def _schedule(self, d: Value, d_slow: Value | None = None) -> tuple[Value, Value]:
        """(learnt hover command u_h, input-gain ratio c) from the disturbance estimate (module docstring); c
        from its low-passed value ``d_slow`` when given."""
        u_h = self._u_trim - d / self._tmax
        u_slow = u_h if d_slow is None else self._u_trim - d_slow / self._tmax
        return u_h, gain_ratio(u_slow, self._u_trim)

    def _design_input(self, u: Value, sched: tuple[Value, Value]) -> Value:
        u_h, c = sched
        return (u_h - self._u_trim) + (u - u_h) / c

    def _leash(self, at_rest: Value) -> Value:
        """How far the reference may be from the estimate in flight (module docstring): ``tracking_leash_m``
        while it moves, ``hover_leash_m`` at rest (:func:`_at_rest`); never tighter than the estimate's own
        uncertainty, so noise does not drag the reference about."""
        lim = self.limits
        floor = LEASH_SIGMAS * self.filter.z_std_m()
        shrunk = self._leash_now - LEASH_SHRINK_MPS * self._dt
        if self.n is not None:
            target = np.where(at_rest, lim.hover_leash_m, lim.tracking_leash_m)
            self._leash_now = np.where(target < self._leash_now, np.maximum(target, shrunk), target)
            return np.maximum(self._leash_now, floor)
        target = lim.hover_leash_m if at_rest else lim.tracking_leash_m
        self._leash_now = max(target, shrunk) if target < self._leash_now else target
        return max(self._leash_now, floor)

    def _update_rest(self, v_r: Value, a_r: Value) -> Value:
        """The reference at rest, with hysteresis (:func:`_at_rest`; back at rest only below ``REST_HYSTERESIS``
        of the thresholds)."""
        rest = _at_rest(v_r, a_r, np.where(self._rest, 1.0, REST_HYSTERESIS) if self.n is not None
                        else (1.0 if self._rest else REST_HYSTERESIS))
        self._rest = rest if self.n is None or isinstance(rest, np.ndarray) else np.full(self.n, rest)
        return rest

    def filter_input(self, u: Value) -> Value:
        """The filter's input for an applied command ``u``: its deviation in the design model's units
        (module docstring); for whoever predicts the filter outside :meth:`tick` (a late tick, the
        failsafe)."""
        return self._design_input(u, self._schedule(self.filter.disturbance_n, self._d_sched))

    def _law(self, z, v, t_dev, d, r, v_r, a_r, lo, hi):
        kz, kv, kt, ki = self._k
        u_h, c = self._sched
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
                self._start_takeoff()
            return self.u
        if self.phase == FLIGHT and setpoint <= lim.takeoff_altitude_m:
            self.phase, self._phase_t, self._touch_t = LANDING, 0.0, 0.0
            self._d_flight = float(f.disturbance_n)
            self.traj.set_limits(_with_descent(self._traj_limits, lim.landing_rate_mps))
            self.traj.target = float(f.z) - LANDING_TARGET_BELOW_M
        elif self.phase == LANDING and setpoint > lim.takeoff_altitude_m:
            self.phase = FLIGHT
            self.traj.set_limits(self._limits_now())
        self.traj.step(None if self.phase == LANDING else setpoint)
        lo, hi = self.flight_bounds()
        tr = self.traj
        z, v = float(f.z), float(f.v)
        at_rest = self._update_rest(tr.v, tr.a)  # the leash's and the integrator's (the leash moves r only)
        if self.phase == FLIGHT:
            leash = self._leash(at_rest)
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
        self.traj.set_limits(self._traj_limits)
        self.traj.reset(0.0)

    def _tick_batch(self, setpoint: np.ndarray, uniform: bool = False) -> np.ndarray:
        if self._all_flying and (setpoint[0] if uniform else setpoint.min()) > self.limits.takeoff_altitude_m:
            return self._tick_batch_flying(setpoint, uniform)
        self._unshare()  # leaving the fast path
        self._all_flying = False
        u = self._tick_batch_phases(setpoint)
        self._all_flying = bool((self.phase == FLIGHT).all())
        if self._all_flying and np.ptp(self.traj.r) == 0.0 and np.ptp(self.traj.v) == 0.0:
            # every vehicle took off together from the ground (z = 0 exactly while landed): one trajectory
            self._shared = ReferenceTrajectory(self.traj.limits, self._dt, float(self.traj.r[0]))
            self._shared.v, self._shared.a = float(self.traj.v[0]), float(self.traj.a[0])
            self._shared.target = float(self.traj.target[0])
        return u

    def _unshare(self) -> None:
        """Batch: the shared trajectory (the fast path) becomes each vehicle's own, from its state."""
        if self._shared is not None:
            for key in ("r", "v", "a", "j"):
                setattr(self.traj, key, np.full(self.n, getattr(self._shared, key)))
            self.traj.target = np.full(self.n, self._shared.target)
            self._shared = None

    def _keep_on_leash(self, leash: float, flying) -> None:
        """Batch: each flying vehicle's reference at most ``leash`` from its estimate."""
        tr, z = self.traj, self.filter.z
        tr.r = np.where(flying, z + np.minimum(np.maximum(tr.r - z, -leash), leash), tr.r)

    def _hold_trim_on_ground(self, flying) -> None:
        """The trim's uncertainty kept while the ground may still hold a vehicle in flight (fusion.py)."""
        low = flying & (self.filter.z < GROUND_HOLD_M)
        if low.any():
            self.filter.hold_trim_uncertainty(low)

    def _tick_batch_flying(self, setpoint: np.ndarray, uniform: bool) -> np.ndarray:
        """The common case of a Monte Carlo batch: every vehicle in flight, none landing."""
        f, dt = self.filter, self._dt
        self._phase_t = self._phase_t + dt
        lo, hi = self.flight_bounds()
        shared = self._shared
        if shared is not None and (uniform or np.ptp(setpoint) == 0.0):
            shared.step(float(setpoint[0]))
            r, v_r, a_r = shared.r, shared.v, shared.a
        else:
            self._unshare()
            self.traj.step(setpoint)
            r, v_r, a_r = self.traj.r, self.traj.v, self.traj.a
        at_rest = self._update_rest(v_r, a_r)  # the leash's and the integrator's (unsharing and the leash keep v, a)
        leash = self._leash(at_rest)
        if (np.abs(r - f.z) > leash).any():
            self._unshare()  # a vehicle off its leash: each its own trajectory from here
            self._keep_on_leash(leash, True)
            r, v_r, a_r = self.traj.r, self.traj.v, self.traj.a
        self._hold_trim_on_ground(np.ones(self.n, dtype=bool))
        u_cmd, u = self._law(f.z, f.v, f.thrust_dev_n, f.disturbance_n, r, v_r, a_r, lo, hi)
        if not isinstance(at_rest, np.ndarray):  # the shared trajectory's
            if at_rest:
                self.x_i = self.x_i + dt * ((r - f.z) + self._aw * (u - u_cmd))
        else:
            self.x_i = np.where(at_rest, self.x_i + dt * ((r - f.z) + self._aw * (u - u_cmd)), self.x_i)
        self.u, self.u_cmd = u, u_cmd
        return u

    def _tick_batch_phases(self, setpoint: np.ndarray) -> np.ndarray:
        lim, f, dt = self.limits, self.filter, self._dt
        ph = self.phase
        self._phase_t = self._phase_t + dt
        high = setpoint > lim.takeoff_altitude_m
        # (each np.where only when its mask holds somewhere: this path runs for every landing tick)
        start = (ph == LANDED) & high
        if start.any():
            self._wait_t = np.where(start, self._wait_t + dt, 0.0)
            start &= self.frame_ready() | (self._wait_t >= lim.takeoff_frame_wait_s)
        if start.any():
            self._spool_from = np.where(start, self.u, self._spool_from)
            self._phase_t = np.where(start, 0.0, self._phase_t)
            ph = np.where(start, TAKEOFF, ph)
        lo, hi = self.flight_bounds()
        spooling = ph == TAKEOFF
        if spooling.any():
            ph = np.where(spooling & ~high, LANDED, ph)
            hover = np.clip(SPOOL_FRACTION * self.hover_command(), lo, hi)
            frac = np.minimum(1.0, self._phase_t / lim.spool_time_s)
            spooled = (ph == TAKEOFF) & (frac >= 1.0)
        else:
            spooled = spooling
        if spooled.any():
            f.set_landed(f.landed_mask & ~spooled, gps_home=f.gps_class)
            self.traj.r = np.where(spooled, f.z, self.traj.r)
            self.traj.v = np.where(spooled, 0.0, self.traj.v)
            self.traj.a = np.where(spooled, 0.0, self.traj.a)
            self._start_takeoff()
        land = ((ph == FLIGHT) & ~high) | (ph == LANDING)
        new_land = (ph == FLIGHT) & ~high
        if new_land.any():
            self._d_flight = np.where(new_land, f.disturbance_n, self._d_flight)
            self._touch_t = np.where(new_land, 0.0, self._touch_t)
            ph = np.where(new_land, LANDING, ph)
        ph = np.where((ph == LANDING) & high, FLIGHT, ph)
        target = np.where(land, f.z - LANDING_TARGET_BELOW_M, setpoint)
        target = np.where(ph == LANDING, np.where(new_land, target, self.traj.target), target)
        # landing descends at the landing rate; the batch shares one set of limits, so the rate is
        # applied per vehicle by the descent target's gain (the landing reference aims far below)
        if (ph == LANDING).any():
            self.traj.set_limits(_with_descent(self._traj_limits, lim.landing_rate_mps))
        else:
            self.traj.set_limits(self._limits_now())
        self.traj.step(target)
        tr = self.traj
        ground = (ph == LANDED) | (ph == TAKEOFF)
        if ground.any():  # the reference waits on the ground until the spool-up ends
            tr.r = np.where(ground, f.z, tr.r)
            tr.v = np.where(ground, 0.0, tr.v)
            tr.a = np.where(ground, 0.0, tr.a)
        at_rest = self._update_rest(tr.v, tr.a)
        self._keep_on_leash(self._leash(at_rest), ph == FLIGHT)
        self._hold_trim_on_ground(ph == FLIGHT)
        u_cmd, u = self._law(f.z, f.v, f.thrust_dev_n, f.disturbance_n, tr.r, tr.v, tr.a, lo, hi)
        flying = (ph == FLIGHT) & at_rest
        self.x_i = np.where(flying, self.x_i + dt * ((tr.r - f.z) + self._aw * (u - u_cmd)), self.x_i)
        landing = ph == LANDING
        if landing.any():
            self._touch_z = np.where(self._touch_t == 0.0, f.z, self._touch_z)
        touching = landing & _touching(tr.r, f.z, self._touch_z, u, lo)
        self._touch_t = np.where(touching, self._touch_t + dt, 0.0)
        down = touching & (self._touch_t >= lim.touchdown_s)
        if down.any():
            ph = np.where(down, LANDED, ph)
        on_ground = (ph == LANDED) | (ph == TAKEOFF)
        if on_ground.any():
            if spooling.any():  # the vehicles taking off are among those spooling (frac, hover computed)
                u = np.where(ph == TAKEOFF, self._spool_from + frac * (hover - self._spool_from), u)
            u = np.where(ph == LANDED, min(max(lim.idle_thrust, self.u_min), self.u_max), u)
            u_cmd = np.where(on_ground, u, u_cmd)
            self.u_roll = np.where(on_ground, u, self.u_roll)
        if spooled.any():
            ph = np.where(spooled, FLIGHT, ph)
        touched = down if down.any() else None
        if touched is not None:
            f.x[touched, 3] = self._d_flight[touched]
            f.touch_down(touched)
        self.phase = ph
        self.u, self.u_cmd = u, u_cmd
        return u


def _touching(r: Value, z: Value, z0: Value, u: Value, lo: float) -> Value:
    """The touchdown conditions of one tick (module docstring: flight phase 3); ``z0`` the altitude estimate as
    the window began."""
    contact = (r < z - TOUCHDOWN_GAP_M) & (u <= lo + TOUCHDOWN_THRUST_BAND)
    still = abs(z - z0) < TOUCHDOWN_STILL_M
    return contact & still & (z < TOUCHDOWN_HEIGHT_M)


def _at_rest(v_r: Value, a_r: Value, scale: Value = 1.0) -> Value:
    """The reference is at rest (not in a manoeuvre): the integrator integrates, and the leash is the hover's.
    In hover the manoeuvres' tight leash moved the reference with the estimate's noise (10.7 % of the
    command above 10 Hz over 1016 draws at 2 cm, every source fused); with none, a payload picked up in
    hover was left to the slow position pole (not within 5 cm 6 s after it)."""
    return (abs(v_r) < scale * AT_REST_MPS) & (abs(a_r) < scale * AT_REST_MPS2)


def gain_ratio(u_hover: Value, u_trim: float) -> Value:
    """The input-gain ratio c of the gain scheduling: a hover command over the design's, within
    ``GAIN_RATIO_LIMITS`` (the flight controller's from the learnt trim, the analysis's from a plant's)."""
    lo, hi = GAIN_RATIO_LIMITS
    if isinstance(u_hover, np.ndarray):
        return np.minimum(np.maximum(u_hover / u_trim, lo), hi)
    return min(max(u_hover / u_trim, lo), hi)


def rolloff_alpha(rolloff_hz: float, dt: float) -> float:
    """Per-tick gain of the command roll-off u_roll += alpha (u_law - u_roll); 1 = no roll-off."""
    return 1.0 if rolloff_hz <= 0 else 1.0 - math.exp(-2.0 * math.pi * rolloff_hz * dt)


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
