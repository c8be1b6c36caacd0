"""The loop flown with the fused estimator, linearised at hover: margins on the Table 1 corners, command noise.

The fused filter is time varying (each source corrects at its own rate); for analysis it is replaced by
its steady-state gain with every source's information spread over every tick
(:func:`~altitude_lqg.fusion.continuous_equivalent_gain`). The controller of one tick, in its linear
range (no saturation), with the reference at rest (r = v_r = a_r = 0) and every source reading the same
altitude y:

    x_post = x_prior + K (y 1 - H x_prior)
    u      = -kz z - kv v - kt (t + d) - d / Tmax - ki x_I       (from x_post; the trim feed-forward)
    x_I'   = x_I - dt z_post
    x_prior' = Phi x_post + Gamma u

so u = -K(z) y in the convention of :mod:`altitude_lqg.robustness` (L = K G_d at the plant input). Bias
states that the source set does not estimate are left out (they are neither observable nor used).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import control
import numpy as np
import scipy.linalg
import scipy.signal

from altitude_lqg.design import DigitalGains, with_position_weight
from altitude_lqg.flight import FlightLimits, rolloff_alpha
from altitude_lqg.flight import gain_ratio as flight_gain_ratio
from altitude_lqg.fusion import (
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
from altitude_lqg.model import PlantParams
from altitude_lqg.robustness import (
    held_loop_monodromy,
    loop_closed_matrix,
    margins_from_closed_loop,
    sample_schedule,
    zoh_plant_ss,
)
from altitude_lqg.sensors import SensorSpec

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
    (``setting``'s, else :func:`~altitude_lqg.fusion.schedule_class`'s) at its position weight."""
    cls = setting[0] or schedule_class(tuple(sources))
    return with_position_weight(gains, (position_weight or DEFAULT_POSITION_WEIGHT)[cls])


def _kept(sources: Sequence[str], reference: str) -> list[int]:
    estimated = {BIAS[s] for s in sources if s != reference}
    return [i for i in range(N_STATES) if i < 4 or i in estimated]


def gain_ratio(gains: DigitalGains, plant: PlantParams) -> float:
    """The flight controller's steady input-gain scale c on ``plant``: its hover command over the design's
    (:mod:`altitude_lqg.flight`, the learnt trim's gain scheduling), within the controller's limits."""
    return float(flight_gain_ratio(plant.m * plant.g / plant.tmax, gains.u_trim))


