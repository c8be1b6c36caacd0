"""Robustness of the LQG/LTR loop (section 4.2): loop shapes, the bounds (14a), (14b), (15), (19), margins.

The loop is broken at the plant input: with the controller written as u = -K y,

    L = K G,   S = 1 / (1 + L),   T = L / (1 + L).

Two loops are analysed:

* continuous: K(s) of :meth:`ContinuousDesign.controller_ss` and the linear plant G(s), on s = j w;
* sampled: the zero-order-hold plant G_d(z) at the controller rate and the digital controller that
  flies (:class:`~altitude_lqg.estimation.digital_controller.DigitalController` in its linear range, observer corrected
  every tick with ``gains.observer_every_tick``), on z = exp(j w dt) up to the Nyquist frequency.

Bounds (docs/derivation.md section 4): (14a) |L| > 10/w for w <= 1 rad/s; (14b) |L| < 20/w for w >= 200 rad/s;
(15) |1 + L| > -3 dB; (19) |T| < 1/m(w), m(w) = |dG/G| with the minimum of 1/m over the 16 Table 1
corners (their ZOH plants for the sampled loop). ``margin_db`` is the worst-case distance to a bound
over the frequency grid, positive when the bound is met.

:func:`analyse_multirate` evaluates the loop actually flown with one altitude source (observer
corrected only at the sensor's sample ticks, optionally with its latency): a periodic system, so it is
lifted over one period of the sensor schedule and judged by the eigenvalues of the lifted closed loop.
:func:`analyse_command_rate` adds a bridge that passes the command on at its own rate and holds it in
between (the PX4 bridge's setpoint rate), at every phase against the sensor; :func:`held_loop_monodromy`
does the same for an LTI controller (the fused estimator's steady-state loop).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import control
import numpy as np
import scipy.signal

from altitude_lqg.plant.model import PlantBox, PlantParams, linear_plant
from altitude_lqg.synthesis.design import ContinuousDesign, DigitalGains, ObserverGain, design_continuous

BOUND_NAMES = ("14a", "14b", "15", "19")
LOW_BAND_RAD_S = 1.0  # (14a) applies at and below this frequency
HIGH_BAND_RAD_S = 200.0  # (14b) applies at and above this frequency
W_MIN_RAD_S = 1e-3
W_MAX_CONTINUOUS_RAD_S = 1e4


# ---------------------------------------------------------------------------------------------------
# Loops
# ---------------------------------------------------------------------------------------------------


def zoh_plant_ss(plant: PlantParams, dt: float) -> control.StateSpace:
    """G_d(z): zero-order-hold discretisation of the linear plant (deviation coordinates), period dt [s]."""
    a, b, c = linear_plant(plant)
    phi, gam, cd, dd, _ = scipy.signal.cont2discrete((a, b, c, np.zeros((1, 1))), dt, method="zoh")
    return control.ss(phi, gam, cd, dd, dt)


def digital_controller_matrices(
    gains: DigitalGains, observer: ObserverGain | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(Ak (4,4), Bk (4,1), Ck (1,4), Dk (1,1)) of the digital controller from y to -u (r = 0).

    State [x_prior (3), x_I] at the start of a tick; one tick of :class:`DigitalController` in its
    linear range (no saturation, so no anti-windup action), with a correction every tick:

        x = x_prior + l (y - z_prior)          correct()
        u = -kx x - ki x_I                       update(): control from the corrected estimate
        x_I' = x_I - dt y                        integrator of r - y (r = 0), eq. (9)
        x_prior' = phi x + gamma u               prediction with the applied command

    so that u = -(Ck state + Dk y): the convention of :meth:`ContinuousDesign.controller_ss`.
    """
    obs = observer or gains.observer_every_tick
    l = np.asarray(obs.l, dtype=float).reshape(3, 1)
    c = np.array([[1.0, 0.0, 0.0]])
    kx = np.asarray(gains.kd[:3], dtype=float).reshape(1, 3)
    ki = float(gains.kd[3])
    phi = np.asarray(gains.phi, dtype=float)
    gam = np.asarray(gains.gamma, dtype=float).reshape(3, 1)
    i_lc = np.eye(3) - l @ c
    f = phi - gam @ kx
    ak = np.zeros((4, 4))
    ak[:3, :3] = f @ i_lc
    ak[:3, 3:] = -gam * ki
    ak[3, 3] = 1.0
    bk = np.vstack([f @ l, [[-gains.dt]]])
    ck = np.hstack([kx @ i_lc, [[ki]]])
    dk = kx @ l
    return ak, bk, ck, dk


def digital_controller_ss(gains: DigitalGains, observer: ObserverGain | None = None) -> control.StateSpace:
    """K(z) of the flown controller (every-tick correction by default), u = -K(z) y; see above."""
    return control.ss(*digital_controller_matrices(gains, observer), gains.dt)


