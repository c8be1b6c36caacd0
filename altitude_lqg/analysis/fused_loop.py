"""The loop flown with the fused estimator, linearised at hover: margins on the Table 1 corners, command noise.

What the linear loop covers, and what it does not. The controller of one tick in its linear range, with
the reference at rest (r = v_r = a_r = 0), the hover reached (d converged: the trim's gain scheduling c
at its steady value, :func:`gain_ratio`) and every source reading the same altitude y:

    e      = y(t - a) - H Phi^-a x_prior + W f(t - 1 .. t - a)   a sample a ticks old, fused at its stamp
    x_post = x_prior + K e
    u      = u_h + c (-kz z - kv v - kt (t + d) - ki x_I)       (from x_post; through the command roll-off)
    x_I'   = x_I - dt z_post
    x_prior' = Phi x_post + Gamma f,   f = (u_h - u_trim) + (u - u_h) / c

so u = -K(z) y in the convention of :mod:`altitude_lqg.analysis.robustness` (L = K G_d at the plant input).

* Included: each source's latency a = ``SensorSpec.latency_s`` / dt (SLAM 30 ms, GPS 100 ms), fused as
  :class:`~altitude_lqg.estimation.fusion_filter.FusedFilter` does at the sample's stamp (the row extrapolated back over
  the
  age, the commands since subtracted: ``row_back``, ``w_back``), the delay lines as states
  (:func:`fused_controller_matrices`) or as z^-a (:func:`flown_margins`, the margins as flown); the
  roll-off, the gain scheduling, the schedule class and adaptation level of the filter's force model;
  with ``command_rate_hz`` the PX4 bridge's hold (:func:`corner_margins`).
* Not included: the sampling. The filter is time varying (each source corrects at its own rate); here its
  steady-state gain with every source's information spread over every tick
  (:func:`~altitude_lqg.estimation.fusion_filter.continuous_equivalent_gain`): an impulse correction every N ticks has
  the
  spread one's response well below the source's Nyquist frequency (no hold: a sample is fused once, not
  held), its aliasing is not modelled. Nor the nonlinear parts: saturation and the in-flight limits, the
  leash (it moves only a moving reference, and the hover one only beyond 5 cm), the conditional
  integration (the reference is at rest here, so x_I integrates), the gating, the adaptation's switching
  (each level is a fixed loop), the landed phases, the learning of d (the loop is at its converged trim).
* The command noise (:func:`command_noise_std`) and the slowest mode (:func:`slowest_decay_rate`) are
  those of the loop without the latency (the noise estimate is checked against the simulated hover).

Bias states that the source set does not estimate are left out (they are neither observable nor used).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg
import scipy.signal

from altitude_lqg.analysis.robustness import (
    held_loop_monodromy,
    loop_closed_matrix,
    margins_from_closed_loop,
    sample_schedule,
    zoh_plant_ss,
)
from altitude_lqg.estimation.fusion_filter import (
    BIAS,
    DEFAULT_POSITION_WEIGHT,
    N_STATES,
    D,
    FusionModel,
    T,
    V,
    Z,
    continuous_equivalent_gain,
    schedule_class,
    velocity_sources,
)
from altitude_lqg.flight.controller import FlightLimits, rolloff_alpha
from altitude_lqg.flight.controller import gain_ratio as flight_gain_ratio
from altitude_lqg.plant.model import PlantParams
from altitude_lqg.plant.sensors import DEFAULT_SENSORS, SensorSpec
from altitude_lqg.synthesis.design import DigitalGains, with_position_weight

# the filter's force model analysed: (schedule class, None for the sources' own; adaptation level, 0 calm .. 1 fastest)
Setting = tuple[str | None, float]
CALM: Setting = (None, 0.0)
FASTEST: Setting = (None, 1.0)


def flown_gains(
    gains: DigitalGains,
    sources: Sequence[str],
    setting: Setting = CALM,
    position_weight: Mapping[str, float] | None = None,
) -> DigitalGains:
    """The gains the flight controller flies with ``sources`` healthy: the LQR of their schedule class
    (``setting``'s, else :func:`~altitude_lqg.estimation.fusion_filter.schedule_class`'s) at its position weight."""
    cls = setting[0] or schedule_class(tuple(sources))
    return with_position_weight(gains, (position_weight or DEFAULT_POSITION_WEIGHT)[cls])


def _kept(sources: Sequence[str], reference: str) -> list[int]:
    estimated = {BIAS[s] for s in sources if s != reference}
    return [i for i in range(N_STATES) if i < 4 or i in estimated]


def gain_ratio(gains: DigitalGains, plant: PlantParams) -> float:
    """The flight controller's steady input-gain scale c on ``plant``: its hover command over the design's
    (:mod:`altitude_lqg.flight.controller`, the learnt trim's gain scheduling), within the controller's limits."""
    return float(flight_gain_ratio(plant.m * plant.g / plant.tmax, gains.u_trim))


def sample_ages(
    model: FusionModel, sources: Sequence[str], sensors: Mapping[str, SensorSpec] | None = None
) -> dict[str, int]:
    """Ticks from each source's stamp to its fusion: its latency (``SensorSpec.latency_s``, the default
    sensors' unless ``sensors`` names it), as the simulator releases and the filter fuses its samples."""
    specs = {**DEFAULT_SENSORS, **(sensors or {})}
    return {s: round(specs[s].latency_s / model.dt) for s in sources}


@dataclass(frozen=True)
class _Parts:
    """One tick of the fused controller in pieces (see :func:`fused_controller_matrices`)."""

    n: int  # filter states kept
    z: int  # the altitude's index among them
    gain: np.ndarray  # (n, channels) steady-state gain
    hk: np.ndarray  # (channels, n) each channel's row, extrapolated back over its age
    ages: tuple[int, ...]  # per channel
    w: np.ndarray  # (channels, max age) the command history's weight, w[c, j - 1] on f(t - j)
    trim: np.ndarray  # (n,) the trim's row on x_post
    law: np.ndarray  # (n,) the law's row on x_post (without the integrator)
    ki: float
    alpha: float
    scale: float
    phi: np.ndarray
    gam: np.ndarray
    dt: float


def _parts(
    gains: DigitalGains,
    model: FusionModel,
    sources: Sequence[str],
    reference: str,
    scale: float,
    rolloff_hz: float,
    setting: Setting,
    ages: Mapping[str, int] | None,
) -> _Parts:
    keep = _kept(sources, reference)
    age = {s: int((ages or {}).get(s, 0)) for s in sources}
    gain = continuous_equivalent_gain(model, tuple(sources), reference, *setting, ages=age)[keep]
    with_v = velocity_sources(model, sources)
    channels = [(s, 0) for s in sources] + [(s, 1) for s in with_v]  # (source, row: 0 altitude, 1 speed)
    h = np.zeros((len(channels), N_STATES))
    ch_ages = tuple(age[s] for s, _ in channels)
    w = np.zeros((len(channels), max((0, *ch_ages))))
    for i, (s, row) in enumerate(channels):
        a = ch_ages[i]
        h[i] = model.row_back[a, row]
        if row == 0 and s != reference:
            h[i, BIAS[s]] += 1.0
        # FusedFilter._z_then: the estimate a ticks ago is Phi^-a x_now less the commands since,
        # f(t - j) weighted by [Phi^-(a + 1 - j) Gamma]_row
        w[i, :a] = model.w_back[a : 0 : -1, row]
    kz, kv, kt, ki = (float(k) for k in flown_gains(gains, sources, setting).kd)
    law = np.zeros(N_STATES)
    law[Z], law[V], law[T], law[D] = -kz, -kv, -kt, -kt
    trim = np.zeros(N_STATES)
    trim[D] = -1.0 / gains.thrust_max_n
    return _Parts(
        n=len(keep), z=keep.index(Z), gain=gain, hk=h[:, keep], ages=ch_ages, w=w, trim=trim[keep],
        law=law[keep], ki=ki, alpha=rolloff_alpha(rolloff_hz, gains.dt), scale=float(scale),
        phi=model.phi[np.ix_(keep, keep)], gam=model.gamma[keep], dt=gains.dt,
    )


def fused_controller_matrices(
    gains: DigitalGains,
    model: FusionModel,
    sources: Sequence[str],
    reference: str,
    scale: float = 1.0,
    rolloff_hz: float = FlightLimits.rolloff_hz,
    setting: Setting = CALM,
    ages: Mapping[str, int] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(Ak, Bk (n, channels), Ck, Dk) of the fused controller from the sources' altitudes (then the vertical
    velocity of those that report one, :func:`~altitude_lqg.estimation.fusion_filter.velocity_sources`) to -u.

    As :class:`~altitude_lqg.flight.controller.FlightController` flies it: the law u_h + c (deviation) with ``scale``
    = c (:func:`gain_ratio`), through the first-order command roll-off at ``rolloff_hz``, the filter given
    (u_h - u_trim) + (u - u_h) / c. ``ages``: each source's samples reach the filter this many ticks after
    they were taken (:func:`sample_ages`) and are fused at their stamp as
    :class:`~altitude_lqg.estimation.fusion_filter.FusedFilter`
    does (the row extrapolated back, the commands since subtracted), so the controller also holds the
    measurements in flight and the filter's last commands. States: the filter's prior, x_I, the roll-off's
    last command, the filter's inputs f(t - 1) .. f(t - max age), then per delayed channel y(t - 1) ..
    y(t - age). ``setting``: the filter's schedule class (None: the sources') and adaptation level (0 calm,
    1 the fastest)."""
    p = _parts(gains, model, sources, reference, scale, rolloff_hz, setting, ages)
    n, n_ch, n_f = p.n, len(p.ages), p.w.shape[1]
    i_f = n + 2  # first of the command history
    i_q = [i_f + n_f + sum(p.ages[:c]) for c in range(n_ch)]  # first of each channel's line
    nx = i_f + n_f + sum(p.ages)
    # the delayed measurement of each channel over the controller state and the input
    yd_x = np.zeros((n_ch, nx))
    yd_y = np.zeros((n_ch, n_ch))
    for c, a in enumerate(p.ages):
        if a:
            yd_x[c, i_q[c] + a - 1] = 1.0
        else:
            yd_y[c, c] = 1.0
    hist = np.zeros((n_ch, nx))
    hist[:, i_f : i_f + n_f] = p.w
    x_prior = np.zeros((n, nx))
    x_prior[:, :n] = np.eye(n)
    # x_post = x_prior + K (y_d - H_k x_prior + W f_hist)
    post_x = x_prior + p.gain @ (yd_x - p.hk @ x_prior + hist)
    post_y = p.gain @ yd_y
    trim_x, trim_y = p.trim @ post_x, p.trim @ post_y
    dev_x, dev_y = p.law @ post_x, p.law @ post_y
    dev_x[n] = -p.ki
    u_x = p.alpha * (trim_x + p.scale * dev_x)
    u_x[n + 1] += 1.0 - p.alpha
    u_y = p.alpha * (trim_y + p.scale * dev_y)
    f_x = (1.0 - 1.0 / p.scale) * trim_x + u_x / p.scale  # the filter's input
    f_y = (1.0 - 1.0 / p.scale) * trim_y + u_y / p.scale
    a = np.zeros((nx, nx))
    b = np.zeros((nx, n_ch))
    a[:n] = p.phi @ post_x + np.outer(p.gam, f_x)
    b[:n] = p.phi @ post_y + np.outer(p.gam, f_y)
    a[n] = -p.dt * post_x[p.z]
    a[n, n] += 1.0
    b[n] = -p.dt * post_y[p.z]
    a[n + 1], b[n + 1] = u_x, u_y
    if n_f:
        a[i_f], b[i_f] = f_x, f_y
        a[i_f + 1 : i_f + n_f, i_f : i_f + n_f - 1] = np.eye(n_f - 1)
    for c, k in enumerate(p.ages):
        if k:
            b[i_q[c], c] = 1.0
            a[i_q[c] + 1 : i_q[c] + k, i_q[c] : i_q[c] + k - 1] = np.eye(k - 1)
    return a, b, -u_x[None, :], -u_y[None, :]


def controller_response(
    gains: DigitalGains,
    model: FusionModel,
    sources: Sequence[str],
    reference: str,
    w_rad_s: np.ndarray,
    scale: float = 1.0,
    rolloff_hz: float = FlightLimits.rolloff_hz,
    setting: Setting = CALM,
    ages: Mapping[str, int] | None = None,
) -> np.ndarray:
    """K(e^jwT) (len(w), channels) of :func:`fused_controller_matrices`, from y to -u, with the delays as
    z^-a factors: an (n + 3)-square solve per frequency instead of one over the delay lines' states."""
    return _controller_response(_parts(gains, model, sources, reference, scale, rolloff_hz, setting, ages), w_rad_s)[0]