def fused_controller_matrices(
    gains: DigitalGains,
    model: FusionModel,
    sources: Sequence[str],
    reference: str,
    scale: float = 1.0,
    rolloff_hz: float = FlightLimits.rolloff_hz,
    setting: Setting = CALM,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(Ak, Bk (n, channels), Ck, Dk) of the fused controller from the sources' altitudes (then the vertical
    velocity of those that report one, :func:`~altitude_lqg.fusion.velocity_sources`) to -u.

    As :class:`~altitude_lqg.flight.FlightController` flies it: the law u_h + c (deviation) with ``scale``
    = c (:func:`gain_ratio`), through the first-order command roll-off at ``rolloff_hz``, the filter given
    (u_h - u_trim) + (u - u_h) / c. States: the filter's prior, x_I, the roll-off's last command. ``setting``:
    the filter's schedule class (None: the sources') and adaptation level (0 calm, 1 the fastest)."""
    keep = _kept(sources, reference)
    n = len(keep)
    gain = continuous_equivalent_gain(model, tuple(sources), reference, *setting)[keep]
    with_v = velocity_sources(model, sources)
    h = np.zeros((len(sources) + len(with_v), N_STATES))
    for i, s in enumerate(sources):
        h[i, Z] = 1.0
        if s != reference:
            h[i, BIAS[s]] = 1.0
    h[len(sources) :, V] = 1.0
    h = h[:, keep]
    kz, kv, kt, ki = (float(k) for k in flown_gains(gains, sources, setting).kd)
    law = np.zeros(N_STATES)
    law[Z], law[V], law[T], law[D] = -kz, -kv, -kt, -kt
    trim = np.zeros(N_STATES)
    trim[D] = -1.0 / gains.thrust_max_n
    alpha = rolloff_alpha(rolloff_hz, gains.dt)
    i_kh = np.eye(n) - gain @ h
    # rows over the controller state [x_prior, x_I, u_prev] and over y, of x_post, the trim, the law, u
    nx = n + 2
    post_x = np.hstack([i_kh, np.zeros((n, 2))])
    trim_x, trim_y = trim[keep] @ post_x, trim[keep] @ gain
    dev_x, dev_y = law[keep] @ post_x, law[keep] @ gain
    dev_x[n] = -ki
    u_x = alpha * (trim_x + scale * dev_x)
    u_x[n + 1] += 1.0 - alpha
    u_y = alpha * (trim_y + scale * dev_y)
    f_x = (1.0 - 1.0 / scale) * trim_x + u_x / scale  # the filter's input
    f_y = (1.0 - 1.0 / scale) * trim_y + u_y / scale
    phi = model.phi[np.ix_(keep, keep)]
    gam = model.gamma[keep]
    a = np.zeros((nx, nx))
    b = np.zeros((nx, h.shape[0]))
    a[:n] = phi @ post_x + np.outer(gam, f_x)
    b[:n] = phi @ gain + np.outer(gam, f_y)
    z = keep.index(Z)
    a[n] = -gains.dt * post_x[z]
    a[n, n] += 1.0
    b[n] = -gains.dt * gain[z]
    a[n + 1], b[n + 1] = u_x, u_y
    return a, b, -u_x[None, :], -u_y[None, :]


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
) -> control.StateSpace:
    """L(z) at the plant input: every source reads the plant's altitude (and speed); the law scaled for ``plant``."""
    a, b, c, d = fused_controller_matrices(
        gains, model, sources, reference, gain_ratio(gains, plant), setting=setting
    )
    k = control.ss(a, b, c, d, gains.dt)
    return k * measured_plant(plant, gains.dt, model, sources)


def corner_margins(
    gains: DigitalGains,
    model: FusionModel,
    sources: Sequence[str],
    reference: str,
    plants: Sequence[PlantParams],
    command_rate_hz: float | None = None,
    setting: Setting = CALM,
) -> list[tuple[float, float, float]]:
    """(upper gain margin dB, lower gain margin dB, phase margin deg) of the fused loop on each plant.

    ``command_rate_hz``: the plant input held by a bridge at this rate (the PX4 bridge's ``rate_hz``),
    the loop lifted over the bridge's period (:func:`~altitude_lqg.robustness.held_loop_monodromy`); the
    steady-state filter spreads every source over every tick, so the bridge's phase plays no part here.
    """
    if command_rate_hz is None or sample_schedule(gains.rate_hz, command_rate_hz)[0] == 1:
        return [
            margins_from_closed_loop(loop_closed_matrix(fused_loop(gains, model, sources, reference, p, setting)), True)
            for p in plants
        ]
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
) -> float:
    """Std of the thrust command from the sources' measurement noise in hover (closed loop, linear).

    Each source's noise is white at the control rate with the variance that carries its information
    (sigma^2 rate_ctrl / rate_s), the same equivalence the analysed filter uses; the law scaled for
    ``plant`` as flown (:func:`gain_ratio`).
    """
    acl, bn, ccl, dcl = _closed_loop(gains, model, sources, reference, plant, setting)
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
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, B_noise, c_u, d_u) of the linear closed loop, states [plant, controller]: the measurement noise
    channels in, the command out (u = c_u x + d_u noise)."""
    a, b, c, d = fused_controller_matrices(gains, model, sources, reference, gain_ratio(gains, plant), setting=setting)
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
