"""Fused height estimation: one discrete Kalman filter at the control rate over every altitude source.

State (deviation from the design plant's hover, units in brackets):

    x = [z, z', T - m g, d, b_pressure, b_gps, b_slam]
         m  m/s   N      N   m           m      m

    z'' = (T - m g + d - zeta z') / m      d: force the design model does not know (mass / trim error,
    T'  = (Tmax u - T) / tau                  steady wind): a random walk, fed forward by the control law
    d'  = w_d,  b_s' = w_s                 b_s: each source's offset from the altitude frame
    y_s = z + b_s + v_s                    every source measures the same z, at its own rate and noise

The **height reference** (``sensor_source``) is the source whose bias is pinned (no process noise, no
uncertainty): it defines the frame. The other sources are fused with their biases estimated. Pinning
another source is conditioning the filter on that bias being what it is estimated to be: the means do
not move, so a reference switch cannot make the estimate jump.

Ground contact: while ``landed`` the filter knows z = 0 and z' = 0 exactly and the ground's reaction
force is not a disturbance, so d is frozen; every source's bias (the reference's too) then averages its
samples against the ground: the frame zero is that average, not one sample, and its uncertainty is
what ``frame_std_m`` reports after take-off, when the reference's bias is pinned.

Latency: a sample taken ``age`` ticks ago is fused now with the measurement model extrapolated back
over the known commands, z_then = [Phi^-age x_now]_z - sum_j [Phi^-(age-j+1) Gamma]_z du_(now-j) (the
process noise over the delay is added to its variance): one update instead of re-running the filter
over the delay. (An innovation against a state stored at the stamp would miss the corrections made
since, and correct the same error again with every late sample.)

One implementation serves one vehicle (x of shape (7,)) and a batch (x of shape (n, 7)) that shares the
time grid and sample times: the covariance and the gains do not depend on the measured values, so a
batch of Monte Carlo draws shares one covariance and each tick costs one 7 x 7 update.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.signal

from altitude_lqg.design import _van_loan
from altitude_lqg.errors import UserError
from altitude_lqg.model import PlantParams, linear_plant
from altitude_lqg.sensors import SOURCES

Z, V, T, D = 0, 1, 2, 3
BIAS = {name: 4 + i for i, name in enumerate(SOURCES)}
N_STATES = 4 + len(SOURCES)
# d's uncertainty never falls below this fraction of the hover thrust while the ground holds a vehicle in
# flight (hold_trim_uncertainty): the full prior (then 0.15) learnt the weight so fast at lift-off that the
# command swung to its in-flight limits on 10 of the 16 corners; none does at this floor
GROUND_TRIM_STD_FRACTION = 0.015
INITIAL_TRIM_STD_FRACTION = 0.1  # d's prior std before the first flight, of the hover thrust (FusedFilter)
MODEL_ERROR_FORCE_PER_M = 5.0  # [1/s^2]: d's uncertainty a model error of 1 m opens, per kg (2 / t^2, t 0.63 s)
MAX_AGE_TICKS = 250  # oldest sample fused with its latency (0.25 s at 1 kHz); older ones are stale anyway

Value = float | np.ndarray


@dataclass(frozen=True)
class SourceNoise:
    """What the filter assumes of one source: white noise [m], expected rate [Hz], bias random walk [m/sqrt(s)],
    and the white noise of the vertical velocity it reports with each sample [m/s] (0: none)."""

    noise_std_m: float
    rate_hz: float
    bias_rw_m_per_sqrt_s: float
    velocity_noise_std_mps: float = 0.0

    def __post_init__(self) -> None:
        for name in ("noise_std_m", "rate_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise UserError(f"fused source {name} must be positive, got {v!r}")
        for name in ("bias_rw_m_per_sqrt_s", "velocity_noise_std_mps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise UserError(f"fused source {name} must be >= 0, got {v!r}")


# Barometer: the simulator's drift (2 mm/sqrt(s)); GPS: a slow wander of its vertical solution; SLAM: an
# offset (re-anchored when it jumps), a trace of random walk keeps its variance from collapsing to zero.
DEFAULT_BIAS_RW = {"pressure": 0.002, "gps": 0.005, "slam": 1e-4, "px4": 1e-4}


@dataclass(frozen=True)
class FusionNoise:
    """Process noise of the fused filter (continuous intensities).

    ``force_noise_n``: white force on the vertical motion [N sqrt(s)] (gusts, turbulence);
    ``disturbance_rw_n``: random walk of d [N/sqrt(s)]: how fast a trim error is learnt;
    ``thrust_noise_n``: white noise on the thrust lag [N sqrt(s)] (motor / ESC spread);
    ``drag_uncertainty_n_s_per_m``: how far the plant's linear drag may be from the design's [N s/m]; in a
    manoeuvre d carries that drag error (dzeta z'), which changes at dzeta z'': d's random walk grows by
    (dzeta a)^2 with the planned acceleration a (the setpoints' trajectory, FlightController). Zero in hover,
    so the hover loop (its noise, the analysed margins) is the same. Without it d, learnt slowly for a quiet
    hover command, still held the climb's drag error after the take-off and the vehicle crept back over 3 s.
    Default 0.25: Table 1's half range of zeta (0.19) with a margin for the other errors d carries in a
    manoeuvre (the motor lag's); at 0.19 two heavy corners sagged 5 cm for 1.9 s after the take-off, at 0.3
    the heavy slow-motor corner's take-off touched the in-flight thrust limit (scratch scan, 16 corners).
    """

    force_noise_n: float = 0.05
    disturbance_rw_n: float = 0.03
    thrust_noise_n: float = 0.3
    drag_uncertainty_n_s_per_m: float = 0.25
    sources: dict[str, SourceNoise] = field(default_factory=dict)
    # with GPS alone (1 m, 5 Hz) a trim learnt at the pace above costs the loop its phase margin (about 15
    # deg at Table 1's corners against 31 deg at this pace; fused_analysis.corner_margins), and the quieter
    # force model the precise sources fly with (0.05) 5 deg more
    gps_only_disturbance_rw_n: float = 0.003
    gps_only_force_noise_n: float = 0.1

    def __post_init__(self) -> None:
        for name in (
            "force_noise_n",
            "disturbance_rw_n",
            "thrust_noise_n",
            "drag_uncertainty_n_s_per_m",
            "gps_only_disturbance_rw_n",
            "gps_only_force_noise_n",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise UserError(f"fusion {name} must be >= 0, got {v!r}")
        unknown = set(self.sources) - set(SOURCES)
        if unknown:
            raise UserError(f"fusion noise for unknown sources {sorted(unknown)}")


class FusionModel:
    """Discrete model of the fused filter at period ``dt`` for the design plant ``plant``."""

    def __init__(self, plant: PlantParams, dt: float, noise: FusionNoise) -> None:
        if not (dt > 0 and math.isfinite(dt)):
            raise UserError(f"fusion period must be positive, got {dt!r}")
        missing = [s for s in SOURCES if s not in noise.sources]
        if missing:
            raise UserError(f"fusion noise lacks sources {missing}")
        self.plant = plant
        self.dt = float(dt)
        self.noise = noise
        a3, b3, _ = linear_plant(plant)
        a = np.zeros((N_STATES, N_STATES))
        a[:3, :3] = a3
        a[V, D] = 1.0 / plant.m
        b = np.zeros((N_STATES, 1))
        b[:3] = b3
        qc = np.zeros((N_STATES, N_STATES))
        qc[V, V] = (noise.force_noise_n / plant.m) ** 2
        qc[T, T] = noise.thrust_noise_n**2
        qc[D, D] = noise.disturbance_rw_n**2
        for s in SOURCES:
            qc[BIAS[s], BIAS[s]] = noise.sources[s].bias_rw_m_per_sqrt_s ** 2
        phi, gam, *_ = scipy.signal.cont2discrete((a, b, np.eye(N_STATES), np.zeros((N_STATES, 1))), dt, "zoh")
        _, qd = _van_loan(a, qc, dt)
        qc_slow = qc.copy()
        qc_slow[D, D] = noise.gps_only_disturbance_rw_n**2
        qc_slow[V, V] = (noise.gps_only_force_noise_n / plant.m) ** 2
        self.qd_gps_only = _van_loan(a, qc_slow, dt)[1]
        self.a, self.b, self.qc = a, b, qc
        self.phi = phi
        self.phi_t = phi.T.copy()
        self.gamma = gam.ravel()
        self.qd = qd
        self.q_manoeuvre = noise.drag_uncertainty_n_s_per_m**2 * dt  # d's variance per tick per (m/s^2)^2
        self.r = {s: noise.sources[s].noise_std_m ** 2 for s in SOURCES}
        self.r_velocity = {s: noise.sources[s].velocity_noise_std_mps ** 2 for s in SOURCES}  # 0: none
        # rows of Phi^-k (z and its rate) and the variance the process noise adds to them at now-k given
        # x_now, for latency
        inv = np.linalg.inv(phi)
        rows = np.empty((MAX_AGE_TICKS + 1, 2, N_STATES))
        q_back = np.empty((MAX_AGE_TICKS + 1, 2))
        w_back = np.empty((MAX_AGE_TICKS + 1, 2))
        m = np.eye(N_STATES)
        acc = np.zeros((N_STATES, N_STATES))
        for k in range(MAX_AGE_TICKS + 1):
            rows[k] = m[[Z, V]]
            q_back[k] = acc[Z, Z], acc[V, V]
            w_back[k] = (m @ self.gamma)[[Z, V]]
            m = inv @ m
            acc = inv @ (acc + qd) @ inv.T
        # by age k, then row (0: z, 1: z'): [Phi^-k]_row, the variance of row_(now-k) given x_now from the
        # process noise, and [Phi^-k Gamma]_row
        self.row_back = rows
        self.var_back = q_back
        self.w_back = w_back


class FusedFilter:
    """The fused Kalman filter; ``n`` None for one vehicle, else a batch of n sharing one covariance."""

    def __init__(self, model: FusionModel, reference: str, n: int | None = None) -> None:
        self.model = model
        self.n = n
        shape = (N_STATES,) if n is None else (n, N_STATES)
        self.x = np.zeros(shape)
        self.p = np.zeros((N_STATES, N_STATES))
        self.p[T, T] = (0.05 * model.plant.hover_thrust_n) ** 2
        # the trim is learnt quickly at first and slowly in steady flight: an initial d uncertainty with a
        # slow random walk. 0.3 of the weight swung with the thrust lag of Table 1's slow corners in the
        # take-off climb (33 % take-off overshoot against 12 %); at 0.15, d swung to twice the trim at
        # lift-off on slow-motor draws and 5 of 1000 put 12-38 take-off commands at the in-flight maximum;
        # at 0.1 (0.08-0.12 alike) none does with every source fused, and the heaviest corners (half the
        # hover thrust off, 5 sigma) still trim within the take-off (scratch analysis, 1016 draws)
        self.p[D, D] = (INITIAL_TRIM_STD_FRACTION * model.plant.hover_thrust_n) ** 2
        self.d_ground_var = (GROUND_TRIM_STD_FRACTION * model.plant.hover_thrust_n) ** 2
        self.qd = model.qd.copy()
        self.gps_only = False
        self.bias_known = dict.fromkeys(SOURCES, False)
        self.landed = True
        self.reference = reference
        self._set_reference_noise(reference)
        self._du = np.zeros((MAX_AGE_TICKS + 1, *shape[:-1]))  # commands of the last ticks, a ring
        self._k = 0  # ticks predicted so far

    # -- frame and phase -----------------------------------------------------------------------

    def replace_model(self, model: FusionModel) -> None:
        """A new model (a source's noise or rate changed in flight): the state and covariance are kept."""
        self.model = model
        gps_only, self.gps_only = self.gps_only, not self.gps_only
        self.set_gps_only(gps_only)  # rebuilds qd from the new model
        self._set_reference_noise(self.reference)

    def set_gps_only(self, gps_only: bool) -> None:
        """Slow the disturbance's random walk while GPS is the only source (see FusionNoise)."""
        if gps_only == self.gps_only:
            return
        self.gps_only = gps_only
        base = self.model.qd_gps_only if gps_only else self.model.qd
        keep = self.qd[4:, 4:].copy()
        self.qd = base.copy()
        self.qd[4:, 4:] = keep

    def _set_reference_noise(self, reference: str) -> None:
        for s in SOURCES:
            j = BIAS[s]
            self.qd[j, j] = 0.0 if s == reference else self.model.qd[j, j]

    def set_reference(self, source: str) -> None:
        """Make ``source`` the height reference: pin its bias (conditioning; no estimate moves)."""
        if source not in BIAS:
            raise UserError(f"unknown altitude source {source!r} (one of: {', '.join(SOURCES)})")
        self.reference = source
        self._set_reference_noise(source)
        if not self.landed:
            self._pin(BIAS[source])

    def _pin(self, j: int) -> None:
        p = self.p
        if p[j, j] > 0:
            col = p[:, j].copy()
            p -= np.outer(col, col) / p[j, j]
        p[j, :] = 0.0
        p[:, j] = 0.0

    def set_landed(self, landed: bool) -> None:
        """On the ground (z = z' = 0 known, d frozen) or airborne (the reference's bias pinned)."""
        if landed == self.landed:
            return
        self.landed = landed
        if landed:
            self._ground()
        elif self.gps_only:
            self._move_frame(BIAS[self.reference])
        else:
            self._pin(BIAS[self.reference])

    def _move_frame(self, j: int) -> None:
        """Lift-off with GPS alone: the frame becomes the reference's home as estimated, so z takes the
        home's uncertainty (z' = z + the home's error; the other biases relative to it), and the bias is
        pinned. Pinning alone (conditioning, as with precise sources, whose homes are known to millimetres)
        kept z = 0 exact beside an uncertain home: the fixes then moved the estimate to the home's frame
        over the first minute of hover (a 1.1 m home error crept in over 50 s, 34.5 cm RMS about the
        hover's own mean on the worst of 1016 draws); now that happens in the take-off's first seconds."""
        dz = np.zeros(N_STATES)
        dz[Z] = 1.0
        for s in SOURCES:
            if BIAS[s] != j and self.bias_known[s]:
                dz[BIAS[s]] = -1.0
        tr = np.eye(N_STATES)
        tr[:, j] += dz
        p = tr @ self.p @ tr.T
        p[j, :] = 0.0
        p[:, j] = 0.0
        self.p = 0.5 * (p + p.T)

    def _ground(self) -> None:
        self.x[..., Z] = 0.0
        self.x[..., V] = 0.0
        for i in (Z, V):
            self.p[i, :] = 0.0
            self.p[:, i] = 0.0
        # d is frozen on the ground: uncorrelated with what the samples see now
        self.p[D, :] = np.where(np.arange(N_STATES) == D, self.p[D, :], 0.0)
        self.p[:, D] = self.p[D, :]

    def _clamp_ground(self) -> None:
        # the vehicle cannot be below the ground (z = 0): project the estimate onto z >= 0, z' >= 0 there,
        # as the ground holds the real vehicle; otherwise a slow filter follows the model into the ground
        # for seconds after touchdown
        x = self.x
        if self.n is None:
            if x[Z] < 0.0:
                x[Z] = 0.0
                x[V] = max(x[V], 0.0)
        else:
            below = x[:, Z] < 0.0
            if below.any():
                x[below, Z] = 0.0
                x[below, V] = np.maximum(x[below, V], 0.0)

    def frame_std_m(self) -> float:
        """Uncertainty of the frame zero: the reference bias's std while landed (pinned in flight: that
        std at take-off, kept by :class:`FusedFilter` users)."""
        j = BIAS[self.reference]
        return math.sqrt(max(self.p[j, j], 0.0))

    def bias_std_m(self, source: str) -> float:
        j = BIAS[source]
        return math.sqrt(max(self.p[j, j], 0.0))

    # -- time update -----------------------------------------------------------------------------

    def predict(self, du: Value, accel_mps2: float = 0.0) -> None:
        """One tick with the applied command deviation du = u - u_trim (held over the tick); ``accel_mps2``
        the planned acceleration, which d's random walk grows with (FusionNoise)."""
        m = self.model
        x = self.x @ m.phi_t
        if self.n is None:
            x += m.gamma * du
        else:
            x += m.gamma[None, :] * np.asarray(du, dtype=float).reshape(-1, 1)
        self.x = x
        p = m.phi @ self.p @ m.phi_t
        if self.landed:
            d = self.p[D, D]
            p += self.qd
            p[D, D] = d
            self.p = p
            self._ground()
        else:
            p += self.qd
            if accel_mps2 and not self.gps_only:  # GPS alone learns d slowly (its phase margin)
                p[D, D] += m.q_manoeuvre * accel_mps2 * accel_mps2
            self.p = 0.5 * (p + p.T)
            self._clamp_ground()
        self._k += 1
        self._du[self._k % (MAX_AGE_TICKS + 1)] = du

    # -- measurement update -------------------------------------------------------------------------

    def initialise_bias(self, source: str, y: Value, age_ticks: int = 0) -> None:
        """First sample of a source: its bias is what it reads minus the estimate (std of both)."""
        j = BIAS[source]
        z_then = self._z_then(self._age(age_ticks))
        self.x[..., j] = y - z_then
        r = self.model.r[source]
        row = -self.p[Z, :].copy()
        row[j] = self.p[Z, Z] + r
        self.p[j, :] = row
        self.p[:, j] = row
        self.bias_known[source] = True
        if source == self.reference and not self.landed:
            self._pin(j)

    def open_motion_uncertainty(self, error_m: float) -> None:
        """Model error of ``error_m`` in z (the estimate ran away from what every source sees): z and z'
        as uncertain as that error, so the next samples pull them back at once, and d as uncertain as the
        force that builds that error in about 0.6 s (2 m e / t^2 = 5 m e), the likeliest cause being a trim
        the filter does not know (a payload). Measured on the nominal plant hovering on SLAM alone, a 25 %
        weight step: the vehicle sinks 0.86 m with z and z' opened alone, 0.39 m with d opened too (within
        5 cm again 4.4 s after the step)."""
        p = self.p
        p[Z, Z] += error_m * error_m
        p[V, V] += error_m * error_m  # [m/s]^2: the error built up over about a second
        p[D, D] += (MODEL_ERROR_FORCE_PER_M * self.model.plant.m * error_m) ** 2

    def hold_trim_uncertainty(self) -> None:
        """The ground still holds a vehicle in flight (thrust below its weight): its not moving says only
        that the trim is at least this far off, so d's uncertainty is kept from collapsing (at least
        ``GROUND_TRIM_STD_FRACTION`` of the hover thrust) until the vehicle lifts.
        Not with GPS alone: its 1 m noise cannot tell the ground from a climb, and a trim learnt at that
        pace would cost the GPS loop its margins (the reason for ``gps_only_disturbance_rw_n``)."""
        if not self.gps_only:
            self.p[D, D] = max(self.p[D, D], self.d_ground_var)

    def forget_bias(self, source: str) -> None:
        """Re-anchor a source (a jump was detected): its next sample initialises its bias afresh."""
        self.bias_known[source] = False

    def _age(self, age_ticks: int) -> int:
        return min(max(int(age_ticks), 0), MAX_AGE_TICKS, self._k)

    def _z_then(self, age: int, row: int = 0) -> Value:
        """The altitude (row 1: vertical speed) estimate ``age`` ticks ago, extrapolated back from now over
        the applied commands."""
        if self.landed:
            return self.x[..., (Z, V)[row]]
        m = self.model
        z = self.x @ m.row_back[age, row]
        if age:
            idx = np.arange(self._k - age + 1, self._k + 1) % (MAX_AGE_TICKS + 1)
            z = z - m.w_back[1 : age + 1, row] @ self._du[idx]
        return z

    def _innovation_at(
        self, y: Value, age_ticks: int, row: int, r: float, bias: int | None = None
    ) -> tuple[Value, float, np.ndarray]:
        """Innovation of a sample of state ``row`` (plus the ``bias`` state) taken ``age_ticks`` ago with noise
        variance ``r``: the innovation, its predicted std and the extrapolated measurement row."""
        m = self.model
        age = self._age(age_ticks)
        h = m.row_back[age, row].copy()
        e = y - self._z_then(age, row)
        if bias is not None:
            h[bias] += 1.0
            e = e - self.x[..., bias]
        s = float(h @ self.p @ h) + r + float(m.var_back[age, row])
        return e, math.sqrt(max(s, r)), h

    def innovation(
        self, source: str, y: Value, age_ticks: int = 0, r_m2: float | None = None
    ) -> tuple[Value, float, np.ndarray]:
        """Innovation of a sample [m], its predicted std [m] and the extrapolated measurement row;
        ``r_m2``: this sample's noise variance (default: the source's)."""
        r = self.model.r[source] if r_m2 is None else r_m2
        return self._innovation_at(y, age_ticks, 0, r, BIAS[source])

    def update(self, e: Value, std_m: float, h: np.ndarray) -> None:
        """Apply a measurement with innovation e (from :meth:`innovation`)."""
        s = std_m * std_m
        ph = self.p @ h
        k = ph / s
        if self.landed:
            k[[Z, V, D]] = 0.0
        if self.n is None:
            self.x = self.x + k * e
        else:
            self.x = self.x + k[None, :] * np.asarray(e).reshape(-1, 1)
        p = self.p - np.outer(k, ph)
        self.p = 0.5 * (p + p.T)

    def velocity_innovation(self, source: str, v: Value, age_ticks: int = 0) -> tuple[Value, float, np.ndarray]:
        """Innovation of a vertical-velocity sample [m/s] (``source``'s Doppler velocity), its std and row."""
        r = self.model.r_velocity[source]
        if r <= 0:
            raise UserError(f"{source} has no velocity noise configured: its velocity cannot be fused")
        return self._innovation_at(v, age_ticks, 1, r)

    def correct_velocity(self, source: str, v: Value, age_ticks: int = 0) -> Value:
        """Fuse one vertical-velocity sample; returns the innovation (on the ground, where z' = 0 is
        known, it moves nothing)."""
        e, std, h = self.velocity_innovation(source, v, age_ticks)
        self.update(e, std, h)
        return e

    def correct(self, source: str, y: Value, age_ticks: int = 0) -> Value:
        """Fuse one sample (initialising the source's bias on its first); returns the innovation."""
        if not self.bias_known[source]:
            self.initialise_bias(source, y, age_ticks)
            return 0.0 * y
        e, std, h = self.innovation(source, y, age_ticks)
        self.update(e, std, h)
        return e

    # -- read-out ------------------------------------------------------------------------------------

    @property
    def z(self) -> Value:
        return self.x[..., Z]

    @property
    def v(self) -> Value:
        return self.x[..., V]

    @property
    def thrust_dev_n(self) -> Value:
        return self.x[..., T]

    @property
    def disturbance_n(self) -> Value:
        return self.x[..., D]

    def bias_m(self, source: str) -> Value:
        return self.x[..., BIAS[source]]

    def z_std_m(self) -> float:
        return math.sqrt(max(self.p[Z, Z], 0.0))


def velocity_sources(model: FusionModel, sources: tuple[str, ...] | list[str]) -> list[str]:
    """The listed sources whose vertical velocity the filter fuses (a velocity noise configured)."""
    return [s for s in sources if model.r_velocity[s] > 0]


def continuous_equivalent_gain(model: FusionModel, sources: tuple[str, ...], reference: str) -> np.ndarray:
    """Steady-state Kalman gain (n_states, len(sources) + velocity channels) of the filter with every listed
    source spread over every tick (variance r_s * rate_ctrl / rate_s: the same information per second), the
    reference's bias pinned (removed); the columns: each source's altitude, then the vertical velocity of
    :func:`velocity_sources`. For the loop analysis (``design``): the multirate filter's average behaviour."""
    keep = [i for i in range(N_STATES) if i not in {BIAS[s] for s in SOURCES if s not in sources or s == reference}]
    phi = model.phi[np.ix_(keep, keep)]
    qd = model.qd[np.ix_(keep, keep)]
    with_v = velocity_sources(model, sources)
    n_meas = len(sources) + len(with_v)
    h = np.zeros((n_meas, len(keep)))
    r = np.zeros((n_meas, n_meas))
    rate = 1.0 / model.dt
    for i, s in enumerate(sources):
        h[i, keep.index(Z)] = 1.0
        if s != reference:
            h[i, keep.index(BIAS[s])] = 1.0
        r[i, i] = model.r[s] * rate / model.noise.sources[s].rate_hz
    for i, s in enumerate(with_v, start=len(sources)):
        h[i, keep.index(V)] = 1.0
        r[i, i] = model.r_velocity[s] * rate / model.noise.sources[s].rate_hz
    if set(sources) == {"gps"}:
        qd = model.qd_gps_only[np.ix_(keep, keep)]
    p = scipy.linalg.solve_discrete_are(phi.T, h.T, qd + 1e-12 * np.eye(len(keep)), r)
    k = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
    full = np.zeros((N_STATES, n_meas))
    full[keep, :] = k
    return full
