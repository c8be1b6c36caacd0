"""Vertical wind for the plant: steady wind, 1-cosine gusts and Dryden turbulence (vectorised over n).

The plant (:class:`~altitude_lqg.plant.model.NonlinearPlant`) takes a vertical wind w [m/s, positive up]
that the drag acts on (m z'' + zeta (z' - w) = T - m g). :class:`WindModel` produces it, one call of
``step(t)`` per simulation tick, as the sum of three parts:

* steady wind ``steady_mps``;
* 1-cosine gusts (the discrete-gust shape of MIL-F-8785C / CS-25): for a gust starting at t0 with
  duration d and amplitude A,
      w(t) = A/2 (1 - cos(2 pi (t - t0) / d))   for t0 <= t <= t0 + d, else 0,
  so the gust peaks at A at t0 + d/2 and its mean over the window is A/2;
* Dryden vertical turbulence, MIL-F-8785C form, frozen turbulence field flown through at airspeed V
  with turbulence scale length L (time constant T = L / V):
      H_w(s) = sigma sqrt(L / (pi V)) (1 + sqrt(3) (L/V) s) / (1 + (L/V) s)^2.
  Driven by white noise of (two-sided) intensity pi, i.e. the MIL normalisation, this gives output
  variance exactly sigma^2 (the integral of |H|^2 d omega / (2 pi) is sigma^2 / pi). We realise it as
  sigma sqrt(T) (1 + sqrt(3) T s) / (1 + T s)^2 driven by unit-intensity white noise (the same
  process), in controllable canonical state space, discretised exactly (x_{k+1} = Ad x_k + e_k with
  Ad = exp(A dt) and the covariance of e_k from Van Loan's method), and started from the stationary
  covariance, so the std is sigma from the first tick and the sampled process has the continuous
  autocorrelation R(tau) = sigma^2 (1 - tau / (2 T)) exp(-tau / T) at the sample times (zero at
  tau = 2 T). The output std is sigma by construction, whatever dt.

Parameters (``WindConfig``): turbulence_sigma_mps (sigma, m/s), turbulence_length_m (L, m; MIL-F-8785C
uses L_w = h at low altitude h, so a few metres to tens of metres near the ground), airspeed_mps (V, m/s;
for a hovering multicopter this is the mean horizontal wind that carries the field past it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from altitude_lqg.core.errors import UserError

NOISE_CHUNK = 1024  # ticks of turbulence noise drawn per generator call


def _finite(name: str, value: float, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise UserError(f"wind: {name} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise UserError(f"wind: {name} must be positive, got {value!r}")
    if nonneg and value < 0:
        raise UserError(f"wind: {name} must be >= 0, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Gust:
    """A 1-cosine vertical gust: starts at start_s [s], lasts duration_s [s], peaks at amplitude_mps [m/s]."""

    start_s: float
    duration_s: float
    amplitude_mps: float

    def __post_init__(self) -> None:
        _finite("gust start_s", self.start_s)
        _finite("gust duration_s", self.duration_s, positive=True)
        _finite("gust amplitude_mps", self.amplitude_mps)

    def value(self, t: float | np.ndarray) -> float | np.ndarray:
        """Gust wind [m/s] at time(s) t [s]: A/2 (1 - cos(2 pi (t - t0)/d)) inside the window, 0 outside."""
        tt = np.asarray(t, dtype=float)
        phase = (tt - self.start_s) / self.duration_s
        inside = (phase >= 0.0) & (phase <= 1.0)
        w = np.where(inside, 0.5 * self.amplitude_mps * (1.0 - np.cos(2.0 * math.pi * phase)), 0.0)
        return float(w) if w.ndim == 0 else w


@dataclass(frozen=True)
class WindConfig:
    """Vertical wind scenario: steady part, gusts, Dryden turbulence (sigma, scale length L, airspeed V)."""

    steady_mps: float = 0.0
    gusts: tuple[Gust, ...] = ()
    turbulence_sigma_mps: float = 0.0
    turbulence_length_m: float = 10.0
    airspeed_mps: float = 5.0

    def __post_init__(self) -> None:
        _finite("steady_mps", self.steady_mps)
        _finite("turbulence_sigma_mps", self.turbulence_sigma_mps, nonneg=True)
        _finite("turbulence_length_m", self.turbulence_length_m, positive=True)
        _finite("airspeed_mps", self.airspeed_mps, positive=True)
        if not all(isinstance(g, Gust) for g in self.gusts):
            raise UserError("wind: gusts must be Gust(start_s, duration_s, amplitude_mps) entries")

    @property
    def turbulence_time_constant_s(self) -> float:
        """T = L / V [s]: the Dryden filter's time constant."""
        return self.turbulence_length_m / self.airspeed_mps

    @property
    def is_calm(self) -> bool:
        return self.steady_mps == 0.0 and not self.gusts and self.turbulence_sigma_mps == 0.0


