"""LQG/LTR synthesis (sections 3, 4.3, 4.4) and its 1 kHz digital form (section 4.5).

Continuous design (docs/derivation.md sections 2 and 3, the paper's slips corrected):
    LQR on the integrator-augmented plant, u = -K x, K = R^-1 B' X,
        0 = A'X + XA - X B R^-1 B' X + Q,  Q = diag(1, 0.1, 0, q_I)
    Kalman observer on the plant without the integrator, LTR at the plant input:
        Bw = I, Qn = mu^2 Qn0 + B B', Rn = mu^2 Rn0,  Kf = P C' Rn^-1

Digital form: zero-order-hold plant, discrete LQR with the same weights (per unit time), and a
predictor/corrector Kalman filter whose correction gain is computed for each sensor's own sample
period and noise (``observer_gain``); the paper's design corresponds to a measurement every tick
with variance mu^2 Rn0 / dt, i.e. the continuous measurement noise intensity Rn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import control
import numpy as np
import scipy.linalg
import scipy.signal

from altitude_lqg.core.errors import UserError
from altitude_lqg.plant.model import PlantParams, augmented_plant, linear_plant

DEFAULT_RATE_HZ = 1000.0


@dataclass(frozen=True)
class DesignWeights:
    """The design knobs of the paper: Q = diag(q_z, q_v, q_t, q_i), R, mu, Rn0 (Qn0 = I)."""

    q_z: float = 1.0
    q_v: float = 0.1
    q_t: float = 0.0
    q_i: float = 0.5
    r: float = 1e-2
    mu: float = 1e-2
    rn0: float = 1.0

    def __post_init__(self) -> None:
        for name in ("q_z", "q_v", "q_t", "q_i"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise UserError(f"design weight {name} must be >= 0, got {v!r}")
        for name in ("r", "mu", "rn0"):
            v = getattr(self, name)
            if not math.isfinite(v) or v <= 0:
                raise UserError(f"design weight {name} must be > 0, got {v!r}")
        if self.q_i <= 0:
            raise UserError(f"design weight q_i must be > 0 (the integrator must be weighted), got {self.q_i!r}")

    @property
    def q(self) -> np.ndarray:
        return np.diag([self.q_z, self.q_v, self.q_t, self.q_i])

    @property
    def qn(self) -> np.ndarray:
        """Unscaled fictitious noise Qn0 = I; Qn = mu^2 Qn0 + B B' is built per plant."""
        return np.eye(3)


# The default design flown with the fused estimator (issue 10): meets the four bounds on the paper's design
# loop (the LTR one; worst +1.34 dB, the cap of (19) at DC for any integrating design). The loops flown
# (fused_analysis: the fused filter linearised at hover with each source's latency, worst of nominal + 16
# Table 1 corners) are stable with gain margins >= 8.5 dB and phase margins of 36.5 deg (barometer), 38.3
# (GPS as reference with the barometer), 57.8 (GPS alone), 28.8 (SLAM alone) and 29.2 (every source): the
# last two fly the precise class's position weight and miss the 30 deg target by 1.2 and 0.8 deg (30.2
# and 30.7 without the latency). A soft position loop (the reference trajectory's feed-forward does the
# tracking), strong velocity damping and a slow integrator (the disturbance state holds the trim).
# ``design --fused-search`` chose it before the latency was analysed; with it, neither it nor its q_z
# neighbours (3, 10) meet every flown margin (the precise class's loops do not fly the searched q_z; the
# full grid is not re-run here).
FUSED_WEIGHTS = DesignWeights(q_z=1.0, q_v=30.0, q_t=2.4e-5, q_i=0.01, r=30.0, mu=1e-4)