def sampled_closed_loop_decay_rate(gains: DigitalGains, plants: list[tuple[np.ndarray, np.ndarray]]) -> float:
    """Slowest decay rate [1/s] of the sampled closed loop over ``plants`` (ZOH (phi, gamma) pairs).

    -ln(max |eig|) / dt of [[phi - gamma Dk c, -gamma Ck], [Bk c, Ak]] for each plant: the rate of the
    slowest closed-loop mode (negative when unstable). Plain numpy, for the design search.
    """
    ak, bk, ck, dk = digital_controller_matrices(gains)
    c = np.array([[1.0, 0.0, 0.0]])
    worst = math.inf
    for phi_p, gam_p in plants:
        gam_p = gam_p.reshape(3, 1)
        a = np.block([[phi_p - gam_p @ dk @ c, -gam_p @ ck], [bk @ c, ak]])
        radius = float(np.max(np.abs(np.linalg.eigvals(a))))
        worst = min(worst, -math.log(max(radius, 1e-300)) / gains.dt)
    return worst


def continuous_loop(design: ContinuousDesign, plant: PlantParams | None = None) -> control.StateSpace:
    """L(s) = K(s) G(s) with the design's controller and ``plant`` (default: the design plant)."""
    g = design.plant_ss() if plant is None else control.ss(*linear_plant(plant), np.zeros((1, 1)))
    return design.controller_ss() * g


def sampled_loop(
    gains: DigitalGains, plant: PlantParams | None = None, observer: ObserverGain | None = None
) -> control.StateSpace:
    """L(z) = K(z) G_d(z) with the flown controller and the ZOH of ``plant`` (default: the design plant)."""
    return digital_controller_ss(gains, observer) * zoh_plant_ss(plant or gains.plant, gains.dt)


def frequency_grid(kind: str, dt: float | None = None, n: int = 600) -> np.ndarray:
    """Log grid [rad/s] from 1e-3 to 1e4 (continuous) or to the Nyquist frequency pi/dt (sampled)."""
    w_max = W_MAX_CONTINUOUS_RAD_S if kind == "continuous" else math.pi / float(dt)
    w = np.minimum(np.logspace(math.log10(W_MIN_RAD_S), math.log10(w_max), n), w_max)  # no rounding past Nyquist
    # the band edges of (14a)/(14b) belong to the grid so the bounds are checked where they start
    edges = [e for e in (LOW_BAND_RAD_S, HIGH_BAND_RAD_S) if e <= w_max]
    return np.unique(np.concatenate([w, edges]))


def response(sys: control.StateSpace, w: np.ndarray) -> np.ndarray:
    """Complex SISO frequency response at w [rad/s] (s = jw, or z = exp(jw dt) for discrete systems)."""
    return np.asarray(sys.frequency_response(w).complex).reshape(-1)


def inverse_uncertainty(box: PlantBox, w: np.ndarray, dt: float | None = None) -> np.ndarray:
    """1/m(w): minimum over the 16 corners of |G / (G_corner - G)|, G the nominal plant (ZOH if dt)."""
    if dt is None:
        make = lambda p: control.ss(*linear_plant(p), np.zeros((1, 1)))  # noqa: E731
    else:
        make = lambda p: zoh_plant_ss(p, dt)  # noqa: E731
    g0 = response(make(box.nominal), w)
    inv = np.full(w.shape, np.inf)
    for p in box.corners():
        dg = response(make(p), w) - g0
        with np.errstate(divide="ignore"):
            inv = np.minimum(inv, np.abs(g0) / np.abs(dg))
    return inv


# ---------------------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BoundResult:
    """One bound on one loop: met or not, worst distance [dB] (positive = met) and where [rad/s]."""

    name: str
    passed: bool
    margin_db: float
    worst_w_rad_s: float

    def as_dict(self) -> dict:
        return {"passed": self.passed, "margin_db": self.margin_db, "worst_w_rad_s": self.worst_w_rad_s}


