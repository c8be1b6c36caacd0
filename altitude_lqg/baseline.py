"""A PX4-style cascaded altitude controller, the baseline the LQG/LTR design is compared against.

Same interface as :class:`~altitude_lqg.controller.DigitalController` (batch arrays (n,)): per tick
``correct(y, gain)`` for each altitude sample, then ``u = update(r)``; attributes z (altitude
estimate), v, u (applied command), u_cmd (before the thrust limits). Coordinates are z up (PX4 works
in NED, z down; every sign below is PX4's, flipped).

Control law, PX4 v1.14 ``PositionControl`` (vertical axis, no tilt), defaults of the MPC_* parameters:

    v_sp  = MPC_Z_P (r - z_hat),  limited to [-MPC_Z_VEL_MAX_DN, MPC_Z_VEL_MAX_UP] = [-1.5, 3] m/s
    e_v   = v_sp - v_hat
    a_sp  = MPC_Z_VEL_P_ACC e_v + i_v - MPC_Z_VEL_D_ACC a_hat         (P 4, I 2, D 0)
    T     = u_hover (1 + a_sp / g)                                     (``_accelerationControl``:
            collective = a_sp,z u_hover / g - u_hover in NED, divided by the body-z tilt factor, 1 here)
    Tc    = clip(T, MPC_THR_MIN = 0.12, MPC_THR_MAX = 1)
    i_v  += MPC_Z_VEL_I_ACC e_v dt, except when Tc sits at a limit and e_v pushes further into it
            (PX4's vertical anti-windup), and |i_v| <= g (PX4 limits the vertical integrator to 1 g).

u_hover is the hover-thrust guess, the same trim guess the LQG controller starts from (the nominal
plant's m g / Tmax); PX4's hover-thrust estimator (MPC_USE_HTE) is not modelled, the velocity
integrator does the trimming, exactly as the LQG's integrator does. PX4 runs this at the estimator
rate (about 100-250 Hz); here it runs at the same 1 kHz tick as the LQG controller, and the step
reference is applied raw (PX4's flight tasks would smooth it with a jerk-limited trajectory, which
would make both controllers gentler).

Estimator (documented choice; PX4's EKF2 fuses an IMU, which this simulation does not have): a
three-state Kalman filter x = [z, z', b] with the acceleration the controller itself expects from
its command, a_u = g (u / u_hover - 1), as the known input, and b a random-walk acceleration bias
(as EKF2's accelerometer-bias state; here it absorbs the hover-thrust error, drag and wind):

    z' = v,  v' = a_u + b + w_a,  b' = w_b,    w_a: ACCEL_NOISE, w_b: BIAS_NOISE (white)

predicted every tick with the applied command and corrected with every altitude sample of the same
sensor, noise and period the LQG observer gets (taken from the ``ObserverGain`` passed to
``correct``), with the steady-state Kalman gain for that period (discrete ARE). It ignores the
thrust lag and drag the LQG observer models: that is the baseline's simpler model, not a handicap
added by hand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from altitude_lqg.design import ObserverGain
from altitude_lqg.model import GRAVITY


@dataclass(frozen=True)
class PX4Params:
    """PX4 multicopter position-control defaults used by the baseline (v1.14 names)."""

    mpc_z_p: float = 1.0  # [1/s] altitude error -> climb-rate setpoint
    mpc_z_vel_p_acc: float = 4.0  # [1/s] climb-rate error -> acceleration
    mpc_z_vel_i_acc: float = 2.0  # [1/s^2]
    mpc_z_vel_d_acc: float = 0.0  # [-]
    mpc_z_vel_max_up: float = 3.0  # [m/s]
    mpc_z_vel_max_dn: float = 1.5  # [m/s]
    mpc_thr_min: float = 0.12
    mpc_thr_max: float = 1.0
    accel_noise: float = 2.0  # [m/s^2/sqrt(Hz)] estimator process noise on acceleration
    bias_noise: float = 0.5  # [m/s^2/sqrt(s)] estimator random walk of the acceleration bias


def estimator_gain(period_s: float, noise_std_m: float, params: PX4Params) -> tuple[float, float, float]:
    """Steady-state Kalman correction gain (3,) of the [z, v, b] filter for samples every period_s."""
    h = period_s
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    qc = np.diag([0.0, params.accel_noise**2, params.bias_noise**2])
    big = np.zeros((6, 6))
    big[:3, :3] = -a * h
    big[:3, 3:] = qc * h
    big[3:, 3:] = a.T * h
    e = scipy.linalg.expm(big)
    phi = e[3:, 3:].T
    qd = phi @ e[:3, 3:]
    qd = 0.5 * (qd + qd.T)
    c = np.array([[1.0, 0.0, 0.0]])
    p = scipy.linalg.solve_discrete_are(phi.T, c.T, qd, np.array([[noise_std_m**2]]))
    gain = (p @ c.T / (c @ p @ c.T + noise_std_m**2)).ravel()
    return float(gain[0]), float(gain[1]), float(gain[2])


class PX4AltitudeController:
    """PX4-style cascade (P altitude, PID climb rate -> acceleration, hover-thrust feed-forward), batch n."""

    def __init__(
        self, u_hover: float, dt: float, batch: int, params: PX4Params | None = None, g: float = GRAVITY
    ) -> None:
        if not (0.0 < u_hover < 1.0):
            raise ValueError(f"hover thrust must be in (0, 1), got {u_hover}")
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be positive, got {dt}")
        self.params = params or PX4Params()
        self.u_hover = float(u_hover)
        self.dt = float(dt)
        self.g = float(g)
        self.batch = int(batch)
        self.u_min = self.params.mpc_thr_min
        self.u_max = self.params.mpc_thr_max
        self._gains: dict[tuple[float, float], tuple[float, float, float]] = {}
        self.reset()

    def reset(self, z: float | np.ndarray = 0.0, v: float | np.ndarray = 0.0) -> None:
        zero = np.zeros(self.batch)
        self.z = zero + z
        self.v = zero + v
        self.b = zero.copy()
        self.vel_int = zero.copy()
        self.u = zero + self.u_hover
        self.u_cmd = zero + self.u_hover

    def correct(self, y: np.ndarray, gain: ObserverGain) -> np.ndarray:
        """Altitude sample y [m] (n,); only the sensor period and noise are taken from ``gain``."""
        key = (gain.period_s, gain.noise_std_m)
        if key not in self._gains:
            self._gains[key] = estimator_gain(gain.period_s, gain.noise_std_m, self.params)
        l0, l1, l2 = self._gains[key]
        e = y - self.z
        self.z = self.z + l0 * e
        self.v = self.v + l1 * e
        self.b = self.b + l2 * e
        return e

    def update(self, r: float | np.ndarray) -> np.ndarray:
        """Command Tc (n,) for reference r [m]; then the estimator prediction with the applied command."""
        p = self.params
        v_sp = np.clip(p.mpc_z_p * (r - self.z), -p.mpc_z_vel_max_dn, p.mpc_z_vel_max_up)
        e_v = v_sp - self.v
        a_hat = self.g * (self.u / self.u_hover - 1.0) + self.b  # estimated acceleration (D term, 0 by default)
        a_sp = p.mpc_z_vel_p_acc * e_v + self.vel_int - p.mpc_z_vel_d_acc * a_hat
        u_cmd = self.u_hover * (1.0 + a_sp / self.g)
        u = np.fmin(np.fmax(u_cmd, self.u_min), self.u_max)  # fmax ignores NaN: a NaN command gives u_min
        # PX4's vertical anti-windup: no integration that would push further into a thrust limit
        frozen = ((u <= self.u_min) & (e_v <= 0.0)) | ((u >= self.u_max) & (e_v >= 0.0))
        self.vel_int = np.clip(self.vel_int + np.where(frozen, 0.0, p.mpc_z_vel_i_acc * e_v * self.dt), -self.g, self.g)
        # estimator prediction over one tick with the command just applied
        acc = self.g * (u / self.u_hover - 1.0) + self.b
        dt = self.dt
        self.z = self.z + self.v * dt + 0.5 * dt * dt * acc
        self.v = self.v + dt * acc
        self.u = u
        self.u_cmd = u_cmd
        return u