@dataclass(frozen=True)
class ContinuousDesign:
    """Continuous LQG/LTR controller for one plant; shapes in the field comments."""

    plant: PlantParams
    weights: DesignWeights
    a: np.ndarray  # (3, 3) plant, deviation coordinates
    b: np.ndarray  # (3, 1)
    c: np.ndarray  # (1, 3)
    a_aug: np.ndarray  # (4, 4)
    b_aug: np.ndarray  # (4, 1)
    k: np.ndarray  # (4,) u = -K [z, z', T - m g, x_I]
    x_riccati: np.ndarray  # (4, 4) LQR Riccati solution
    kf: np.ndarray  # (3,) observer gain
    p_riccati: np.ndarray  # (3, 3) filter Riccati solution
    qn: np.ndarray  # (3, 3) process noise intensity used
    rn: float  # measurement noise intensity used [m^2 s]

    def controller_ss(self) -> control.StateSpace:
        """K(s): the LQG controller from measured z to u (r = 0), states [x_hat(3), x_I].

        Negative feedback convention: u = -K(s) y, so the loop broken at the plant input is
        L(s) = K(s) G(s).
        """
        kx = self.k[None, :3]
        ki = self.k[3]
        kf = self.kf[:, None]
        a = np.zeros((4, 4))
        a[:3, :3] = self.a - self.b @ kx - kf @ self.c
        a[:3, 3:] = -self.b * ki
        b = np.zeros((4, 1))
        b[:3] = kf
        b[3, 0] = -1.0  # x_I' = r - y
        c = np.hstack([kx, [[ki]]])  # K(s) gives +Kx x_hat + Ki x_I = -u
        return control.ss(a, b, c, np.zeros((1, 1)))

    def plant_ss(self) -> control.StateSpace:
        return control.ss(self.a, self.b, self.c, np.zeros((1, 1)))


def design_continuous(plant: PlantParams, weights: DesignWeights | None = None) -> ContinuousDesign:
    """LQR with integrator + LTR Kalman observer for ``plant``, with python-control."""
    w = weights or DesignWeights()
    a, b, c = linear_plant(plant)
    aa, ba = augmented_plant(plant)
    k, x, _ = control.lqr(aa, ba, w.q, np.array([[w.r]]))
    qn = w.mu**2 * w.qn + b @ b.T
    rn = w.mu**2 * w.rn0
    kf, p, _ = control.lqe(a, np.eye(3), c, qn, np.array([[rn]]))
    return ContinuousDesign(
        plant=plant,
        weights=w,
        a=a,
        b=b,
        c=c,
        a_aug=aa,
        b_aug=ba,
        k=np.asarray(k).ravel(),
        x_riccati=np.asarray(x),
        kf=np.asarray(kf).ravel(),
        p_riccati=np.asarray(p),
        qn=qn,
        rn=rn,
    )


@dataclass(frozen=True)
class ObserverGain:
    """Correction gain of the predictor/corrector observer for one sensor.

    ``l`` (3,) multiplies the innovation y - z_hat; ``innovation_std_m`` is the steady-state
    standard deviation of that innovation (for gating); valid for samples ``period_s`` apart with
    measurement noise ``noise_std_m``.
    """

    l: tuple[float, float, float]
    innovation_std_m: float
    period_s: float
    noise_std_m: float


