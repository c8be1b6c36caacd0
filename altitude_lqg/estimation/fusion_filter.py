"""Fused height estimation: one discrete Kalman filter at the control rate over every altitude source.

State (deviation from the design plant's hover, units in brackets):

    x = [z, z', T - m g, d, b_pressure, b_gps, b_slam, b_px4]
         m  m/s   N      N   m           m      m       m

    z'' = (T - m g + d - zeta z') / m      d: force the design model does not know (mass / trim error,
    T'  = (Tmax u - T) / tau                  wind): a random walk, fed forward by the control law
    d'  = w_d,  b_s' = w_s                 b_s: each source's offset from the altitude frame
    y_s = z + b_s + v_s                    every source measures the same z, at its own rate and noise

The **height reference** (``sensor_source``) is the source whose bias is pinned (no process noise, no
uncertainty): it defines the frame. The other sources are fused with their biases estimated. Pinning
another source is conditioning the filter on that bias being what it is estimated to be: the means do
not move, so a reference switch cannot make the estimate jump.

**The force model is scheduled and adapted** (:class:`ForceModel`): the white force on the motion and d's
random walk have a calm setting (a quiet command in still air) and a fastest one (a gust, a payload, a
take-off), blended by the adaptation's level ``w`` in [0, 1] (``disturbance_adaptation.py``), and one
setting per schedule class of the healthy sources (:func:`schedule_class`: a precise source, the
barometer, GPS alone), since one setting cannot serve a 1 cm SLAM and a 1 m GPS.

Ground contact: while landed the filter knows z = 0 and z' = 0 and the ground's reaction force is not a
disturbance, so d is frozen; every source's bias (the reference's too) then averages its samples against
the ground: the frame zero is that average, not one sample, and its uncertainty is what ``frame_std_m``
reports after take-off, when the reference's bias is pinned.

Latency: a sample taken ``age`` ticks ago is fused now with the measurement model extrapolated back
over the known commands, z_then = [Phi^-age x_now]_z - sum_j [Phi^-(age-j+1) Gamma]_z du_(now-j) (the
process noise over the delay is added to its variance): one update instead of re-running the filter
over the delay. The buffer of commands covers ``max_age_s``; an older sample is refused by the caller.

**Per vehicle, vectorised**: one implementation serves one vehicle (``n`` None: the properties return
floats) and a batch of n (arrays of shape (n,)). Every vehicle has its own covariance, phase, height
reference and noise setting, so a Monte Carlo flies what the node flies (its gating, faults and
adaptation), not a shared covariance. The covariance is propagated lazily: the state every tick, the
covariance only when a sample is fused or it is read, with precomputed powers of the transition and
accumulated process noise (exact for the intensities held since the last propagation; the manoeuvre's
noise takes the mean squared acceleration of the interval). A 1024-vehicle batch then costs one
covariance propagation per sample, not per tick.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.signal

from altitude_lqg.core.errors import UserError
from altitude_lqg.estimation.fusion_covariance import CovarianceBook
from altitude_lqg.estimation.fusion_delay import CommandHistory
from altitude_lqg.estimation.fusion_frame import FrameKeeper
from altitude_lqg.estimation.fusion_states import BIAS as BIAS
from altitude_lqg.estimation.fusion_states import MOTION as MOTION
from altitude_lqg.estimation.fusion_states import N_STATES as N_STATES
from altitude_lqg.estimation.fusion_states import PROPAGATION_TABLE_TICKS as PROPAGATION_TABLE_TICKS
from altitude_lqg.estimation.fusion_states import SCHEDULE_CLASSES as SCHEDULE_CLASSES
from altitude_lqg.estimation.fusion_states import TOUCHDOWN_V_STD_MPS as TOUCHDOWN_V_STD_MPS
from altitude_lqg.estimation.fusion_states import TOUCHDOWN_Z_STD_M as TOUCHDOWN_Z_STD_M
from altitude_lqg.estimation.fusion_states import D as D
from altitude_lqg.estimation.fusion_states import T as T
from altitude_lqg.estimation.fusion_states import V as V
from altitude_lqg.estimation.fusion_states import Value as Value
from altitude_lqg.estimation.fusion_states import Z as Z
from altitude_lqg.estimation.fusion_states import as_mask as _as_mask
from altitude_lqg.plant.model import PlantParams, linear_plant
from altitude_lqg.plant.sensors import SOURCES
from altitude_lqg.synthesis.design import _van_loan

# d's uncertainty never falls below this fraction of the hover thrust while the ground holds a vehicle in
# flight (hold_trim_uncertainty): the full prior (then 0.15) learnt the weight so fast at lift-off that the
# command swung to its in-flight limits on 10 of the 16 corners; none does at this floor
GROUND_TRIM_STD_FRACTION = 0.015
INITIAL_TRIM_STD_FRACTION = 0.1  # d's prior std before the first flight, of the hover thrust (FusedFilter)
DEFAULT_MAX_AGE_S = 0.5  # the latency buffer when the caller names none (the node's max_measurement_age_s)
MAX_BUFFER_S = 10.0  # longest latency buffer [s]: a sample older than the buffer is refused, never fused as newer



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
class ForceModel:
    """The filter's force model of one schedule class: the calm setting and the adaptation's fastest.

    ``force_noise_n``: white force on the vertical motion [N sqrt(s)]; ``disturbance_rw_n``: random walk of
    d [N/sqrt(s)] (how fast a trim error or a gust force is learnt). The adaptation blends the intensities
    (squares) linearly with its level w: q(w) = q_calm + w (q_fast - q_calm)."""

    force_noise_n: float
    disturbance_rw_n: float
    fast_force_noise_n: float
    fast_disturbance_rw_n: float

    def __post_init__(self) -> None:
        for name in ("force_noise_n", "disturbance_rw_n", "fast_force_noise_n", "fast_disturbance_rw_n"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise UserError(f"force model {name} must be >= 0, got {v!r}")
        if self.fast_force_noise_n < self.force_noise_n or self.fast_disturbance_rw_n < self.disturbance_rw_n:
            raise UserError("the fastest force model must not be quieter than the calm one")

    def intensities(self, w: Value) -> tuple[Value, Value]:
        """(force intensity [N^2 s], d's random-walk intensity [N^2/s]) at adaptation level ``w``."""
        qf = self.force_noise_n**2 + w * (self.fast_force_noise_n**2 - self.force_noise_n**2)
        qd = self.disturbance_rw_n**2 + w * (self.fast_disturbance_rw_n**2 - self.disturbance_rw_n**2)
        return qf, qd

    @property
    def adapts(self) -> bool:
        return (self.fast_force_noise_n, self.fast_disturbance_rw_n) != (self.force_noise_n, self.disturbance_rw_n)


# The default schedule (``design --fused-search`` re-derives it; docs/nodes.md gives its figures).
DEFAULT_SCHEDULE: dict[str, ForceModel] = {
    "precise": ForceModel(0.05, 0.03, 0.5, 1.0),
    "barometer": ForceModel(0.05, 0.03, 0.5, 1.0),
    # GPS alone (1 m, 5 Hz) does not adapt: its fixes cannot tell a gust from their noise in time. Its trim
    # is learnt at the precise sources' calm pace (at 0.003 N/sqrt(s) the heaviest corner took 40 s to learn
    # its -8 N and hovered 1 m low meanwhile); with its Doppler velocity the loop keeps PM >= 64 deg on the 16
# corners, a receiver without velocity 24.7 deg (30.5 at 0.003: below the 30 deg target, README)
    "gps": ForceModel(0.1, 0.03, 0.1, 0.03),
}


# The LQR position weight q_z per schedule class (0: the flown gains' own): a precise source makes a stiff
# position loop cheap in command noise (a gust's peak falls with it), the barometer's 5 cm do not
# (FusedSettings.class_gains; design.with_position_weight)
DEFAULT_POSITION_WEIGHT: dict[str, float] = {"precise": 30.0, "barometer": 0.0, "gps": 0.0}


def schedule_class(healthy: tuple[str, ...] | list[str] | set[str]) -> str:
    """The schedule class of a set of healthy sources: the most precise one decides."""
    if "slam" in healthy or "px4" in healthy:
        return "precise"
    if "pressure" in healthy:
        return "barometer"
    return "gps"


@dataclass(frozen=True)
class FusionNoise:
    """Process noise of the fused filter (continuous intensities) and the sources' measurement models.

    ``thrust_noise_n``: white noise on the thrust lag [N sqrt(s)] (motor / ESC spread);
    ``drag_uncertainty_n_s_per_m``: how far the plant's linear drag may be from the design's [N s/m]; in a
    manoeuvre d carries that drag error (dzeta z'), which changes at dzeta z'': d's random walk grows by
    (dzeta a)^2 with the planned acceleration a (the setpoints' trajectory, FlightController). Zero in hover,
    so the hover loop (its noise, the analysed margins) is the same. Default 0.25: Table 1's half range of
    zeta (0.19) with a margin for the other errors d carries in a manoeuvre (the motor lag's).
    ``schedule``: the force model per schedule class (:class:`ForceModel`).
    """

    thrust_noise_n: float = 0.3
    drag_uncertainty_n_s_per_m: float = 0.25
    sources: dict[str, SourceNoise] = field(default_factory=dict)
    schedule: dict[str, ForceModel] = field(default_factory=lambda: dict(DEFAULT_SCHEDULE))

    def __post_init__(self) -> None:
        for name in ("thrust_noise_n", "drag_uncertainty_n_s_per_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise UserError(f"fusion {name} must be >= 0, got {v!r}")
        unknown = set(self.sources) - set(SOURCES)
        if unknown:
            raise UserError(f"fusion noise for unknown sources {sorted(unknown)}")
        missing = set(SCHEDULE_CLASSES) - set(self.schedule)
        if missing:
            raise UserError(f"fusion schedule lacks classes {sorted(missing)}")


class FusionModel:
    """Discrete model of the fused filter at period ``dt`` for the design plant ``plant``; ``max_age_s`` sizes
    the latency buffer (at most ``MAX_BUFFER_S``)."""

    def __init__(self, plant: PlantParams, dt: float, noise: FusionNoise, max_age_s: float = DEFAULT_MAX_AGE_S):
        if not (dt > 0 and math.isfinite(dt)):
            raise UserError(f"fusion period must be positive, got {dt!r}")
        missing = [s for s in SOURCES if s not in noise.sources]
        if missing:
            raise UserError(f"fusion noise lacks sources {missing}")
        if not (math.isfinite(max_age_s) and max_age_s >= 0):
            raise UserError(f"fusion max_age_s must be >= 0, got {max_age_s!r}")
        self.plant = plant
        self.dt = float(dt)
        self.noise = noise
        self.max_age_ticks = math.ceil(min(max_age_s, MAX_BUFFER_S) / dt - 1e-9)
        a3, b3, _ = linear_plant(plant)
        a = np.zeros((N_STATES, N_STATES))
        a[:3, :3] = a3
        a[V, D] = 1.0 / plant.m
        b = np.zeros((N_STATES, 1))
        b[:3] = b3
        phi, gam, *_ = scipy.signal.cont2discrete((a, b, np.eye(N_STATES), np.zeros((N_STATES, 1))), dt, "zoh")
        self.a, self.b = a, b
        self.phi = phi
        self.phi_t = phi.T.copy()
        self.gamma = gam.ravel()
        # per-tick process noise of unit intensities, the motion block (the biases are uncoupled random walks)
        am = a[:MOTION, :MOTION]
        self._unit = {}
        for key, idx, scale in (("force", V, 1.0 / plant.m**2), ("thrust", T, 1.0), ("dist", D, 1.0)):
            qc = np.zeros((MOTION, MOTION))
            qc[idx, idx] = scale
            self._unit[key] = _van_loan(am, qc, dt)[1]
        self.bias_var_per_tick = np.array([noise.sources[s].bias_rw_m_per_sqrt_s ** 2 * dt for s in SOURCES])
        self.q_manoeuvre = noise.drag_uncertainty_n_s_per_m**2  # d's intensity per (m/s^2)^2 of acceleration
        self.r = {s: noise.sources[s].noise_std_m ** 2 for s in SOURCES}
        self.r_velocity = {s: noise.sources[s].velocity_noise_std_mps ** 2 for s in SOURCES}  # 0: none
        self._tab: dict[str, np.ndarray] | None = None
        self._latency_rows()

    @property
    def tab(self) -> dict[str, np.ndarray]:
        """The lazy propagation's tables, built on first use (an analysis never needs them)."""
        if self._tab is None:
            self._tab = self._tables()
        return self._tab

    # -- the per-tick process noise of a setting (the analysis's and the latency's) --------------------

    def qd_motion(self, q_force: float, q_dist: float) -> np.ndarray:
        """Process noise per tick of the motion block for the given intensities."""
        u = self._unit
        return q_force * u["force"] + self.noise.thrust_noise_n**2 * u["thrust"] + q_dist * u["dist"]

    def qd(self, cls: str = "barometer", w: float = 0.0, reference: str | None = None) -> np.ndarray:
        """Full per-tick process noise (N_STATES square) of schedule class ``cls`` at adaptation level ``w``; the
        reference's bias pinned (no noise) when given."""
        qf, qdist = self.noise.schedule[cls].intensities(w)
        q = np.zeros((N_STATES, N_STATES))
        q[:MOTION, :MOTION] = self.qd_motion(qf, qdist)
        q[MOTION:, MOTION:] = np.diag(self.bias_var_per_tick)
        if reference is not None:
            q[BIAS[reference], BIAS[reference]] = 0.0
        return q

    # -- tables for the lazy propagation -------------------------------------------------------------

    def _tables(self) -> dict[str, np.ndarray]:
        """Phi^m and the process noise accumulated over m ticks per unit intensity, m = 0..table size, in
        flight and on the ground (z, z' known zero, d frozen)."""
        m_max = PROPAGATION_TABLE_TICKS
        phi = self.phi[:MOTION, :MOTION]
        ground = phi.copy()
        ground[[Z, V], :] = 0.0
        ground[:, [Z, V]] = 0.0
        ground[D, :] = 0.0
        ground[D, D] = 1.0
        g_thrust = np.zeros((MOTION, MOTION))
        g_thrust[T, T] = self._unit["thrust"][T, T]
        out = {k: np.empty((m_max + 1, MOTION, MOTION)) for k in ("phi", "force", "thrust", "dist", "gphi", "gthrust")}
        pw, gpw = np.eye(MOTION), np.eye(MOTION)
        acc = {k: np.zeros((MOTION, MOTION)) for k in ("force", "thrust", "dist", "gthrust")}
        for m in range(m_max + 1):
            out["phi"][m], out["gphi"][m] = pw, gpw
            for k in acc:
                out[k][m] = acc[k]
            for k in ("force", "thrust", "dist"):
                acc[k] = phi @ acc[k] @ phi.T + self._unit[k]
            acc["gthrust"] = ground @ acc["gthrust"] @ ground.T + g_thrust
            pw, gpw = phi @ pw, ground @ gpw
        return out

    def _latency_rows(self) -> None:
        # rows of Phi^-k (z and its rate) and the variance the process noise adds to them at now-k given
        # x_now (the barometer class's calm noise), for latency
        n_age = self.max_age_ticks
        inv = np.linalg.inv(self.phi)
        qd = self.qd("barometer")
        rows = np.empty((n_age + 1, 2, N_STATES))
        q_back = np.empty((n_age + 1, 2))
        w_back = np.empty((n_age + 1, 2))
        m = np.eye(N_STATES)
        acc = np.zeros((N_STATES, N_STATES))
        for k in range(n_age + 1):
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
    """The fused Kalman filter of one vehicle (``n`` None) or a batch of n, each with its own covariance.

    Per-vehicle arguments (values, masks) are floats / bools for one vehicle and arrays of shape (n,) for a
    batch; masks select the vehicles an operation applies to (None: all)."""

    def __init__(self, model: FusionModel, reference: str, n: int | None = None) -> None:
        if reference not in BIAS:
            raise UserError(f"unknown altitude source {reference!r} (one of: {', '.join(SOURCES)})")
        self.model = model
        self.n = n
        k = 1 if n is None else int(n)
        self._n = k
        self.x = np.zeros((k, N_STATES))
        self.p = np.zeros((k, N_STATES, N_STATES))
        hover = model.plant.hover_thrust_n
        self.p[:, T, T] = (0.05 * hover) ** 2
        # the trim is learnt quickly at first and slowly in steady flight: an initial d uncertainty with a
        # slow random walk (at 0.15 of the hover thrust d swung to twice the trim at lift-off on slow-motor
        # draws; at 0.1 the heaviest corners still trim within the take-off)
        self.p[:, D, D] = (INITIAL_TRIM_STD_FRACTION * hover) ** 2
        self.d_ground_var = (GROUND_TRIM_STD_FRACTION * hover) ** 2
        self.bias_known = np.zeros((k, len(SOURCES)), dtype=bool)
        self.landed_mask = np.ones(k, dtype=bool)
        self._any_landed = True
        self.ref = np.full(k, BIAS[reference], dtype=int)  # the pinned bias's state index, per vehicle
        self.cls = np.full(k, SCHEDULE_CLASSES.index("barometer"), dtype=int)
        base = model.noise.schedule["barometer"]
        self.q_force = np.full(k, base.force_noise_n**2)
        self.q_dist = np.full(k, base.disturbance_rw_n**2)
        self.manoeuvre = np.ones(k, dtype=bool)  # d's random walk grows with the planned acceleration
        # the filter's parts: the late samples' command history, the lazy covariance, the frame and the ground
        self.history = CommandHistory(model.max_age_ticks, k)
        self.cov = CovarianceBook(self)
        self.frame = FrameKeeper(self)

    # -- shape helpers ---------------------------------------------------------------------------

    def _out(self, v: np.ndarray) -> Value:
        return float(v[0]) if self.n is None else v

    def _vec(self, v: Value) -> np.ndarray:
        if type(v) is np.ndarray and v.shape == (self._n,):
            return v
        return np.full(self._n, v, dtype=float)

    # -- frame and phase -------------------------------------------------------------------------

    @property
    def landed(self) -> bool:
        """Every vehicle on the ground (one vehicle: whether it is)."""
        return bool(self.landed_mask.all())

    @property
    def reference(self) -> str:
        """The height reference (one vehicle, or the batch's if every vehicle has the same)."""
        j = int(self.ref[0])
        if self.n is not None and not (self.ref == j).all():
            raise UserError("the batch's vehicles have different height references: read .ref")
        return SOURCES[j - MOTION]

    @property
    def gps_class(self) -> Value:
        """Whether a vehicle flies the GPS-alone schedule class (per vehicle)."""
        v = self.cls == SCHEDULE_CLASSES.index("gps")
        return bool(v[0]) if self.n is None else v

    def known(self, source: str) -> Value:
        """Whether ``source``'s bias is known (per vehicle)."""
        v = self.bias_known[:, BIAS[source] - MOTION]
        return bool(v[0]) if self.n is None else v

    def replace_model(self, model: FusionModel) -> None:
        """A new model (a source's noise or rate changed in flight): the state and covariance are kept."""
        self.sync()
        old = self.model
        self.model = model
        self.history.resize(old.max_age_ticks, model.max_age_ticks)

    def set_noise(self, cls: Value, q_force: Value, q_dist: Value, manoeuvre: Value = True) -> None:
        """The force model's intensities per vehicle (schedule class index, [N^2 s], [N^2/s]); they act from now
        on (the covariance is brought to now first when they change)."""
        qf, qd = self._vec(q_force), self._vec(q_dist)
        c = np.broadcast_to(np.asarray(cls, dtype=int), (self._n,))
        man = np.broadcast_to(np.asarray(manoeuvre, dtype=bool), (self._n,))
        if not (np.array_equal(qf, self.q_force) and np.array_equal(qd, self.q_dist)):
            self.sync()
            self.q_force, self.q_dist = qf.copy(), qd.copy()
        self.cls = c.copy()
        self.manoeuvre = man.copy()

    def use_class(self, name: str, w: Value = 0.0) -> None:
        """Fly the force model of schedule class ``name`` at adaptation level ``w`` (every vehicle)."""
        qf, qd = self.model.noise.schedule[name].intensities(w)
        self.set_noise(SCHEDULE_CLASSES.index(name), qf, qd, self.manoeuvre)

    def set_reference(self, source: str, mask: Value | bool | None = None) -> None:
        """Make ``source`` the height reference of the selected vehicles: pin its bias (FrameKeeper)."""
        self.frame.set_reference(source, mask)

    def set_landed(self, landed: Value | bool, gps_home: Value | bool = False) -> None:
        """On the ground or airborne, per vehicle; ``gps_home``: lift-off in the GPS home's frame (FrameKeeper)."""
        self.frame.set_landed(landed, gps_home)

    def touch_down(self, mask: Value | bool | None = None) -> None:
        """The selected vehicles landed: "on the ground" fused as measurements, then held (FrameKeeper)."""
        self.frame.touch_down(mask)

    def frame_std_m(self) -> Value:
        """Uncertainty of the frame zero (CovarianceBook)."""
        return self.cov.frame_std_m()

    def covariance(self) -> np.ndarray:
        """The error covariance now: (8, 8) for one vehicle, (n, 8, 8) for a batch (a copy)."""
        return self.cov.covariance()

    def bias_std_m(self, source: str) -> Value:
        return self.cov.state_std(BIAS[source])

    def z_std_m(self) -> Value:
        """The altitude estimate's std as of the last propagation (a sample's tick: at most a sample period old)."""
        return self.cov.z_std_m()

    def state_std(self, index: int) -> Value:
        """Std of state ``index`` now."""
        return self.cov.state_std(index)

    # -- time update -----------------------------------------------------------------------------

    def predict(self, du: Value, accel_mps2: Value = 0.0) -> None:
        """One tick with the applied command deviation du = u - u_trim (held over the tick); ``accel_mps2``
        the planned acceleration, which d's random walk grows with (FusionNoise). The covariance follows
        lazily (:meth:`sync`)."""
        m = self.model
        dv = self._vec(du)
        x = self.x @ m.phi_t
        x += m.gamma[None, :] * dv[:, None]
        landed = self.landed_mask
        if self._any_landed:
            x[landed, Z] = 0.0
            x[landed, V] = 0.0
        flying = ~landed
        below = flying & (x[:, Z] < 0.0)
        if below.any():
            # the vehicle cannot be below the ground (z = 0): project the estimate onto z >= 0, z' >= 0 there,
            # as the ground holds the real vehicle; otherwise a slow filter follows the model into the ground
            x[below, Z] = 0.0
            x[below, V] = np.maximum(x[below, V], 0.0)
        self.x = x
        if np.any(accel_mps2):
            a = self._vec(accel_mps2)
            self.cov.a2 += np.where(self.manoeuvre & flying, a * a, 0.0)
        self.history.record(dv)

    def sync(self) -> None:
        """Bring the covariance to the current tick (CovarianceBook)."""
        self.cov.sync()

    # -- measurement update -------------------------------------------------------------------------

    def age_ticks(self, age_ticks: int) -> int:
        """The age a sample is fused at: at most the ticks predicted so far (the buffer is the caller's to
        check: :meth:`within_buffer`)."""
        return self.history.age(age_ticks, self.model.max_age_ticks)

    def within_buffer(self, age_ticks: int) -> bool:
        """Whether a sample this old can be fused at its stamp (else the caller refuses it)."""
        return int(age_ticks) <= self.model.max_age_ticks

    def _z_then(self, age: int, row: int = 0) -> np.ndarray:
        """The altitude (row 1: vertical speed) estimate ``age`` ticks ago, extrapolated back from now over
        the applied commands (on the ground: z = z' = 0)."""
        m = self.model
        z = self.x @ m.row_back[age, row]
        if age:
            z = z - self.history.input_effect(m.w_back, age, row)
        if self._any_landed:
            z = np.where(self.landed_mask, self.x[:, (Z, V)[row]], z)
        return z

    def initialise_bias(
        self, source: str, y: Value, age_ticks: int = 0, mask: Value | bool | None = None, r_m2: Value | None = None
    ) -> None:
        """First sample of a source: its bias is what it reads minus the estimate (FrameKeeper.anchor)."""
        self.frame.anchor(source, y, age_ticks, mask, r_m2)

    def _innovation_at(
        self, y: Value, age_ticks: int, row: int, r: Value, bias: int | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m = self.model
        self.sync()
        age = self.age_ticks(age_ticks)
        h = m.row_back[age, row].copy()
        e = self._vec(y) - self._z_then(age, row)
        if bias is not None:
            h[bias] += 1.0
            e = e - self.x[:, bias]
        s = np.einsum("i,nij,j->n", h, self.p, h) + self._vec(r) + float(m.var_back[age, row])
        return e, np.sqrt(np.maximum(s, self._vec(r))), h

    def innovation(
        self, source: str, y: Value, age_ticks: int = 0, r_m2: Value | None = None
    ) -> tuple[Value, Value, np.ndarray]:
        """Innovation of a sample [m], its predicted std [m] and the extrapolated measurement row;
        ``r_m2``: this sample's noise variance (default: the source's)."""
        r = self.model.r[source] if r_m2 is None else r_m2
        e, std, h = self._innovation_at(y, age_ticks, 0, r, BIAS[source])
        return self._out(e), self._out(std), h

    def update(self, e: Value, std_m: Value, h: np.ndarray, mask: Value | bool | None = None) -> None:
        """Apply a measurement with innovation e (from :meth:`innovation`) to the selected vehicles."""
        sel = _as_mask(mask, self._n)
        if not sel.any():
            return
        s = self._vec(std_m) ** 2
        ph = self.p @ h  # (n, N_STATES)
        k = ph / s[:, None]
        if self._any_landed:
            k[np.ix_(self.landed_mask, [Z, V, D])] = 0.0
            ph = k * s[:, None]  # the gain's rows that do not move keep their covariance
        k = np.where(sel[:, None], k, 0.0)
        self.x = self.x + k * self._vec(e)[:, None]
        p = self.p - k[:, :, None] * ph[:, None, :]
        self.p = 0.5 * (p + np.swapaxes(p, 1, 2))

    def velocity_innovation(self, source: str, v: Value, age_ticks: int = 0) -> tuple[Value, Value, np.ndarray]:
        """Innovation of a vertical-velocity sample [m/s] (``source``'s Doppler velocity), its std and row."""
        r = self.model.r_velocity[source]
        if r <= 0:
            raise UserError(f"{source} has no velocity noise configured: its velocity cannot be fused")
        e, std, h = self._innovation_at(v, age_ticks, 1, r)
        return self._out(e), self._out(std), h

    def correct_velocity(self, source: str, v: Value, age_ticks: int = 0) -> Value:
        """Fuse one vertical-velocity sample; returns the innovation (on the ground, where z' = 0 is
        known, it moves nothing)."""
        e, std, h = self.velocity_innovation(source, v, age_ticks)
        self.update(e, std, h)
        return e

    def correct(self, source: str, y: Value, age_ticks: int = 0) -> Value:
        """Fuse one sample ungated (initialising the source's bias on its first); returns the innovation."""
        known = self.bias_known[:, BIAS[source] - MOTION].copy()
        if not known.all():
            self.initialise_bias(source, y, age_ticks, ~known)
        e, std, h = self.innovation(source, y, age_ticks)
        self.update(e, std, h, known)
        return self._out(np.where(known, self._vec(e), 0.0))

    # -- what the estimator's logic does to the covariance ------------------------------------------

    def hold_trim_uncertainty(self, mask: Value | bool | None = None) -> None:
        """d's uncertainty held while the ground may still hold a vehicle in flight (CovarianceBook)."""
        self.cov.hold_trim_uncertainty(mask)

    def floor_variances(self, var_v: Value, var_d: Value, mask: Value | bool | None = None) -> None:
        """z' and d at least this uncertain [(m/s)^2, N^2] (CovarianceBook)."""
        self.cov.floor_variances(var_v, var_d, mask)

    def open_motion_uncertainty(self, error_m: Value, window_s: Value, mask: Value | bool | None = None) -> None:
        """Model error of ``error_m`` in z, built over ``window_s`` (CovarianceBook)."""
        self.cov.open_motion_uncertainty(error_m, window_s, mask)

    def shift_bias(self, source: str, delta_m: Value, mask: Value | bool | None = None) -> None:
        """Move ``source``'s bias by ``delta_m`` (the reference: the frame moves, no estimate does)."""
        sel = _as_mask(mask, self._n)
        j = BIAS[source]
        self.x[sel, j] += self._vec(delta_m)[sel]

    def forget_bias(self, source: str, mask: Value | bool | None = None) -> None:
        """Re-anchor a source (a fault): its next sample initialises its bias afresh."""
        sel = _as_mask(mask, self._n)
        self.bias_known[sel, BIAS[source] - MOTION] = False

    # -- read-out ------------------------------------------------------------------------------------

    @property
    def z(self) -> Value:
        return self._out(self.x[:, Z])

    @property
    def v(self) -> Value:
        return self._out(self.x[:, V])

    @property
    def thrust_dev_n(self) -> Value:
        return self._out(self.x[:, T])

    @property
    def disturbance_n(self) -> Value:
        return self._out(self.x[:, D])

    def bias_m(self, source: str) -> Value:
        return self._out(self.x[:, BIAS[source]])


def velocity_sources(model: FusionModel, sources: tuple[str, ...] | list[str]) -> list[str]:
    """The listed sources whose vertical velocity the filter fuses (a velocity noise configured)."""
    return [s for s in sources if model.r_velocity[s] > 0]


def steady_state(
    model: FusionModel,
    sources: tuple[str, ...],
    reference: str,
    cls: str | None = None,
    w: float = 0.0,
    ages: Mapping[str, int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state (gain (N_STATES, channels), prior covariance (N_STATES square)) of the filter with every
    listed source spread over every tick (variance r_s * rate_ctrl / rate_s: the same information per
    second), the reference's bias pinned (removed), in schedule class ``cls`` (default: the sources') at
    adaptation level ``w``; the channels: each source's altitude, then the vertical velocity of
    :func:`velocity_sources`. For the loop analysis (``design``): the multirate filter's average behaviour.
    ``ages``: each source's samples fused this many ticks after their stamp (its latency), as the filter
    fuses them: the row extrapolated back over the age (``row_back``) and its process-noise variance
    (``var_back``) added to the sample's."""
    cls = cls or schedule_class(sources)
    keep = [i for i in range(N_STATES) if i not in {BIAS[s] for s in SOURCES if s not in sources or s == reference}]
    phi = model.phi[np.ix_(keep, keep)]
    qd = model.qd(cls, w)[np.ix_(keep, keep)]
    with_v = velocity_sources(model, sources)
    n_meas = len(sources) + len(with_v)
    h = np.zeros((n_meas, len(keep)))
    r = np.zeros((n_meas, n_meas))
    rate = 1.0 / model.dt
    age = {s: int((ages or {}).get(s, 0)) for s in sources}
    if any(not 0 <= a <= model.max_age_ticks for a in age.values()):
        raise UserError(f"sample ages {age} outside the latency buffer (0..{model.max_age_ticks} ticks)")
    for i, s in enumerate(sources):
        h[i] = model.row_back[age[s], 0][keep]
        if s != reference:
            h[i, keep.index(BIAS[s])] += 1.0
        r[i, i] = (model.r[s] + model.var_back[age[s], 0]) * rate / model.noise.sources[s].rate_hz
    for i, s in enumerate(with_v, start=len(sources)):
        h[i] = model.row_back[age[s], 1][keep]
        r[i, i] = (model.r_velocity[s] + model.var_back[age[s], 1]) * rate / model.noise.sources[s].rate_hz
    p = scipy.linalg.solve_discrete_are(phi.T, h.T, qd + 1e-12 * np.eye(len(keep)), r)
    k = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
    full_k = np.zeros((N_STATES, n_meas))
    full_k[keep, :] = k
    full_p = np.zeros((N_STATES, N_STATES))
    full_p[np.ix_(keep, keep)] = p
    return full_k, full_p


def continuous_equivalent_gain(
    model: FusionModel,
    sources: tuple[str, ...],
    reference: str,
    cls: str | None = None,
    w: float = 0.0,
    ages: Mapping[str, int] | None = None,
) -> np.ndarray:
    """The steady-state gain of :func:`steady_state`."""
    return steady_state(model, sources, reference, cls, w, ages)[0]
