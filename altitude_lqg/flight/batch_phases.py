"""The flight phases of a batch of n vehicles (the offline Monte Carlo): the same phase logic as
:meth:`FlightController._tick_one <altitude_lqg.flight.controller.FlightController>` for one vehicle, vectorised
with masks (each vehicle its own phase), and the fast path while every vehicle is in flight (one trajectory the
batch shares until a vehicle leaves its leash)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from altitude_lqg.flight.phases import FLIGHT, GROUND_HOLD_M, LANDED, LANDING, SPOOL_FRACTION, TAKEOFF
from altitude_lqg.flight.phases import touching as _touching
from altitude_lqg.flight.reference import LANDING_TARGET_BELOW_M

if TYPE_CHECKING:
    from altitude_lqg.flight.controller import FlightController


class BatchPhases:
    """The phase logic of a batch :class:`~altitude_lqg.flight.controller.FlightController` (its state is the
    controller's: arrays of shape (n,))."""

    def __init__(self, fc: FlightController) -> None:
        self.fc = fc

    def tick(self, setpoint: np.ndarray, uniform: bool = False) -> np.ndarray:
        fc = self.fc
        if fc._all_flying and (setpoint[0] if uniform else setpoint.min()) > fc.limits.takeoff_altitude_m:
            return self._flying(setpoint, uniform)
        fc.reference.unshare()  # leaving the fast path
        fc._all_flying = False
        u = self._phases(setpoint)
        fc._all_flying = bool((fc.phase == FLIGHT).all())
        if fc._all_flying and np.ptp(fc.traj.r) == 0.0 and np.ptp(fc.traj.v) == 0.0:
            fc.reference.share()  # every vehicle took off together from the ground: one trajectory
        return u

    def _hold_trim_on_ground(self, flying) -> None:
        """The trim's uncertainty kept while the ground may still hold a vehicle in flight (fusion.py)."""
        fc = self.fc
        low = flying & (fc.filter.z < GROUND_HOLD_M)
        if low.any():
            fc.filter.hold_trim_uncertainty(low)

    def _flying(self, setpoint: np.ndarray, uniform: bool) -> np.ndarray:
        """The common case of a Monte Carlo batch: every vehicle in flight, none landing."""
        fc = self.fc
        f, dt = fc.filter, fc._dt
        fc._phase_t = fc._phase_t + dt
        lo, hi = fc.flight_bounds()
        shared = fc.reference.shared
        if shared is not None and (uniform or np.ptp(setpoint) == 0.0):
            shared.step(float(setpoint[0]))
            r, v_r, a_r = shared.r, shared.v, shared.a
        else:
            fc.reference.unshare()
            fc.traj.step(setpoint)
            r, v_r, a_r = fc.traj.r, fc.traj.v, fc.traj.a
        at_rest = fc.reference.update_rest(v_r, a_r)  # the leash's and the integrator's (unsharing keeps v, a)
        leash = fc.reference.leash(at_rest)
        if (np.abs(r - f.z) > leash).any():
            fc.reference.unshare()  # a vehicle off its leash: each its own trajectory from here
            fc.reference.keep_on_leash(leash, True)
            r, v_r, a_r = fc.traj.r, fc.traj.v, fc.traj.a
        self._hold_trim_on_ground(np.ones(fc.n, dtype=bool))
        u_cmd, u = fc._law(f.z, f.v, f.thrust_dev_n, f.disturbance_n, r, v_r, a_r, lo, hi)
        if not isinstance(at_rest, np.ndarray):  # the shared trajectory's
            if at_rest:
                fc.x_i = fc.x_i + dt * ((r - f.z) + fc._aw * (u - u_cmd))
        else:
            fc.x_i = np.where(at_rest, fc.x_i + dt * ((r - f.z) + fc._aw * (u - u_cmd)), fc.x_i)
        fc.u, fc.u_cmd = u, u_cmd
        return u

    def _phases(self, setpoint: np.ndarray) -> np.ndarray:
        fc = self.fc
        lim, f, dt = fc.limits, fc.filter, fc._dt
        ph = fc.phase
        fc._phase_t = fc._phase_t + dt
        high = setpoint > lim.takeoff_altitude_m
        # (each np.where only when its mask holds somewhere: this path runs for every landing tick)
        start = (ph == LANDED) & high
        if start.any():
            fc._wait_t = np.where(start, fc._wait_t + dt, 0.0)
            start &= fc.frame_ready() | (fc._wait_t >= lim.takeoff_frame_wait_s)
        if start.any():
            fc._spool_from = np.where(start, fc.u, fc._spool_from)
            fc._phase_t = np.where(start, 0.0, fc._phase_t)
            ph = np.where(start, TAKEOFF, ph)
        lo, hi = fc.flight_bounds()
        spooling = ph == TAKEOFF
        if spooling.any():
            ph = np.where(spooling & ~high, LANDED, ph)
            hover = np.clip(SPOOL_FRACTION * fc.hover_command(), lo, hi)
            frac = np.minimum(1.0, fc._phase_t / lim.spool_time_s)
            spooled = (ph == TAKEOFF) & (frac >= 1.0)
        else:
            spooled = spooling
        if spooled.any():
            f.set_landed(f.landed_mask & ~spooled, gps_home=f.gps_class)
            fc.traj.r = np.where(spooled, f.z, fc.traj.r)
            fc.traj.v = np.where(spooled, 0.0, fc.traj.v)
            fc.traj.a = np.where(spooled, 0.0, fc.traj.a)
            fc.reference.start_takeoff(bool(np.any(fc.filter.gps_class)))
        land = ((ph == FLIGHT) & ~high) | (ph == LANDING)
        new_land = (ph == FLIGHT) & ~high
        if new_land.any():
            fc._d_flight = np.where(new_land, f.disturbance_n, fc._d_flight)
            fc._touch_t = np.where(new_land, 0.0, fc._touch_t)
            ph = np.where(new_land, LANDING, ph)
        ph = np.where((ph == LANDING) & high, FLIGHT, ph)
        target = np.where(land, f.z - LANDING_TARGET_BELOW_M, setpoint)
        target = np.where(ph == LANDING, np.where(new_land, target, fc.traj.target), target)
        # landing descends at the landing rate; the batch shares one set of limits, so the rate is
        # applied per vehicle by the descent target's gain (the landing reference aims far below)
        if (ph == LANDING).any():
            fc.traj.set_limits(fc.reference.landing_limits())
        else:
            fc.traj.set_limits(fc.reference.limits_now())
        fc.traj.step(target)
        tr = fc.traj
        ground = (ph == LANDED) | (ph == TAKEOFF)
        if ground.any():  # the reference waits on the ground until the spool-up ends
            tr.r = np.where(ground, f.z, tr.r)
            tr.v = np.where(ground, 0.0, tr.v)
            tr.a = np.where(ground, 0.0, tr.a)
        at_rest = fc.reference.update_rest(tr.v, tr.a)
        fc.reference.keep_on_leash(fc.reference.leash(at_rest), ph == FLIGHT)
        self._hold_trim_on_ground(ph == FLIGHT)
        u_cmd, u = fc._law(f.z, f.v, f.thrust_dev_n, f.disturbance_n, tr.r, tr.v, tr.a, lo, hi)
        flying = (ph == FLIGHT) & at_rest
        fc.x_i = np.where(flying, fc.x_i + dt * ((tr.r - f.z) + fc._aw * (u - u_cmd)), fc.x_i)
        landing = ph == LANDING
        if landing.any():
            fc._touch_z = np.where(fc._touch_t == 0.0, f.z, fc._touch_z)
        touching = landing & _touching(tr.r, f.z, fc._touch_z, u, lo)
        fc._touch_t = np.where(touching, fc._touch_t + dt, 0.0)
        down = touching & (fc._touch_t >= lim.touchdown_s)
        if down.any():
            ph = np.where(down, LANDED, ph)
        on_ground = (ph == LANDED) | (ph == TAKEOFF)
        if on_ground.any():
            if spooling.any():  # the vehicles taking off are among those spooling (frac, hover computed)
                u = np.where(ph == TAKEOFF, fc._spool_from + frac * (hover - fc._spool_from), u)
            u = np.where(ph == LANDED, min(max(lim.idle_thrust, fc.u_min), fc.u_max), u)
            u_cmd = np.where(on_ground, u, u_cmd)
            fc.u_roll = np.where(on_ground, u, fc.u_roll)
        if spooled.any():
            ph = np.where(spooled, FLIGHT, ph)
        touched = down if down.any() else None
        if touched is not None:
            f.x[touched, 3] = fc._d_flight[touched]
            f.touch_down(touched)
        fc.phase = ph
        fc.u, fc.u_cmd = u, u_cmd
        return u