@dataclass(frozen=True)
class Margins:
    """Classical and disk margins of L.

    gain_margin_upper_db / gain_margin_lower_db: how far the loop gain may grow (positive dB) or
    shrink (negative dB) before the closed loop goes unstable (+-inf: not within 60 dB);
    phase_margin_deg: the phase lag that destabilises (inf: none up to 180 deg);
    gain_crossover_rad_s: where |L| last falls through 1 on the grid; stability_margin: min |1 + L|;
    disk_margin alpha with its gain [dB] and phase [deg] margins (balanced disk, python-control
    ``disk_margins``).
    """

    gain_margin_upper_db: float
    gain_margin_lower_db: float
    phase_margin_deg: float
    gain_crossover_rad_s: float
    stability_margin: float
    disk_margin: float
    disk_gain_margin_db: float
    disk_phase_margin_deg: float

    def as_dict(self) -> dict:
        return {k: float(v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class LoopReport:
    """Bounds, margins and robust stability of one loop ('continuous' or 'sampled')."""

    kind: str
    bounds: dict[str, BoundResult]
    margins: Margins
    corners_stable: bool  # closed loop with the nominal controller stable on all 16 corners
    worst_corner_pole: float  # max Re(p) (continuous) or max |p| (sampled) over the corners
    w: np.ndarray = field(repr=False)  # grid [rad/s]
    loop: np.ndarray = field(repr=False)  # L(jw), complex
    inv_m: np.ndarray = field(repr=False)  # 1/m(w)

    @property
    def worst_margin_db(self) -> float:
        return min(b.margin_db for b in self.bounds.values())

    def as_dict(self) -> dict:
        return {
            "bounds": {k: b.as_dict() for k, b in self.bounds.items()},
            "margins": self.margins.as_dict(),
            "corners_stable": self.corners_stable,
            "worst_corner_pole": self.worst_corner_pole,
        }


@dataclass(frozen=True)
class RobustnessReport:
    """Both loops of one design: the continuous LQG/LTR loop and the 1 kHz sampled-data loop flown."""

    continuous: LoopReport
    sampled: LoopReport

    def bounds_dict(self) -> dict:
        """{"14a": {"continuous": {...}, "sampled": {...}}, ...} as the design command prints it."""
        return {
            name: {"continuous": self.continuous.bounds[name].as_dict(), "sampled": self.sampled.bounds[name].as_dict()}
            for name in BOUND_NAMES
        }


def _worst(values_db: np.ndarray, w: np.ndarray, name: str) -> BoundResult:
    if values_db.size == 0:  # band outside the grid (14b at a rate with Nyquist below 200 rad/s): vacuous
        return BoundResult(name, True, math.inf, math.nan)
    i = int(np.argmin(values_db))
    m = float(values_db[i])
    return BoundResult(name, bool(m > 0), m, float(w[i]))


def evaluate_bounds(w: np.ndarray, loop: np.ndarray, inv_m: np.ndarray) -> dict[str, BoundResult]:
    """The four bounds from L(jw) on grid w and 1/m(w); margins in dB, positive when met."""
    mag = np.abs(loop)
    db = lambda x: 20.0 * np.log10(np.maximum(x, 1e-300))  # noqa: E731
    lo = w <= LOW_BAND_RAD_S
    hi = w >= HIGH_BAND_RAD_S
    t = np.abs(loop / (1.0 + loop))
    return {
        "14a": _worst(db(mag[lo]) - db(10.0 / w[lo]), w[lo], "14a"),
        "14b": _worst(db(20.0 / w[hi]) - db(mag[hi]), w[hi], "14b"),
        "15": _worst(db(np.abs(1.0 + loop)) + 3.0, w, "15"),
        "19": _worst(db(inv_m) - db(t), w, "19"),
    }


def _spectral_figure(a: np.ndarray, discrete: bool) -> float:
    """Max |eig| (discrete) or max Re(eig) (continuous): the closed loop is stable when < 1 or < 0."""
    ev = np.linalg.eigvals(a)
    return float(np.max(np.abs(ev))) if discrete else float(np.max(ev.real))


def _first_unstable(stable: Callable[[float], bool], lo: float, hi: float, n_scan: int = 60) -> float | None:
    """Smallest x in (lo, hi] (scanned on a grid from lo, then bisected) where ``stable`` fails, else None."""
    xs = np.linspace(lo, hi, n_scan + 1)
    prev = lo
    for x in xs[1:]:
        if not stable(float(x)):
            a, b = prev, float(x)
            for _ in range(30):
                mid = 0.5 * (a + b)
                a, b = (mid, b) if stable(mid) else (a, mid)
            return b
        prev = float(x)
    return None


def margins_from_closed_loop(
    a_cl: Callable[[complex], np.ndarray], discrete: bool, max_gain_db: float = 60.0
) -> tuple[float, float, float]:
    """(upper gain margin dB, lower gain margin dB, phase margin deg) from closed-loop matrices.

    ``a_cl(k)`` is the closed-loop state matrix (or, for a periodic loop, its monodromy matrix) with
    the plant input scaled by the complex gain k. The gain margins are the first real k above and
    below 1 that destabilise, the phase margin the first lag k = exp(-j phi); found by eigenvalues,
    so no frequency grid or phase unwrapping is involved. A margin not reached within
    ``max_gain_db`` (or 180 deg) is reported as +-inf.
    """
    limit = 1.0 if discrete else 0.0

    def stable_at(k: complex) -> bool:
        return _spectral_figure(a_cl(k), discrete) < limit

    if not stable_at(1.0):
        return -math.inf, math.inf, -math.inf  # nominal loop unstable: no margins
    up = _first_unstable(lambda g: stable_at(10 ** (g / 20)), 0.0, max_gain_db)
    low = _first_unstable(lambda g: stable_at(10 ** (-g / 20)), 0.0, max_gain_db)
    ph = _first_unstable(lambda d: stable_at(np.exp(-1j * math.radians(d))), 0.0, 180.0, n_scan=180)
    return (
        math.inf if up is None else up,
        -math.inf if low is None else -low,
        math.inf if ph is None else ph,
    )


def loop_closed_matrix(loop_sys: control.StateSpace) -> Callable[[complex], np.ndarray]:
    """k -> state matrix of the loop closed as u = -k L u (negative feedback, input gain k)."""
    a, b, c, d = (np.asarray(m, dtype=complex) for m in (loop_sys.A, loop_sys.B, loop_sys.C, loop_sys.D))

    def a_cl(k: complex) -> np.ndarray:
        return a - k * b @ np.linalg.solve(np.eye(d.shape[0]) + k * d, c)

    return a_cl


def margins(loop_sys: control.StateSpace, w: np.ndarray) -> Margins:
    """Gain (upper/lower), phase, stability and disk margins of the loop L.

    Gain and phase margins from closed-loop eigenvalues (:func:`margins_from_closed_loop`), which stays
    exact for the 1 kHz discrete loop where python-control's polynomial method is ill-conditioned;
    stability margin min |1 + L| on grid w; disk margins with python-control ``disk_margins``.
    """
    up, low, pm = margins_from_closed_loop(loop_closed_matrix(loop_sys), loop_sys.isdtime())
    l_w = response(loop_sys, w)
    mag = np.abs(l_w)
    cross = np.nonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))[0]
    w_gc = float(np.sqrt(w[cross[-1]] * w[cross[-1] + 1])) if cross.size else math.nan
    dm, dgm, dpm = control.disk_margins(loop_sys, w)
    return Margins(
        gain_margin_upper_db=up,
        gain_margin_lower_db=low,
        phase_margin_deg=pm,
        gain_crossover_rad_s=w_gc,
        stability_margin=float(np.min(np.abs(1.0 + l_w))),
        disk_margin=float(dm),
        disk_gain_margin_db=float(dgm),
        disk_phase_margin_deg=float(dpm),
    )