def _van_loan(a: np.ndarray, qc: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Phi = e^{A h} and Qd = int_0^h e^{A s} Qc e^{A' s} ds (Van Loan's method).

    Van Loan's block exponential holds e^{-A h}, which overflows the precision of the small block for
    long periods of a stiff A (a 0.5 Hz sensor with tau = 0.05 s): apply it over h / 2^k <= 10 ms
    and double up, Qd(2d) = Qd(d) + Phi(d) Qd(d) Phi(d)'.
    """
    n = a.shape[0]
    doublings = max(0, math.ceil(math.log2(h / 0.01))) if h > 0.01 else 0
    step = h / 2**doublings
    big = np.zeros((2 * n, 2 * n))
    big[:n, :n] = -a * step
    big[:n, n:] = qc * step
    big[n:, n:] = a.T * step
    e = scipy.linalg.expm(big)
    phi = e[n:, n:].T
    qd = phi @ e[:n, n:]
    for _ in range(doublings):
        qd = qd + phi @ qd @ phi.T
        phi = phi @ phi
    return phi, 0.5 * (qd + qd.T)


def observer_gain(
    design: ContinuousDesign, period_s: float, noise_std_m: float, input_noise_scale: float = 1.0
) -> ObserverGain:
    """Steady-state Kalman correction gain for samples every ``period_s`` with std ``noise_std_m``.

    The process noise is the design's LTR intensity mu^2 Qn0 + s B B' (s = ``input_noise_scale``,
    1 for the paper's recovery), so with noise_std_m^2 * period_s = Rn the observer is the
    discrete equivalent of the paper's; a noisier or slower sensor gets a slower observer, and
    s < 1 trades recovery for less noise from a poor sensor (GPS).
    """
    if not (input_noise_scale > 0 and math.isfinite(input_noise_scale)):
        raise UserError(f"observer input noise scale must be positive, got {input_noise_scale!r}")
    if not (period_s > 0 and math.isfinite(period_s)):
        raise UserError(f"sensor period must be positive, got {period_s!r}")
    if not (noise_std_m > 0 and math.isfinite(noise_std_m)):
        raise UserError(f"sensor noise must be positive, got {noise_std_m!r}")
    qn = design.weights.mu**2 * design.weights.qn + input_noise_scale * (design.b @ design.b.T)
    phi, qd = _van_loan(design.a, qn, period_s)
    r = np.array([[noise_std_m**2]])
    # Prior covariance from the filtering DARE (dual of LQR): P = Phi P Phi' - ... + Qd
    try:
        p_prior = scipy.linalg.solve_discrete_are(phi.T, design.c.T, qd, r)
        s = (design.c @ p_prior @ design.c.T + r).item()
        if not (math.isfinite(s) and s >= noise_std_m**2 * (1 - 1e-9)):
            raise ValueError(f"innovation variance {s!r}")
    except (ValueError, np.linalg.LinAlgError) as err:
        # slow sensors with a large input-noise weight make the filter Riccati equation ill-posed
        raise UserError(
            f"no observer for a sensor at {1 / period_s:g} Hz, noise {noise_std_m:g} m, input noise scale "
            f"{input_noise_scale:g}: {str(err).splitlines()[0]}"
        ) from None
    gain = (p_prior @ design.c.T / s).ravel()
    error_dynamics = (np.eye(3) - gain[:, None] @ design.c) @ phi
    if not np.all(np.isfinite(gain)) or np.max(np.abs(np.linalg.eigvals(error_dynamics))) >= 1.0:
        # the Riccati solver can return a non-stabilising solution when the problem is this ill-posed
        raise UserError(
            f"no stable observer for a sensor at {1 / period_s:g} Hz, noise {noise_std_m:g} m, "
            f"input noise scale {input_noise_scale:g}"
        )
    return ObserverGain(
        l=(float(gain[0]), float(gain[1]), float(gain[2])),
        innovation_std_m=math.sqrt(s),
        period_s=period_s,
        noise_std_m=noise_std_m,
    )


@dataclass(frozen=True)
class DigitalGains:
    """Everything the digital controller (Fig. 8) needs, for one nominal plant and rate.

    Observer model in deviation coordinates x = [z, z', T - m g], u = Tc - u_trim:
        x_prior[k+1] = phi x[k] + gamma (u_applied[k] - u_trim)
    Control law: u = u_trim - kd [z_hat - r, z'_hat, T_hat - m g, x_I]; x_I[k+1] = x_I[k] + dt (r - y), y the
    latest altitude measurement (eq. 9).
    """

    rate_hz: float
    dt: float
    phi: np.ndarray  # (3, 3)
    gamma: np.ndarray  # (3,)
    kd: np.ndarray  # (4,) discrete LQR gain
    k_continuous: np.ndarray  # (4,)
    kf_continuous: np.ndarray  # (3,)
    observer_every_tick: ObserverGain  # the paper's observer, measurement every tick
    u_trim: float
    hover_thrust_n: float
    thrust_max_n: float
    anti_windup_gain: float  # delta: x_I' += delta (u_sat - u_cmd); 1/(-K_I T_t)
    plant: PlantParams = field(repr=False)
    weights: DesignWeights = field(repr=False)
    # command path: time constant of the first-order reference prefilter the design was tuned with
    # (0 = the paper's plain error feed-forward); DigitalController uses it unless told otherwise
    ref_time_constant_s: float = 0.0


def digital_gains(
    design: ContinuousDesign, rate_hz: float = DEFAULT_RATE_HZ, anti_windup_time_s: float = 0.2
) -> DigitalGains:
    """ZOH discretisation of plant and integrator, discrete LQR, paper observer at every tick."""
    if not (rate_hz > 0 and math.isfinite(rate_hz)):
        raise UserError(f"controller rate must be positive, got {rate_hz!r}")
    if not (anti_windup_time_s > 0 and math.isfinite(anti_windup_time_s)):
        raise UserError(f"anti-windup time must be positive, got {anti_windup_time_s!r}")
    dt = 1.0 / rate_hz
    phi, gam, *_ = scipy.signal.cont2discrete((design.a, design.b, design.c, np.zeros((1, 1))), dt, method="zoh")
    phi_a = np.zeros((4, 4))
    phi_a[:3, :3] = phi
    phi_a[3, :3] = -dt * design.c[0]
    phi_a[3, 3] = 1.0
    gam_a = np.vstack([gam, [[0.0]]])
    w = design.weights
    kd, _, _ = control.dlqr(phi_a, gam_a, w.q * dt, np.array([[w.r * dt]]))
    kd = np.asarray(kd).ravel()
    every_tick = observer_gain(design, dt, math.sqrt(design.rn / dt))
    ki = kd[3]
    if ki >= 0:
        raise UserError("design gives a non-negative integrator gain; check the weights")
    p = design.plant
    return DigitalGains(
        rate_hz=rate_hz,
        dt=dt,
        phi=phi,
        gamma=gam.ravel(),
        kd=kd,
        k_continuous=design.k,
        kf_continuous=design.kf,
        observer_every_tick=every_tick,
        u_trim=p.u_trim,
        hover_thrust_n=p.hover_thrust_n,
        thrust_max_n=p.tmax,
        anti_windup_gain=1.0 / (-ki * anti_windup_time_s),
        plant=p,
        weights=w,
    )


def design(plant: PlantParams, weights: DesignWeights | None = None, rate_hz: float = DEFAULT_RATE_HZ) -> DigitalGains:
    """Continuous LQG/LTR design of ``plant`` and its digital form at ``rate_hz``."""
    return digital_gains(design_continuous(plant, weights), rate_hz)


_REDONE: dict[tuple, DigitalGains] = {}


def with_position_weight(gains: DigitalGains, q_z: float) -> DigitalGains:
    """``gains`` with the discrete LQR redone at position weight ``q_z``, the plant, the other weights and
    the rate as designed (0, or ``q_z`` as designed: ``gains`` themselves). Memoised."""
    if q_z <= 0 or q_z == gains.weights.q_z:
        return gains
    key = (gains.kd.tobytes(), gains.rate_hz, gains.plant, gains.weights, float(q_z))
    hit = _REDONE.get(key)
    if hit is None:
        redone = design(gains.plant, replace(gains.weights, q_z=q_z), gains.rate_hz)
        hit = replace(gains, kd=redone.kd, k_continuous=redone.k_continuous, weights=redone.weights)
        _REDONE[key] = hit
    return hit


def sensor_observer_gain(
    gains: DigitalGains, period_s: float, noise_std_m: float, input_noise_scale: float = 1.0
) -> ObserverGain:
    """Observer correction gain of ``gains``' design for a sensor (see :func:`observer_gain`)."""
    return observer_gain(design_continuous(gains.plant, gains.weights), period_s, noise_std_m, input_noise_scale)
