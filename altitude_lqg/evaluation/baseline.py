"""A PX4-style cascaded altitude controller, the baseline the LQG/LTR design is compared against.

Same interface as :class:`~altitude_lqg.estimation.digital_controller.DigitalController` (batch arrays (n,)): per tick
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

u_hover starts as the hover-thrust guess, the same trim guess the LQG controller starts from (the nominal
plant's m g / Tmax, PX4's MPC_THR_HOVER), and follows PX4's hover-thrust estimator
(``mc_hover_thrust_estimator``, MPC_USE_HTE = 1, PX4's default; :class:`HoverThrustEstimator`) once that is
valid, the velocity integrator shifted so that the command does not jump (as PX4's
``PositionControl::updateHoverThrust``). PX4 runs this at the estimator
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

from altitude_lqg.plant.model import GRAVITY
from altitude_lqg.synthesis.design import ObserverGain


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
    # the hover-thrust estimator (HTE_* defaults); off: the velocity integrator alone trims, as before
    use_hte: bool = True  # MPC_USE_HTE
    hte_ht_noise: float = 0.0036  # [normalised thrust / s] HTE_HT_NOISE
    hte_acc_gate: float = 3.0  # [SD] HTE_ACC_GATE
    hte_ht_err_init: float = 0.1  # [normalised thrust] HTE_HT_ERR_INIT
    hte_thr_range: float = 0.2  # HTE_THR_RANGE: the estimate stays within MPC_THR_HOVER +- this
    hte_vz_thr: float = 2.0  # [m/s] HTE_VZ_THR: faster climbs and descents count less
    hte_rate_hz: float = 100.0  # EKF2's local-position rate, on which the estimator runs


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


class HoverThrustEstimator:
    """PX4's hover-thrust estimator (``mc_hover_thrust_estimator``: a one-state Kalman filter on the hover
    thrust h), batch n. The vertical acceleration predicted from the thrust u is g (u / h - 1); each update
    fuses the measured acceleration with the innovation gated at ``hte_acc_gate`` sigma, learns the
    measurement noise from the residuals (forgetting over 2 s, variance in [1, 400] (m/s^2)^2, a 1 s low-pass
    removing their bias), bumps the state variance when the low-passed test ratio shows a lasting offset,
    and holds h within MPC_THR_HOVER +- ``hte_thr_range``. It runs once in the air (above 1 m, PX4's
    ``dist_bottom`` test) and is valid once its variance is below 0.001 with a passing test ratio."""

    NOISE_TC_S = 2.0
    LPF_TC_S = 1.0
    VALID_VAR = 1e-3

    def __init__(self, u_hover: float, batch: int, params: PX4Params, g: float = GRAVITY) -> None:
        self.params = params
        self.g = float(g)
        self.h_min = min(max(u_hover - params.hte_thr_range, 0.0), 0.8)
        self.h_max = min(max(u_hover + params.hte_thr_range, 0.2), 0.9)
        zero = np.zeros(batch)
        self.h = zero + u_hover
        self.var = zero + params.hte_ht_err_init**2
        self.acc_var = zero + 5.0
        self.residual_lpf = zero.copy()
        self.ratio_lpf = zero.copy()
        self.in_air = np.zeros(batch, dtype=bool)
        self.valid = np.zeros(batch, dtype=bool)

    def update(self, acc_z: np.ndarray, u: np.ndarray, z: np.ndarray, vz: np.ndarray, dt: float) -> None:
        """One update with the measured vertical acceleration ``acc_z`` [m/s^2], the applied thrust ``u``, the
        altitude ``z`` and climb rate ``vz`` estimates, ``dt`` [s] since the last."""
        p = self.params
        self.in_air |= z > 1.0
        run = self.in_air
        var = self.var + np.where(run, p.hte_ht_noise**2 * dt * dt, 0.0)
        scale = np.maximum(np.abs(vz) - p.hte_vz_thr + 1.0, 1.0) ** 2
        h_jac = -self.g * u / (self.h * self.h)
        r = self.acc_var * scale
        s = np.maximum(h_jac * var * h_jac + r, r)
        innov = acc_z - (self.g * u / self.h - self.g)
        ratio = innov * innov / (p.hte_acc_gate**2 * s)
        fuse = run & (ratio < 1.0)
        k = var * h_jac / s
        self.h = np.where(fuse, np.clip(self.h + k * innov, self.h_min, self.h_max), self.h)
        var = np.where(fuse, np.clip((1.0 - k * h_jac) * var, 1e-10, 1.0), var)
        residual = np.where(fuse, acc_z - (self.g * u / self.h - self.g), innov)
        # a lasting offset (the hover thrust changed, or the filter diverges): let the state move again
        var = np.where(run & ~fuse & (np.abs(self.ratio_lpf) > 0.2), var + 1e3 * p.hte_ht_noise**2 * dt, var)
        a_lpf = dt / (self.LPF_TC_S + dt)
        self.residual_lpf = np.where(run, (1 - a_lpf) * self.residual_lpf + a_lpf * residual, self.residual_lpf)
        signed = np.sign(innov) * np.minimum(ratio, 1.0)
        self.ratio_lpf = np.where(run, (1 - a_lpf) * self.ratio_lpf + a_lpf * signed, self.ratio_lpf)
        a_n = dt / (self.NOISE_TC_S + dt)
        unbiased = residual - self.residual_lpf
        learnt = np.clip((1 - a_n) * self.acc_var + a_n * (unbiased * unbiased + h_jac * var * h_jac), 1.0, 400.0)
        self.acc_var = np.where(run, learnt, self.acc_var)
        self.var = var
        self.valid = run & (self.var < self.VALID_VAR) & (self.valid | (ratio < 1.0))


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
        # the hover-thrust estimator's updates: every ``_hte_every`` ticks
        self._hte_every = max(1, round(1.0 / (self.params.hte_rate_hz * self.dt)))
        self.reset()

    def reset(self, z: float | np.ndarray = 0.0, v: float | np.ndarray = 0.0) -> None:
        zero = np.zeros(self.batch)
        self.z = zero + z
        self.v = zero + v
        self.b = zero.copy()
        self.vel_int = zero.copy()
        self.u = zero + self.u_hover
        self.u_cmd = zero + self.u_hover
        self.u_ff = zero + self.u_hover  # the hover thrust the command is scaled by (the HTE's once valid)
        self.hte = HoverThrustEstimator(self.u_hover, self.batch, self.params, self.g) if self.params.use_hte else None
        self._ticks = 0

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
        if self.hte is not None and self._ticks % self._hte_every == 0:
            self._follow_hover_thrust(a_hat, p.mpc_z_vel_p_acc * e_v - p.mpc_z_vel_d_acc * a_hat)
        self._ticks += 1
        a_sp = p.mpc_z_vel_p_acc * e_v + self.vel_int - p.mpc_z_vel_d_acc * a_hat
        u_cmd = self.u_ff * (1.0 + a_sp / self.g)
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

    def _follow_hover_thrust(self, a_hat: np.ndarray, a_other: np.ndarray) -> None:
        """Update the hover-thrust estimator with the estimated acceleration and take its estimate where valid;
        the velocity integrator absorbs the change so that u_ff (1 + a_sp / g) is the same before and after.

        This simulation has no IMU: the filter's a_hat stands for EKF2's accelerometer-based one. It learns a
        trim error through the bias state over seconds, so the estimate converges more slowly than PX4's
        (the heaviest corners, 0.19 above the guess: 0.025 short after 30 s of hover, 0.007 after 60 s)."""
        assert self.hte is not None
        self.hte.update(a_hat, self.u, self.z, self.v, self._hte_every * self.dt)
        new = np.where(self.hte.valid, self.hte.h, self.u_ff)
        a_sp = a_other + self.vel_int
        shifted = (a_sp + self.g) * self.u_ff / new - self.g
        self.vel_int = np.clip(self.vel_int + shifted - a_sp, -self.g, self.g)
        self.u_ff = new