def closed_loop_poles(loop_sys: control.StateSpace) -> np.ndarray:
    """Poles of the negative-feedback closed loop L / (1 + L)."""
    return np.asarray(control.feedback(loop_sys, 1).poles())


def _stability_figure(poles: np.ndarray, discrete: bool) -> float:
    return float(np.max(np.abs(poles))) if discrete else float(np.max(poles.real))


def analyse_continuous(
    design: ContinuousDesign, box: PlantBox, n_w: int = 600, with_margins: bool = True
) -> LoopReport:
    """The continuous loop K(s) G(s): bounds, margins, stability on the 16 corners."""
    w = frequency_grid("continuous", n=n_w)
    loop_sys = continuous_loop(design)
    loop = response(loop_sys, w)
    inv_m = inverse_uncertainty(box, w)
    worst = max(_stability_figure(closed_loop_poles(continuous_loop(design, p)), False) for p in box.corners())
    return LoopReport(
        kind="continuous",
        bounds=evaluate_bounds(w, loop, inv_m),
        margins=margins(loop_sys, w) if with_margins else _no_margins(),
        corners_stable=bool(worst < 0.0),
        worst_corner_pole=worst,
        w=w,
        loop=loop,
        inv_m=inv_m,
    )


def analyse_sampled(
    gains: DigitalGains,
    box: PlantBox,
    n_w: int = 600,
    with_margins: bool = True,
    inv_m: np.ndarray | None = None,
    observer: ObserverGain | None = None,
) -> LoopReport:
    """The sampled-data loop K(z) G_d(z) at the gains' rate: bounds, margins, stability on the 16 corners.

    ``inv_m`` may be passed precomputed (it depends only on the box, the rate and n_w), as the search does.
    """
    w = frequency_grid("sampled", gains.dt, n=n_w)
    loop_sys = sampled_loop(gains, observer=observer)
    loop = response(loop_sys, w)
    if inv_m is None:
        inv_m = inverse_uncertainty(box, w, gains.dt)
    worst = max(_stability_figure(closed_loop_poles(sampled_loop(gains, p, observer)), True) for p in box.corners())
    return LoopReport(
        kind="sampled",
        bounds=evaluate_bounds(w, loop, inv_m),
        margins=margins(loop_sys, w) if with_margins else _no_margins(),
        corners_stable=bool(worst < 1.0),
        worst_corner_pole=worst,
        w=w,
        loop=loop,
        inv_m=inv_m,
    )


def _no_margins() -> Margins:
    nan = math.nan
    return Margins(nan, nan, nan, nan, nan, nan, nan, nan)


def analyse(gains: DigitalGains, box: PlantBox, n_w: int = 600) -> RobustnessReport:
    """Full report for a design: continuous loop of its continuous design, sampled loop of ``gains``."""
    cont = design_continuous(gains.plant, gains.weights)
    return RobustnessReport(continuous=analyse_continuous(cont, box, n_w), sampled=analyse_sampled(gains, box, n_w))