def _controller_response(p: _Parts, w_rad_s: np.ndarray, pieces: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(K(e^jwT) (nw, channels), det M(e^jwT) (nw,)): the response and the determinant of the per-frequency
    system, det(zI - Ak) = z^(delays) det M (the closed loop's characteristic function, :func:`_stable`)."""
    zz = np.exp(1j * np.asarray(w_rad_s, dtype=float) * p.dt)
    nw, n_f = zz.size, p.w.shape[1]
    powers = np.cumprod(np.broadcast_to((1.0 / zz)[:, None], (nw, n_f)), axis=1)  # z^-j, j = 1 .. max age
    omega = powers @ p.w.T  # (nw, channels): the history's weight on f
    delay = zz[:, None] ** -np.asarray(p.ages, dtype=float)[None, :]  # (nw, channels)
    m0, mz, m_omega, r_delay, u0, u_omega, uy_delay = pieces or _affine_pieces(p)
    m = m0 + zz[:, None, None] * mz + np.einsum("wc,cij->wij", omega, m_omega)
    r = np.einsum("wc,cij->wij", delay, r_delay)
    u_s = u0 + omega @ u_omega
    u_y = delay * uy_delay
    sol = np.linalg.solve(m, r)  # (nw, ns, channels)
    u = np.einsum("ws,wsc->wc", u_s, sol) + u_y
    return -u, np.linalg.det(m)


def _affine_pieces(p: _Parts):
    """M(z) = m0 + z mz + sum_c omega_c(z) m_omega[c], R(z) = sum_c z^-a_c r_delay[c], and u's rows alike:
    the system of :func:`_system` is affine in z, the history weights omega_c and the delays z^-a_c."""
    n_ch = len(p.ages)
    zero, unit = np.zeros(n_ch), np.eye(n_ch)
    m0, _, u0, _ = _system(p, 0.0, zero, zero)
    mz = _system(p, 1.0, zero, zero)[0] - m0
    m_omega = np.array([_system(p, 0.0, unit[c], zero)[0] - m0 for c in range(n_ch)])
    u_omega = np.array([_system(p, 0.0, unit[c], zero)[2] - u0 for c in range(n_ch)])
    r_delay = np.array([_system(p, 0.0, zero, unit[c])[1] for c in range(n_ch)])
    uy_delay = np.array([_system(p, 0.0, zero, unit[c])[3][c] for c in range(n_ch)])
    return m0, mz, m_omega, r_delay, u0, u_omega, uy_delay


def _system(p: _Parts, z: float, omega: np.ndarray, delay: np.ndarray):
    """(M, R, u_s, u_y) of one frequency's system M s = R y in the unknowns s = [x_prior (n), x_I, u_prev, f],
    u = u_s s + u_y y, for z, the history's weight omega_c(z) on f and the delays z^-a_c (per channel)."""
    n = p.n
    ns = n + 3
    p_s = np.zeros((n, ns))
    p_s[:, :n] = np.eye(n) - p.gain @ p.hk  # x_post = P_s s + P_y y
    p_s[:, n + 2] = p.gain @ omega
    p_y = p.gain * delay[None, :]
    trim_s, trim_y = p.trim @ p_s, p.trim @ p_y
    dev_s, dev_y = p.law @ p_s, p.law @ p_y
    dev_s[n] -= p.ki
    u_s = p.alpha * (trim_s + p.scale * dev_s)
    u_s[n + 1] += 1.0 - p.alpha
    u_y = p.alpha * (trim_y + p.scale * dev_y)
    m = np.zeros((ns, ns))
    r = np.zeros((ns, len(delay)))
    m[:n, :n] = z * np.eye(n)
    m[:n] -= p.phi @ p_s
    m[:n, n + 2] -= p.gam
    r[:n] = p.phi @ p_y
    m[n, n] = z - 1.0
    m[n] += p.dt * p_s[p.z]
    r[n] = -p.dt * p_y[p.z]
    m[n + 1, n + 1] = z
    m[n + 1] -= u_s
    r[n + 1] = u_y
    m[n + 2] = -(1.0 - 1.0 / p.scale) * trim_s - u_s / p.scale
    m[n + 2, n + 2] += 1.0
    r[n + 2] = (1.0 - 1.0 / p.scale) * trim_y + u_y / p.scale
    return m, r, u_s, u_y


def measured_plant(plant: PlantParams, dt: float, model: FusionModel, sources: Sequence[str]) -> control.StateSpace:
    """G_d(z) with one output per measurement channel of the fused controller: each source reads the plant's
    altitude, each velocity channel its vertical speed."""
    g = zoh_plant_ss(plant, dt)
    rows = [[1.0, 0.0, 0.0]] * len(sources) + [[0.0, 1.0, 0.0]] * len(velocity_sources(model, sources))
    c = np.array(rows)
    return control.ss(g.A, g.B, c, np.zeros((c.shape[0], 1)), dt)


def fused_loop(
    gains: DigitalGains,
    model: FusionModel,
    sources: Sequence[str],
    reference: str,
    plant: PlantParams,
    setting: Setting = CALM,
    ages: Mapping[str, int] | None = None,
) -> control.StateSpace:
    """L(z) at the plant input: every source reads the plant's altitude (and speed), ``ages`` ticks late
    (:func:`sample_ages`; none by default); the law scaled for ``plant``."""
    a, b, c, d = fused_controller_matrices(
        gains, model, sources, reference, gain_ratio(gains, plant), setting=setting, ages=ages
    )
    k = control.ss(a, b, c, d, gains.dt)
    return k * measured_plant(plant, gains.dt, model, sources)


def loop_response(
    gains: DigitalGains,
    model: FusionModel,
    sources: Sequence[str],
    reference: str,
    plant: PlantParams,
    w_rad_s: np.ndarray,
    setting: Setting = CALM,
    ages: Mapping[str, int] | None = None,
) -> np.ndarray:
    """L(e^jwT) of :func:`fused_loop` at the frequencies ``w_rad_s``, the delays as z^-a factors."""
    return _loop_function(gains, model, sources, reference, plant, setting, ages)(np.asarray(w_rad_s, dtype=float))


def _loop_function(
    gains: DigitalGains,
    model: FusionModel,
    sources: Sequence[str],
    reference: str,
    plant: PlantParams,
    setting: Setting,
    ages: Mapping[str, int] | None,
):
    """w -> L(e^jwT), the controller's pieces and the plant built once."""
    p = _parts(gains, model, sources, reference, gain_ratio(gains, plant), FlightLimits.rolloff_hz, setting, ages)
    g = measured_plant(plant, gains.dt, model, sources)
    a, b, c = np.asarray(g.A), np.asarray(g.B), np.asarray(g.C)
    pieces = _affine_pieces(p)

    def loop(w: np.ndarray, characteristic: bool = False) -> np.ndarray:
        """L(e^jwT); ``characteristic``: also det(zI - A_plant) det M (see :func:`_stable`)."""
        zz = np.exp(1j * w * gains.dt)
        pole = zz[:, None, None] * np.eye(a.shape[0]) - a
        x = np.linalg.solve(pole, np.broadcast_to(b, (w.size, *b.shape)))
        k, det_m = _controller_response(p, w, pieces)
        out = np.einsum("wc,cs,ws->w", k, c, x[:, :, 0])
        return (out, np.linalg.det(pole) * det_m) if characteristic else out

    loop.n_finite = a.shape[0] + p.n + 2  # phi's zeros: the degree of its polynomial part (see _stable)
    return loop


def frequency_grid_rad_s(dt: float, max_delay_s: float = 0.0) -> np.ndarray:
    """The grid of :func:`flown_margins` [rad/s]: logarithmic from 1e-4 rad/s (closed-loop roots within
    1e-7 of z = 1: decay rates down to 1e-4 / s) to 10 rad/s, then linear to the Nyquist frequency in steps
    that turn the longest delay's phase by at most 0.5 rad (at most 5 rad/s)."""
    top = math.pi / dt
    step = min(5.0, 0.5 / max(max_delay_s, 1e-9))
    low = np.geomspace(1e-4, 10.0, 600, endpoint=False)
    return np.concatenate([low, np.linspace(10.0, top, math.ceil((top - 10.0) / step) + 1)])


def _stable(loop, w: np.ndarray, gain: float = 1.0, response: tuple[np.ndarray, np.ndarray] | None = None) -> bool:
    """Whether the loop closed with ``gain`` at the plant input is stable, by the argument principle.

    phi(z) = det(zI - A_plant) det M(z) (1 + gain L(z)) is det(zI - A_cl) / z^m with m the delay lines' states
    (their shift blocks contribute z^m to det(zI - A_controller); phi -> z^(n_finite) for large z): all the
    closed loop's roots lie inside the unit circle iff phi winds n_finite times round 0 along it, that is
    (real coefficients) its phase grows by n_finite pi from z = 1 to z = -1. ``w`` must start close to 0
    (a closed-loop root near z = 1 turns the phase within its distance from 1) and end at pi / dt;
    ``response``: ``loop(w, characteristic=True)`` when already computed."""
    h, base = loop(w, characteristic=True) if response is None else response
    chi = base * (1.0 + gain * h)
    for _ in range(20):  # halve the grid's steps where phi's phase turns by more than 0.5 rad per step
        big = np.flatnonzero(np.abs(np.angle(chi[1:] / chi[:-1])) > 0.5)
        if not big.size:
            break
        mid = np.sqrt(w[big] * w[big + 1])
        hm, bm = loop(mid, characteristic=True)
        order = np.argsort(np.concatenate([w, mid]), kind="stable")
        w = np.concatenate([w, mid])[order]
        chi = np.concatenate([chi, bm * (1.0 + gain * hm)])[order]
    phase = np.unwrap(np.angle(chi))
    turns = (phase[-1] - phase[0]) / math.pi
    return bool(abs(turns - loop.n_finite) < 0.5)


MAX_GAIN_DB = 60.0  # a gain margin beyond this is reported as infinite (as margins_from_closed_loop)


def _margins_from_response(
    loop, w: np.ndarray, max_gain_db: float = MAX_GAIN_DB, h: np.ndarray | None = None
) -> tuple[float, float, float]:
    """(upper, lower gain margin dB, phase margin deg) of a loop that is stable as closed (Nyquist: a real
    gain k destabilises it first where L = -1/k, a lag exp(-j phi) where |L| = 1 and phi = 180 - |angle L|),
    from ``loop(w)`` on the grid ``w``, each crossing bisected on the exact response."""

    def refine(f, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:  # f changes sign between lo and hi
        f_lo = np.sign(f(loop(lo)))
        for _ in range(30):
            mid = np.sqrt(lo * hi)
            same = np.sign(f(loop(mid))) == f_lo
            lo, hi = np.where(same, mid, lo), np.where(same, hi, mid)
        return loop(np.sqrt(lo * hi))

    h = loop(w) if h is None else h
    real_axis = np.flatnonzero((np.sign(h.imag[:-1]) != np.sign(h.imag[1:])) & (h.real[:-1] + h.real[1:] < 0))
    up, low = math.inf, -math.inf
    if real_axis.size:
        at = refine(np.imag, w[real_axis], w[real_axis + 1])
        g = -20.0 * np.log10(np.abs(at[at.real < 0]))
        if np.any(g > 0):
            up = float(g[g > 0].min())
        if np.any(g < 0):
            low = float(g[g < 0].max())
    up = math.inf if up > max_gain_db else up
    low = -math.inf if low < -max_gain_db else low
    mag = np.log(np.abs(h))
    cross = np.flatnonzero(np.sign(mag[:-1]) != np.sign(mag[1:]))
    pm = math.inf
    if cross.size:
        at = refine(lambda v: np.log(np.abs(v)), w[cross], w[cross + 1])
        pm = float((180.0 - np.degrees(np.abs(np.angle(at)))).min())
    return up, low, pm


def flown_margins(
    gains: DigitalGains,
    model: FusionModel,
    sources: Sequence[str],
    reference: str,
    plant: PlantParams,
    setting: Setting = CALM,
    ages: Mapping[str, int] | None = None,
) -> tuple[float, float, float]:
    """(upper GM dB, lower GM dB, PM deg) of the loop with ``ages`` (:func:`sample_ages`), from its frequency
    response with the delays as z^-a: stability by the argument principle (:func:`_stable`), the margins
    where the Nyquist curve crosses the negative real axis and the unit circle. The delay lines would add
    hundreds of states (GPS: 100 ms at 1 kHz) to the eigenvalue search of ``margins_from_closed_loop``;
    (-inf, inf, -inf) when unstable."""
    loop = _loop_function(gains, model, sources, reference, plant, setting, ages)
    w = frequency_grid_rad_s(gains.dt, max((0, *(ages or {}).values())) * gains.dt)
    w[-1] *= 1.0 - 1e-9  # z = -1 itself: L is real there, no sign change to bracket
    response = loop(w, characteristic=True)
    if not _stable(loop, w, response=response):
        return -math.inf, math.inf, -math.inf
    return _margins_from_response(loop, w, h=response[0])


def corner_margins(
    gains: DigitalGains,
    model: FusionModel,
    sources: Sequence[str],
    reference: str,
    plants: Sequence[PlantParams],
    command_rate_hz: float | None = None,
    setting: Setting = CALM,
    sensors: Mapping[str, SensorSpec] | None = None,
    latency: bool = True,
) -> list[tuple[float, float, float]]:
    """(upper gain margin dB, lower gain margin dB, phase margin deg) of the fused loop on each plant.

    ``latency``: each source's samples fused at their stamp ``latency_s`` late (:func:`sample_ages`, the
    sensors' specs), as flown; else the loop without delays. Both by :func:`flown_margins`.
    ``command_rate_hz``: the plant input held by a bridge at this rate (the PX4 bridge's ``rate_hz``),
    the loop lifted over the bridge's period (:func:`~altitude_lqg.analysis.robustness.held_loop_monodromy`), margins
    by eigenvalues; that lifted loop is the one *without* the sources' latency whatever ``latency`` says
    (the lifting repeats an eigen-solve over every delay state: GPS's 100 ms are 100 of them per channel),
    so compare it with ``latency=False``. The steady-state filter spreads every source over every tick,
    so the bridge's phase plays no part here.
    """
    if command_rate_hz is None or sample_schedule(gains.rate_hz, command_rate_hz)[0] == 1:
        ages = sample_ages(model, sources, sensors) if latency else None
        return [flown_margins(gains, model, sources, reference, p, setting, ages) for p in plants]
    out = []
    for p in plants:
        ctl = fused_controller_matrices(gains, model, sources, reference, gain_ratio(gains, p), setting=setting)
        g = measured_plant(p, gains.dt, model, sources)  # the lifting takes one input, any number of outputs
        out.append(margins_from_closed_loop(held_loop_monodromy(ctl, g, gains.rate_hz, command_rate_hz), True))
    return out


def slowest_decay_rate(
    gains: DigitalGains,
    model: FusionModel,
    sources: Sequence[str],
    reference: str,
    plants: Sequence[PlantParams],
    setting: Setting = CALM,
) -> float:
    """Decay rate [1/s] of the slowest closed-loop mode over ``plants`` (negative: unstable): how fast the
    loop settles a position error or learns a trim, the tracking side of the design trade-off."""
    worst = np.inf
    for p in plants:
        a_cl = loop_closed_matrix(fused_loop(gains, model, sources, reference, p, setting))(1.0)
        radius = float(np.max(np.abs(np.linalg.eigvals(a_cl))))
        worst = min(worst, -np.log(max(radius, 1e-300)) / gains.dt)
    return float(worst)


def command_noise_std(
    gains: DigitalGains,
    model: FusionModel,
    sources: Sequence[str],
    reference: str,
    plant: PlantParams,
    sensors: Mapping[str, SensorSpec],
    setting: Setting = CALM,
    ages: Mapping[str, int] | None = None,
) -> float:
    """Std of the thrust command from the sources' measurement noise in hover (closed loop, linear).

    Each source's noise is white at the control rate with the variance that carries its information
    (sigma^2 rate_ctrl / rate_s), the same equivalence the analysed filter uses; the law scaled for
    ``plant`` as flown (:func:`gain_ratio`).
    """
    acl, bn, ccl, dcl = _closed_loop(gains, model, sources, reference, plant, setting, ages)
    if np.max(np.abs(np.linalg.eigvals(acl))) >= 1.0:
        return float("inf")
    rate = 1.0 / gains.dt
    var = [sensors[s].noise_std_m ** 2 * rate / sensors[s].rate_hz for s in sources]
    var += [
        sensors[s].velocity_noise_std_mps ** 2 * rate / sensors[s].rate_hz for s in velocity_sources(model, sources)
    ]
    w = np.diag(var)
    x = scipy.linalg.solve_discrete_lyapunov(acl, bn @ w @ bn.T)
    return float(np.sqrt(ccl @ x @ ccl + dcl @ w @ dcl))


def _closed_loop(
    gains: DigitalGains,
    model: FusionModel,
    sources: Sequence[str],
    reference: str,
    plant: PlantParams,
    setting: Setting = CALM,
    ages: Mapping[str, int] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, B_noise, c_u, d_u) of the linear closed loop, states [plant, controller]: the measurement noise
    channels in, the command out (u = c_u x + d_u noise)."""
    a, b, c, d = fused_controller_matrices(
        gains, model, sources, reference, gain_ratio(gains, plant), setting=setting, ages=ages
    )
    gp = measured_plant(plant, gains.dt, model, sources)
    pa, pb, pc = np.asarray(gp.A), np.asarray(gp.B), np.asarray(gp.C)
    # u = -(c xk + d (y_true + noise)), y_true = pc xp (one row per channel)
    nk, npl, nm = a.shape[0], pa.shape[0], pc.shape[0]
    acl = np.zeros((npl + nk, npl + nk))
    bn = np.zeros((npl + nk, nm))
    acl[:npl, :npl] = pa - pb @ d @ pc
    acl[:npl, npl:] = -pb @ c
    acl[npl:, :npl] = b @ pc
    acl[npl:, npl:] = a
    bn[:npl] = -pb @ d
    bn[npl:] = b
    ccl = np.hstack([-(d @ pc)[0], -c[0]])
    dcl = -d[0]
    return acl, bn, ccl, dcl