def dryden_vertical_ss(sigma_mps: float, time_constant_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of sigma sqrt(T) (1 + sqrt(3) T s)/(1 + T s)^2 for unit-intensity white noise input.

    Equal in distribution to the MIL-F-8785C H_w(s) with white noise of intensity pi; stationary
    output variance sigma^2.
    """
    t = time_constant_s
    a = np.array([[0.0, 1.0], [-1.0 / t**2, -2.0 / t]])
    b = np.array([[0.0], [1.0]])
    c = sigma_mps * math.sqrt(t) * np.array([[1.0 / t**2, math.sqrt(3.0) / t]])
    return a, b, c


def dryden_autocorrelation(tau_s: float | np.ndarray, sigma_mps: float, time_constant_s: float) -> np.ndarray:
    """R(tau) = sigma^2 (1 - |tau|/(2T)) exp(-|tau|/T) [m^2/s^2] of the Dryden vertical component."""
    x = np.abs(np.asarray(tau_s, dtype=float)) / time_constant_s
    return sigma_mps**2 * (1.0 - 0.5 * x) * np.exp(-x)


class WindModel:
    """Vertical wind for n vehicles: ``step(t)`` once per tick of length dt returns w (n,) [m/s, up].

    Gusts and the steady part are the same for every vehicle; the turbulence is independent per
    vehicle (one seeded generator, so ``seed`` reproduces a run). The turbulence state advances by
    dt on every call, whatever t is passed; gusts are evaluated at t.
    """

    def __init__(self, config: WindConfig, dt: float, n: int = 1, seed: int = 0) -> None:
        _finite("dt", dt, positive=True)
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise UserError(f"wind: n must be a positive integer, got {n!r}")
        self.config = config
        self.dt = float(dt)
        self.n = int(n)
        self.rng = np.random.default_rng(seed)
        # gusts as plain floats: step() is called at 1 kHz by the simulator node, so no numpy per gust
        self._gusts = tuple((g.start_s, g.duration_s, 0.5 * g.amplitude_mps) for g in config.gusts)
        sigma = config.turbulence_sigma_mps
        self._turbulent = sigma > 0.0
        if self._turbulent:
            a, b, c = dryden_vertical_ss(sigma, config.turbulence_time_constant_s)
            # Van Loan: exp([[-A, B B'], [0, A']] dt) gives Ad and the discrete noise covariance
            big = np.zeros((4, 4))
            big[:2, :2] = -a * self.dt
            big[:2, 2:] = b @ b.T * self.dt
            big[2:, 2:] = a.T * self.dt
            e = scipy.linalg.expm(big)
            ad = e[2:, 2:].T
            qd = ad @ e[:2, 2:]
            qd = 0.5 * (qd + qd.T)
            p_stat = scipy.linalg.solve_continuous_lyapunov(a, -b @ b.T)
            self._ad = ad
            self._qd_chol = np.linalg.cholesky(qd + 1e-300 * np.eye(2))
            self._c = c[0]
            # scalar coefficients for the elementwise update (the matrix form above is the reference)
            (self._a00, self._a01), (self._a10, self._a11) = (tuple(map(float, row)) for row in ad)
            self._l00, self._l10, self._l11 = (float(self._qd_chol[i, j]) for i, j in ((0, 0), (1, 0), (1, 1)))
            self._c0, self._c1 = float(c[0, 0]), float(c[0, 1])
            # start in the stationary distribution so the statistics hold from t = 0
            x = self.rng.standard_normal((self.n, 2)) @ np.linalg.cholesky(p_stat).T
            self._x0, self._x1 = (float(x[0, 0]), float(x[0, 1])) if self.n == 1 else (x[:, 0].copy(), x[:, 1].copy())
            self.stationary_std_mps = float(math.sqrt(c[0] @ p_stat @ c[0]))
            # white noise drawn in chunks (one generator call per NOISE_CHUNK ticks)
            self._noise: np.ndarray | list[list[float]] = []
            self._k = 0
        else:
            self.stationary_std_mps = 0.0

    def turbulence(self) -> np.ndarray:
        """Current turbulence value (n,) [m/s] (0 when sigma is 0)."""
        if not self._turbulent:
            return np.zeros(self.n)
        return np.zeros(self.n) + (self._x0 * self._c0 + self._x1 * self._c1)

    def gusts_at(self, t: float) -> float:
        """Steady wind plus the sum of the gusts at time t [s] (the same for every vehicle) [m/s]."""
        w = self.config.steady_mps
        for t0, d, half in self._gusts:
            phase = (t - t0) / d
            if 0.0 <= phase <= 1.0:
                w += half * (1.0 - math.cos(2.0 * math.pi * phase))
        return w

    def step(self, t: float) -> np.ndarray:
        """Wind (n,) [m/s] for the tick starting at t [s]; advances the turbulence state by dt."""
        w = self.gusts_at(float(t))
        if not self._turbulent:
            return np.full(self.n, w)
        if self._k == len(self._noise):
            chunk = self.rng.standard_normal((NOISE_CHUNK, 2, self.n))
            # one vehicle: Python floats (a few microseconds a tick for the simulator node)
            self._noise = chunk[:, :, 0].tolist() if self.n == 1 else chunk
            self._k = 0
        e0, e1 = self._noise[self._k]
        self._k += 1
        x0, x1 = self._x0, self._x1
        out = w + x0 * self._c0 + x1 * self._c1
        self._x0 = self._a00 * x0 + self._a01 * x1 + self._l00 * e0
        self._x1 = self._a10 * x0 + self._a11 * x1 + self._l10 * e0 + self._l11 * e1
        return np.array([out]) if self.n == 1 else out