# ---------------------------------------------------------------------------------------------------
# Multirate loop: one altitude source, corrections only at its sample ticks
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MultirateReport:
    """The loop flown with one altitude source, as a periodic system lifted over ``period_ticks``.

    Gain margins: real gain k at the plant input (time-invariant) until the lifted closed loop has an
    eigenvalue outside the unit circle; phase margin: complex gain exp(-j phi) at the plant input
    (for an LTI loop this equals the classical phase margin). corners_stable: the nominal controller
    with this source keeps all 16 Table 1 corner plants stable; spectral radius of the monodromy
    matrix in ``worst_corner_radius`` (per period). Latency is modelled as in the simulated sensor:
    a sample of the true altitude is held and corrected with ``latency_ticks`` later.
    """

    source: str
    integrate_estimate: bool
    period_ticks: int
    samples_per_period: int
    latency_ticks: int
    observer_l: tuple[float, float, float]
    gain_margin_upper_db: float
    gain_margin_lower_db: float
    phase_margin_deg: float
    nominal_radius: float
    corners_stable: bool
    worst_corner_radius: float
    # with a command hold (:func:`analyse_multirate` ``command_rate_hz``); left out of as_dict without one
    command_rate_hz: float | None = None
    commands_per_period: int = 0  # bridge samples of the command per lifted period
    command_offset_ticks: int = 0

    def as_dict(self) -> dict:
        out = dict(self.__dict__)
        out["observer_l"] = list(self.observer_l)
        if self.command_rate_hz is None:
            for key in ("command_rate_hz", "commands_per_period", "command_offset_ticks"):
                del out[key]
        return out


def sample_schedule(rate_hz: float, sensor_rate_hz: float) -> tuple[int, list[int]]:
    """(P, ticks): the sensor schedule repeats every P controller ticks; samples at ``ticks`` within it.

    Mirrors :class:`~altitude_lqg.plant.sensors.AltitudeSensorModel`: a sample at the first tick at or after
    each multiple of the sensor period.
    """
    from fractions import Fraction

    ratio = Fraction(rate_hz / sensor_rate_hz).limit_denominator(1000)
    p, q = ratio.numerator, ratio.denominator
    ticks = sorted({math.ceil(n * p / q - 1e-9) % p for n in range(q)})
    return p, ticks


def _tick_matrices(
    gains: DigitalGains,
    plant: PlantParams,
    obs: ObserverGain,
    correct: bool,
    sample: bool,
    latency: bool,
    integrate_estimate: bool = False,
    command_hold: bool | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One controller tick of the multirate loop as X' = (A0 + k A1) X, X = [x_plant 3, x_prior 3, x_I, hold, y_last].

    k scales the command at the plant input (for margins); ``correct``: a measurement is used this tick
    (the held sample when ``latency``, else the current altitude); ``sample``: the sensor samples now.
    y_last is the measurement the integrator integrates, held between corrections (the corrected
    estimate instead with ``integrate_estimate``, as the estimator does for GPS).
    ``command_hold``: None, the plant receives every tick's command (9 states, as without a bridge);
    True / False, a bridge between controller and plant samples the command this tick / holds the last
    one (see :func:`_with_command_hold`; X gains the held command u_h).
    """
    a, b, c = linear_plant(plant)
    ag, bg, *_ = scipy.signal.cont2discrete((a, b, c, np.zeros((1, 1))), gains.dt, method="zoh")
    phi = np.asarray(gains.phi)
    gam = np.asarray(gains.gamma).reshape(3, 1)
    kx = np.asarray(gains.kd[:3]).reshape(1, 3)
    ki = float(gains.kd[3])
    l = np.asarray(obs.l).reshape(3, 1) if correct else np.zeros((3, 1))
    n = 9
    ix_g, ix_p, ix_i, ix_h, ix_y = slice(0, 3), slice(3, 6), 6, 7, 8
    # y as a row over X: the held sample, or the plant's current altitude
    y_row = np.zeros((1, n))
    if latency:
        y_row[0, ix_h] = 1.0
    else:
        y_row[0, 0] = 1.0
    # corrected estimate x = xp + l (y - c xp), as rows over X
    x_est = np.zeros((3, n))
    x_est[:, ix_p] = np.eye(3) - l @ c
    x_est += l @ y_row
    u_row = -kx @ x_est
    u_row[0, ix_i] -= ki
    a0 = np.zeros((n, n))
    a1 = np.zeros((n, n))
    a0[ix_g, ix_g] = ag
    a1[ix_g, :] = bg @ u_row  # plant sees k u
    a0[ix_p, :] = phi @ x_est + gam @ u_row  # observer predicts with the command it computed
    if not correct:
        y_int = np.eye(n)[ix_y]  # the held value
    elif integrate_estimate:
        y_int = x_est[0]  # z_hat just after the correction
    else:
        y_int = y_row[0]  # this tick's measurement
    a0[ix_i, :] = -gains.dt * y_int
    a0[ix_i, ix_i] += 1.0
    a0[ix_y, :] = y_int
    if latency:
        # hold register: the true altitude sampled now, else keep it (unused, hence 0, without latency)
        a0[ix_h, 0 if sample else ix_h] = 1.0
    if command_hold is None:
        return a0, a1
    return _with_command_hold(a0, a1, u_row, bg, command_hold)


def _with_command_hold(
    a0: np.ndarray, a1: np.ndarray, u_row: np.ndarray, bg: np.ndarray, sample_now: bool
) -> tuple[np.ndarray, np.ndarray]:
    """The tick (a0, a1) over X (9) extended by the command a bridge holds, u_h (X[9]).

    At the bridge's ticks u_h <- k u and the plant integrates k u (the tick's own command, scaled by
    the margin gain k at the plant input); between them u_h is kept and the plant integrates it. The
    observer's prediction (rows 3..5 of a0) keeps the unscaled u it computed: the controller does not
    know about the hold.
    """
    n = a0.shape[0]
    b0 = np.zeros((n + 1, n + 1))
    b1 = np.zeros((n + 1, n + 1))
    b0[:n, :n] = a0
    b1[:n, :n] = a1
    if sample_now:
        b1[n, :n] = u_row[0]
    else:
        b1[0:3, :] = 0.0
        b0[0:3, n] = bg[:, 0]
        b0[n, n] = 1.0
    return b0, b1


def _monodromy(
    gains: DigitalGains,
    plant: PlantParams,
    obs: ObserverGain,
    period: int,
    samples: list[int],
    latency_ticks: int,
    integrate_estimate: bool = False,
    command_ticks: list[int] | None = None,
) -> Callable[[complex], np.ndarray]:
    """k -> the lifted loop over ``period`` ticks; ``command_ticks``: the ticks at which a bridge samples
    the command (None: the plant receives every tick's command, no hold state)."""
    released = {(s + latency_ticks) % period for s in samples}
    sampled = set(samples)
    latency = latency_ticks > 0
    held = None if command_ticks is None else set(command_ticks)
    kinds = [(j in released, latency and j in sampled, None if held is None else j in held) for j in range(period)]
    # runs of identical ticks (most ticks only predict) are raised to a power instead of multiplied out
    runs: list[tuple[np.ndarray, np.ndarray, int]] = []
    for j, kind in enumerate(kinds):
        if j > 0 and kind == kinds[j - 1]:
            a0, a1, count = runs[-1]
            runs[-1] = (a0, a1, count + 1)
        else:
            runs.append((*_tick_matrices(gains, plant, obs, kind[0], kind[1], latency, integrate_estimate, kind[2]), 1))
    n = runs[0][0].shape[0]

    def m(k: complex) -> np.ndarray:
        out = np.eye(n)
        for a0, a1, count in runs:
            step = a0 + k * a1 if isinstance(k, complex) else a0 + float(k) * a1
            out = np.linalg.matrix_power(step, count) @ out
        return out

    return m


MAX_LIFTED_TICKS = 2000  # a longer common period of sensor and bridge schedules is refused (cost)


def lifted_schedule(
    rate_hz: float, sensor_rate_hz: float, command_rate_hz: float | None = None, command_offset_ticks: int = 0
) -> tuple[int, list[int], list[int] | None]:
    """(period, sensor sample ticks, bridge command ticks or None) over the common period of both schedules.

    The bridge samples the command at the first controller tick at or after each of its periods
    (:func:`sample_schedule`, exact for a non-integer ratio rate / command rate), shifted by
    ``command_offset_ticks`` against the sensor. None when there is no bridge or it runs at the
    controller's rate (every command reaches the plant, the loop of today's analysis).
    """
    period, samples = sample_schedule(rate_hz, sensor_rate_hz)
    if command_rate_hz is None:
        return period, samples, None
    if not (math.isfinite(command_rate_hz) and 0.0 < command_rate_hz <= rate_hz):
        raise ValueError(f"command rate must be > 0 and <= the controller rate {rate_hz:g} Hz, got {command_rate_hz:g}")
    q, holds = sample_schedule(rate_hz, command_rate_hz)
    if q == 1:
        return period, samples, None
    lifted = math.lcm(period, q)
    if lifted > MAX_LIFTED_TICKS:
        raise ValueError(
            f"command rate {command_rate_hz:g} Hz: its schedule and the sensor's repeat only every {lifted} ticks "
            f"(> {MAX_LIFTED_TICKS}); choose a rate dividing {rate_hz:g} Hz more simply"
        )
    samples = [s + i * period for i in range(lifted // period) for s in samples]
    commands = sorted((h + i * q + command_offset_ticks) % lifted for i in range(lifted // q) for h in holds)
    return lifted, samples, commands


def analyse_multirate(
    gains: DigitalGains,
    box: PlantBox,
    source: str,
    sensor_rate_hz: float,
    observer: ObserverGain,
    latency_s: float = 0.0,
    integrate_estimate: bool = False,
    command_rate_hz: float | None = None,
    command_offset_ticks: int = 0,
) -> MultirateReport:
    """Margins and corner stability of the loop corrected by one source (see :class:`MultirateReport`).

    ``integrate_estimate``: the integrator holds the corrected estimate instead of the measurement
    (the estimator's per-source option, on for GPS by default). ``command_rate_hz``: a bridge (the PX4
    bridge's ``rate_hz``) samples the command at this rate and the plant holds it in between; the
    margin gain k then scales what the bridge passes on (:func:`_with_command_hold`). None, or the
    controller's rate, analyses the loop without a hold (the same numbers as without the argument).
    """
    period, samples, commands = lifted_schedule(gains.rate_hz, sensor_rate_hz, command_rate_hz, command_offset_ticks)
    latency_ticks = round(latency_s / gains.dt)
    spacing = min(np.diff([*samples, samples[0] + period]))
    if latency_ticks >= spacing:
        raise ValueError(f"{source}: latency {latency_s} s must be shorter than the sample spacing for this analysis")

    def lifted(plant: PlantParams) -> Callable[[complex], np.ndarray]:
        return _monodromy(gains, plant, observer, period, samples, latency_ticks, integrate_estimate, commands)

    nominal = lifted(gains.plant)
    up, low, pm = margins_from_closed_loop(nominal, discrete=True)
    radii = [_spectral_figure(lifted(p)(1.0), True) for p in box.corners()]
    worst = max(radii)
    return MultirateReport(
        source=source,
        integrate_estimate=integrate_estimate,
        period_ticks=period,
        samples_per_period=len(samples),
        latency_ticks=latency_ticks,
        observer_l=tuple(float(v) for v in observer.l),
        gain_margin_upper_db=up,
        gain_margin_lower_db=low,
        phase_margin_deg=pm,
        nominal_radius=_spectral_figure(nominal(1.0), True),
        corners_stable=bool(worst < 1.0),
        worst_corner_radius=worst,
        command_rate_hz=None if command_rate_hz is None else float(command_rate_hz),
        commands_per_period=period if commands is None else len(commands),
        command_offset_ticks=command_offset_ticks,
    )


@dataclass(frozen=True)
class CommandRateReport:
    """The multirate loop of one source with the command held by a bridge at ``command_rate_hz``.

    The bridge's ticks keep a phase of their own against the sensor's samples (fixed when both run on
    one clock, drifting when not), and the margins depend strongly on it: the figures are the worst over every phase
    (``offsets`` ticks, the distinct ones: offsets differing by the gcd of both periods are the same loop),
    the best phase margin beside them, and the offset of the worst phase margin.
    """

    source: str
    command_rate_hz: float
    offsets: int
    gain_margin_upper_db: float
    gain_margin_lower_db: float
    phase_margin_deg: float
    best_phase_margin_deg: float
    worst_offset_ticks: int
    corners_stable: bool  # at every phase
    worst_corner_radius: float

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def analyse_command_rate(
    gains: DigitalGains,
    box: PlantBox,
    source: str,
    sensor_rate_hz: float,
    observer: ObserverGain,
    latency_s: float = 0.0,
    integrate_estimate: bool = False,
    command_rate_hz: float | None = None,
) -> CommandRateReport:
    """:func:`analyse_multirate` with the bridge's hold at every phase against the sensor (see
    :class:`CommandRateReport`); at the controller's rate the single loop without a hold."""
    rate = gains.rate_hz if command_rate_hz is None else command_rate_hz
    lifted_schedule(gains.rate_hz, sensor_rate_hz, rate)  # refuses a bad rate before the loop below
    q, _ = sample_schedule(gains.rate_hz, rate)
    p, _ = sample_schedule(gains.rate_hz, sensor_rate_hz)
    reports = [
        analyse_multirate(gains, box, source, sensor_rate_hz, observer, latency_s, integrate_estimate, rate, off)
        for off in range(math.gcd(p, q))
    ]
    worst = min(reports, key=lambda r: r.phase_margin_deg)
    return CommandRateReport(
        source=source,
        command_rate_hz=float(rate),
        offsets=len(reports),
        gain_margin_upper_db=min(r.gain_margin_upper_db for r in reports),
        gain_margin_lower_db=max(r.gain_margin_lower_db for r in reports),
        phase_margin_deg=worst.phase_margin_deg,
        best_phase_margin_deg=max(r.phase_margin_deg for r in reports),
        worst_offset_ticks=worst.command_offset_ticks,
        corners_stable=all(r.corners_stable for r in reports),
        worst_corner_radius=max(r.worst_corner_radius for r in reports),
    )


def held_loop_monodromy(
    controller: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    plant: control.StateSpace,
    rate_hz: float,
    command_rate_hz: float,
) -> Callable[[complex], np.ndarray]:
    """k -> the lifted closed loop of an LTI controller and plant with the command held by a bridge.

    ``controller``: (Ak, Bk, Ck, Dk) of a SISO controller from y to -u at ``rate_hz``, ``plant`` its
    discrete plant (D = 0) at the same rate. X = [x_plant, x_controller, u_h]; the bridge samples at the
    ticks of ``sample_schedule(rate_hz, command_rate_hz)``: there u_h <- k u and the plant integrates
    k u, between them the plant integrates u_h. The controller's state sees only y (its own u inside Ak).
    """
    ak, bk, ck, dk = (np.asarray(m, dtype=float) for m in controller)
    ap, bp, cp = (np.asarray(m, dtype=float) for m in (plant.A, plant.B, plant.C))
    n_p, n_k = ap.shape[0], ak.shape[0]
    n = n_p + n_k + 1
    xp, xk, ih = slice(0, n_p), slice(n_p, n_p + n_k), n_p + n_k
    u_row = np.zeros((1, n))  # u = -(Ck xk + Dk Cp xp)
    u_row[0, xp] = -(dk @ cp)[0]
    u_row[0, xk] = -ck[0]
    base = np.zeros((n, n))
    base[xp, xp] = ap
    base[xk, xp] = bk @ cp
    base[xk, xk] = ak
    hold0, hold1 = base.copy(), np.zeros((n, n))  # the bridge's tick
    hold1[xp, :] = bp @ u_row
    hold1[ih, :] = u_row[0]
    keep0 = base.copy()  # between the bridge's ticks
    keep0[xp, ih] = bp[:, 0]
    keep0[ih, ih] = 1.0
    period, ticks = sample_schedule(rate_hz, command_rate_hz)
    gaps = np.diff([*ticks, ticks[0] + period])  # the bridge's tick, then gap - 1 held ticks

    def m(k: complex) -> np.ndarray:
        sample = hold0 + k * hold1
        out = np.eye(n, dtype=complex if isinstance(k, complex) else float)
        for gap in gaps:
            out = np.linalg.matrix_power(keep0, int(gap) - 1) @ sample @ out
        return out

    return m


# ---------------------------------------------------------------------------------------------------
# Time-domain figures reported next to the bounds (the bounds do not see the command path)
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StepMetrics:
    """Worst case over the vehicles of a step of ``step_m``: overshoot [% of the step], settling time
    [s after the step] into a band of ``band`` x step (inf if it never stays inside), mean |error| over
    the last second [m], fraction of ticks with a saturated command."""

    overshoot_pct: float
    settling_s: float
    steady_error_m: float
    saturated_fraction: float

    def as_dict(self) -> dict:
        return {k: float(v) for k, v in self.__dict__.items()}


def step_metrics(
    t: np.ndarray, z: np.ndarray, u: np.ndarray, t_step: float, z_before: float, z_after: float, band: float = 0.05
) -> StepMetrics:
    """Metrics of altitude records z (n, k) [m] at times t (k,) for a step at t_step; u (n, k) the commands."""
    z = np.atleast_2d(z)
    u = np.atleast_2d(u)
    step = z_after - z_before
    after = t >= t_step
    err = (z[:, after] - z_after) * math.copysign(1.0, step)
    overshoot = float(np.max(err)) / abs(step) * 100.0
    outside = np.abs(err) > band * abs(step)
    t_after = t[after]
    settle = []
    for row in outside:
        idx = np.nonzero(row)[0]
        if idx.size == 0:
            settle.append(0.0)
        elif idx[-1] == row.size - 1:
            settle.append(math.inf)
        else:
            settle.append(float(t_after[idx[-1] + 1] - t_step))
    last = t >= t[-1] - 1.0
    sat = (u <= 0.0) | (u >= 1.0)
    return StepMetrics(
        overshoot_pct=max(overshoot, 0.0),
        settling_s=max(settle),
        steady_error_m=float(np.max(np.abs(z[:, last] - z_after).mean(axis=1))),
        saturated_fraction=float(sat[:, after].mean()),
    )


def ideal_step(
    gains: DigitalGains,
    plants: list[PlantParams],
    ref_time_constant_s: float = 0.0,
    z_before: float = 1.0,
    z_after: float = 2.0,
    t_step: float = 1.0,
    duration_s: float = 9.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Noise-free step of the design loop: nonlinear plants, exact altitude every tick, every-tick observer.

    Starts in hover at z_before (plant at its own hover thrust, controller at its trim); returns
    (t (k,), z (n, k), u (n, k)).
    """
    from altitude_lqg.estimation.digital_controller import DigitalController
    from altitude_lqg.plant.model import NonlinearPlant

    n = len(plants)
    plant = NonlinearPlant(plants, gains.dt)
    plant.reset(z=z_before, thrust_n=np.array([p.hover_thrust_n for p in plants]))
    ctl = DigitalController(gains, batch=n, ref_time_constant_s=ref_time_constant_s)
    ctl.reset(z=z_before, thrust_n=gains.hover_thrust_n)
    steps = round(duration_s / gains.dt)
    t = (np.arange(steps) + 1) * gains.dt
    zs = np.empty((n, steps))
    us = np.empty((n, steps))
    obs = gains.observer_every_tick
    for k in range(steps):
        ctl.correct(plant.state[:, 0], obs)
        u = ctl.update(z_after if k * gains.dt >= t_step else z_before)
        zs[:, k] = plant.step(u)[:, 0]
        us[:, k] = u
    return t, zs, us
