"""The fused estimator (``estimator: fused``, the controller's default): every healthy source, one filter.

Two layers, no ROS:

:class:`FusedCore`, the logic, for one vehicle (the node) or a batch of n (the offline Monte Carlo, which
so flies what the node flies), of small units:

    fusion.FusedFilter                     the Kalman filter over z, z', T, d and a bias per source
    innovation_monitor.InnovationMonitor   the gate and what a run of gated samples means (fault, model
                                           error, a sustained step with nothing to contradict it)
    disturbance_adaptation                 calm force model in still air, the fastest one while the
                                           innovations say a force acts that the filter does not follow
    fused_sources.SourceSelector           health, faults and the height reference: the requested source
                                           while healthy, else the first healthy one of ``source_priority``
                                           (a fallback: the reference moves, the estimate does not)
    fused_schedule.ForceScheduler          the force model of the healthy sources' class (fusion.py)
    flight.FlightController                trajectory, control law, flight phases
    _failsafe (here)                       no healthy source in flight: the law holds the altitude where they
                                           were lost on the dead-reckoned estimate for
                                           ``failsafe_dead_reckoning_s``, then the learnt hover command
                                           less ``failsafe_margin`` (a slow sink)

:class:`FusedEstimator`, the controller node's estimator: arrival checks per source (validation.py),
samples applied at the tick after their arrival with their age from the stamp (``now - stamp``; unstamped
samples use the source's configured latency), so latency is compensated in the filter; a sample older than
the filter's latency buffer (``max_measurement_age_s``, at most 10 s) is refused, counted as ``stale``.

``sensor_source`` names the height reference (PX4's EKF2_HGT_REF). A source is *healthy* while it delivers
within its timeout, is not faulted and its bias is known; a faulted source serves again after
``recovery_s``, its bias re-anchored at its first sample then. Take-off needs the reference's frame zero:
``frame_samples`` samples of it averaged on the ground.

Hold (:meth:`FusedEstimator.set_hold`, from the px4_bridge's PX4 state): while PX4 does not fly this
controller's commands (not engaged yet, a pilot's mode, PX4's failsafe) the samples are still fused, the
filter is predicted with the thrust flown when known (else the learnt hover command: PX4 holds the
vehicle), the reference waits at the estimate, the integrator and the flight phase stand still, and the
command is the thrust flown; on release the law starts from it through the command's roll-off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from altitude_lqg.core.errors import UserError
from altitude_lqg.estimation.common import SetpointMixin, TickClock
from altitude_lqg.estimation.disturbance_adaptation import AdaptationSettings, DisturbanceAdaptation
from altitude_lqg.estimation.fusion_filter import (
    BIAS,
    DEFAULT_BIAS_RW,
    DEFAULT_POSITION_WEIGHT,
    DEFAULT_SCHEDULE,
    SCHEDULE_CLASSES,
    ForceModel,
    FusedFilter,
    FusionModel,
    FusionNoise,
    SourceNoise,
    V,
    Z,
)
from altitude_lqg.estimation.innovation_monitor import (
    FAULT,
    FRAME_RESET,
    MODEL_ERROR,
    InnovationMonitor,
    MonitorSettings,
)
from altitude_lqg.estimation.validation import SampleValidator
from altitude_lqg.estimators.fused_readout import FusedReadout
from altitude_lqg.estimators.fused_schedule import CLASS_SOURCE as CLASS_SOURCE
from altitude_lqg.estimators.fused_schedule import ForceScheduler
from altitude_lqg.estimators.fused_sources import NONE, SourceSelector, _idx
from altitude_lqg.estimators.ltr import EstimatorConfig, TickInfo, check_source
from altitude_lqg.flight.controller import LANDED, PHASES, FlightController, FlightLimits
from altitude_lqg.flight.trajectory import TrajectoryLimits
from altitude_lqg.plant.sensors import SOURCES
from altitude_lqg.synthesis.design import DigitalGains, with_position_weight

MAX_ABS_VERTICAL_SPEED_MPS = 100.0  # a reported vertical velocity beyond this is absurd (out_of_range)
DEFAULT_LATENCY_S = {"pressure": 0.0, "gps": 0.1, "slam": 0.03, "px4": 0.0}
_TRUE = np.ones(1, dtype=bool)


@dataclass(frozen=True)
class FusedSettings:
    """What the fused estimator adds to :class:`~altitude_lqg.estimators.ltr.EstimatorConfig`."""

    thrust_noise_n: float = FusionNoise.thrust_noise_n
    drag_uncertainty_n_s_per_m: float = FusionNoise.drag_uncertainty_n_s_per_m
    schedule: dict[str, ForceModel] = field(default_factory=lambda: dict(DEFAULT_SCHEDULE))
    position_weight: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_POSITION_WEIGHT))
    adaptation: AdaptationSettings = field(default_factory=AdaptationSettings)
    bias_rw_m_per_sqrt_s: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_BIAS_RW))
    latency_s: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_LATENCY_S))
    trajectory: TrajectoryLimits = field(default_factory=TrajectoryLimits)
    flight: FlightLimits = field(default_factory=FlightLimits)
    frame_samples: int = 10
    initial_altitude_m: float = 0.0
    height_reset_s: float = MonitorSettings.height_reset_s

    def __post_init__(self) -> None:
        for name in SOURCES:
            for table in ("bias_rw_m_per_sqrt_s", "latency_s"):
                v = getattr(self, table).get(name)
                if v is None or not (math.isfinite(v) and v >= 0):
                    raise UserError(f"{name}.{table} must be >= 0, got {v!r}")
        if self.frame_samples < 1:
            raise UserError(f"frame_samples must be >= 1, got {self.frame_samples}")
        if not (math.isfinite(self.initial_altitude_m) and self.initial_altitude_m >= 0):
            raise UserError(f"initial_altitude_m must be >= 0, got {self.initial_altitude_m!r}")
        if set(self.schedule) != set(SCHEDULE_CLASSES) or set(self.position_weight) != set(SCHEDULE_CLASSES):
            raise UserError(f"the force schedule and position weights must name exactly {', '.join(SCHEDULE_CLASSES)}")
        for name, q in self.position_weight.items():
            if not (math.isfinite(q) and q >= 0):
                raise UserError(f"{name}_position_weight must be >= 0 (0: the gains' own), got {q!r}")

    def class_gains(self, gains: DigitalGains) -> dict[str, DigitalGains]:
        """The gains each schedule class flies: ``gains`` with the LQR redone at the class's position weight
        (the plant, the other weights and the rate kept; 0: ``gains`` as they are)."""
        out = {}
        for cls in SCHEDULE_CLASSES:
            q = self.position_weight[cls]
            out[cls] = with_position_weight(gains, q)
        return out

    def noise(self, config: EstimatorConfig) -> FusionNoise:
        return FusionNoise(
            thrust_noise_n=self.thrust_noise_n,
            drag_uncertainty_n_s_per_m=self.drag_uncertainty_n_s_per_m,
            schedule=dict(self.schedule),
            sources={
                s: SourceNoise(
                    config.sources[s].spec.noise_std_m,
                    config.sources[s].spec.rate_hz,
                    self.bias_rw_m_per_sqrt_s[s],
                    config.sources[s].spec.velocity_noise_std_mps,
                )
                for s in SOURCES
            },
        )

    def monitor(self, config: EstimatorConfig) -> MonitorSettings:
        return MonitorSettings(
            gate_sigma=config.gate_sigma,
            gate_max_consecutive=config.gate_max_consecutive,
            height_reset_s=self.height_reset_s,
        )


def trajectory_limits(fused: FusedSettings, config: EstimatorConfig) -> TrajectoryLimits:
    """The trajectory's limits: ``fused.trajectory`` with ``config.max_climb_rate_mps`` as its climb rate (0:
    the trajectory's own, 1.5 m/s by default; the LTR estimator reads 0 as no limit on the setpoint)."""
    climb = config.max_climb_rate_mps
    return fused.trajectory if climb <= 0 else replace(fused.trajectory, climb_rate_mps=climb)


class FusedCore:
    """The fused estimator's logic for one vehicle (``n`` None) or a batch of n (arrays of shape (n,)).

    Per tick: :meth:`arrived` for each source that delivered, :meth:`apply` (and :meth:`apply_velocity`) for
    each sample, then :meth:`step`. Counters are per vehicle (arrays (n,) or (sources, n))."""

    def __init__(
        self,
        gains: DigitalGains,
        config: EstimatorConfig,
        fused: FusedSettings,
        n: int | None = None,
        events: list[str] | None = None,
    ) -> None:
        self.gains = gains
        self.config = config
        self.fused = fused
        self.n = n
        self._n = nn = 1 if n is None else int(n)
        self.events = events if events is not None else []
        self.model = FusionModel(gains.plant, gains.dt, fused.noise(config), config.max_measurement_age_s)
        self.requested = check_source(config.sensor_source)
        self.filter = FusedFilter(self.model, self.requested, n)
        self.flight = FlightController(
            gains, self.filter, trajectory_limits(fused, config), fused.flight, config.u_min, config.u_max
        )
        cg = fused.class_gains(gains)
        self.flight.set_class_gains([cg[c].kd for c in SCHEDULE_CLASSES])
        self.monitor = InnovationMonitor(fused.monitor(config), nn)
        self.adaptation = DisturbanceAdaptation(fused.adaptation, nn)
        self.last_arrival = dict.fromkeys(SOURCES, -math.inf)
        self.timeout_s = {s: config.sources[s].timeout_s for s in SOURCES}
        shape = (len(SOURCES), nn)
        self.faulted_until = np.full(shape, -math.inf)
        self.faults = np.zeros(shape, dtype=int)
        self.ground_samples = np.zeros(shape, dtype=int)
        self.applied = np.zeros(shape, dtype=int)
        self.since_anchor = np.zeros(shape, dtype=int)  # samples fused since the bias was (re-)anchored
        self.reanchoring = np.zeros(shape, dtype=bool)  # faulted in flight, not yet fit to be the reference
        self.velocity_applied = np.zeros(shape, dtype=int)
        self.velocity_gated = np.zeros(shape, dtype=int)
        self.active = np.full(nn, _idx(self.requested))
        self.seen = np.zeros(nn, dtype=bool)  # any sample applied yet (an airborne start waits for one)
        self.fs_since = np.full(nn, math.nan)
        self.z_hold = np.zeros(nn)  # the altitude estimate when every source was lost (the failsafe holds it)
        self.fallbacks = np.zeros(nn, dtype=int)
        self.switches = np.zeros(nn, dtype=int)
        self.failsafe_entries = np.zeros(nn, dtype=int)
        self.model_resets = np.zeros(nn, dtype=int)
        self.frame_resets = np.zeros(nn, dtype=int)
        self.frame_std = np.full(nn, math.nan)  # the frame zero's std at lift-off
        self._fast_floor: dict[str, tuple[float, float]] = {}
        self._sampled = False  # a sample was applied this tick (the adaptation's level is updated then)
        self._last_adapt_s = -math.inf
        self.failsafe = np.zeros(nn, dtype=bool)
        # the health, the reference and the schedule change only at an arrival after a timeout, a new bias,
        # a fault or its recovery: computed again then, not every tick
        self._dirty = True
        self._fresh_key: tuple[bool, ...] = ()
        self._next_recovery = math.inf
        self._healthy = np.zeros(shape, dtype=bool)
        self._cls = np.full(nn, 1)
        self._unselected = True  # the health changed since the reference was last selected
        # the logic's parts: the sources' health and the height reference, the force model's schedule
        self.sources = SourceSelector(self)
        self.forces = ForceScheduler(self)
        if fused.initial_altitude_m > 0:
            self.flight.start_airborne(fused.initial_altitude_m)

    # -- helpers ---------------------------------------------------------------------------------

    def _mask(self, present: np.ndarray | bool | None) -> np.ndarray:
        if present is None:
            return np.ones(self._n, dtype=bool)
        return np.broadcast_to(np.asarray(present, dtype=bool), (self._n,))

    def _vec(self, v: float | np.ndarray) -> np.ndarray:
        if type(v) is np.ndarray and v.shape == (self._n,):
            return v
        return np.full(self._n, v, dtype=float)

    @property
    def phase(self) -> np.ndarray:
        ph = self.flight.phase
        return ph if type(ph) is np.ndarray else np.array([ph])

    def fresh(self, source: str, now_s: float) -> bool:
        return self.sources.fresh(source, now_s)

    def healthy(self, now_s: float) -> np.ndarray:
        """(sources, n): delivering within its timeout, not faulted, its bias known (SourceSelector)."""
        return self.sources.healthy(now_s)

    def arrived(self, source: str, now_s: float) -> None:
        self.last_arrival[source] = now_s

    def request(self, source: str) -> None:
        self.requested = check_source(source)
        self._dirty = True

    # -- samples ---------------------------------------------------------------------------------

    def apply(
        self,
        source: str,
        y: float | np.ndarray,
        age_ticks: int,
        now_s: float,
        r_m2: float | np.ndarray | None = None,
        present: np.ndarray | bool | None = None,
    ) -> None:
        """One sample of ``source`` (per vehicle: ``y``, the ``present`` vehicles) ``age_ticks`` old."""
        k = _idx(source)
        f = self.filter
        sel = self._mask(present) & (now_s >= self.faulted_until[k])
        if not sel.any():
            return
        self.seen |= sel
        self._sampled = True
        landed = self.phase == LANDED
        new = sel & ~f.bias_known[:, k]
        if new.any():
            self._dirty = True
            f.initialise_bias(source, y, age_ticks, new, r_m2)
            self.since_anchor[k] = np.where(new, 0, self.since_anchor[k])
            self.ground_samples[k] = np.where(new, landed.astype(int), self.ground_samples[k])
            self.monitor.reset(source, new)
        judged = sel & ~new
        if not judged.any():
            return
        r = self.model.r[source] if r_m2 is None else r_m2
        e, std, h = f._innovation_at(y, age_ticks, 0, r, BIAS[source])
        ref_k = f.ref - BIAS[SOURCES[0]]
        streaking = self.monitor.streak[ref_k, np.arange(self._n)] > 0
        flying = ~f.landed_mask
        v = self.monitor.judge(source, e, std, now_s, f.ref == BIAS[source], flying, judged, streaking)
        model = v.action == MODEL_ERROR
        reset = v.action == FRAME_RESET
        if model.any():
            f.open_motion_uncertainty(v.mean_m, v.window_s, model)
            self.model_resets += model
            self._event(model, f"{source}: a gated run that every source sees is model error: z, z' and d opened")
        if reset.any():
            f.shift_bias(source, v.mean_m, reset)
            self.frame_resets += reset
            self._event(reset, f"{source}: stepped and rejected for {self.fused.height_reset_s:g} s with nothing to"
                        " contradict it: the frame is re-anchored to it (no estimate moves)")
        if model.any() or reset.any():
            e, std, h = f._innovation_at(y, age_ticks, 0, r, BIAS[source])
        accept = judged & ((v.action == 0) | model | reset)
        f.update(e, std, h, accept)
        self.adaptation.observe(e, std, accept & flying, now_s)
        self.applied[k] += accept
        self.since_anchor[k] += accept
        settled = accept & self.reanchoring[k] & (self.since_anchor[k] >= self.config.min_switch_samples)
        if settled.any():
            self.reanchoring[k] &= ~settled
            self._dirty = True  # eligible as the height reference from now on
        self.ground_samples[k] += accept & landed
        fault = judged & (v.action == FAULT)
        if fault.any():
            self.sources.fault(source, fault, now_s)
        if landed.any():
            ref = accept & landed & (f.ref == BIAS[source])
            if ref.any():
                self.frame_std = np.where(ref, self._vec(f.frame_std_m()), self.frame_std)

    def apply_velocity(
        self, source: str, v: float | np.ndarray, age_ticks: int, now_s: float, present: np.ndarray | bool | None = None
    ) -> None:
        """A vertical-velocity sample of ``source`` [m/s], fused only beside its healthy altitude."""
        k = _idx(source)
        self.sources.health_now(now_s)
        sel = self._mask(present) & self._healthy[k]
        if not sel.any():
            return
        f = self.filter
        e, std, h = f._innovation_at(v, age_ticks, 1, self.model.r_velocity[source])
        ok = sel & (np.abs(e) <= self.config.gate_sigma * std)
        self.velocity_gated[k] += sel & ~ok
        f.update(e, std, h, ok)
        self.velocity_applied[k] += ok

    def _event(self, mask: np.ndarray, text: str) -> None:
        if self.n is None and mask.any():
            self.events.append(text)

    # -- the tick --------------------------------------------------------------------------------

    def step(
        self,
        now_s: float,
        setpoint_m: float | np.ndarray,
        extra_periods: int = 0,
        held: bool = False,
        held_u: float | None = None,
    ) -> np.ndarray:
        """Select, schedule, control: the command of every vehicle (finite, within [u_min, u_max]).

        ``extra_periods``: design periods before this one that were not ticked (a late tick: the plant held
        the last command meanwhile). ``held``: PX4 flies, not these commands (:meth:`FusedEstimator.set_hold`;
        one vehicle), with the thrust fraction ``held_u`` when known."""
        f, fl = self.filter, self.flight
        for _ in range(extra_periods):
            f.predict(fl.filter_input(fl.u))
        self.sources.health_now(now_s)
        changed, self._unselected = self._unselected, False
        if changed:
            self.sources.select(now_s, self._healthy)
        self.forces.schedule(self._healthy, now_s, changed)
        if held:
            return self._step_held(held_u)
        phase = self.phase
        none = self.active == NONE
        u_over = None
        hold = None
        if none.any():
            flying = phase != LANDED
            fs = none & flying & self.seen
            waiting = none & flying & ~self.seen  # a start in the air before its first sample
            new = fs & np.isnan(self.fs_since)
            if new.any():
                self.fs_since = np.where(new, now_s, self.fs_since)
                self.z_hold = np.where(new, f.x[:, 0], self.z_hold)
            self.fs_since = np.where(fs, self.fs_since, math.nan)
            reckoning = fs & (now_s - self.fs_since < self.config.failsafe_dead_reckoning_s)
            hold = reckoning if reckoning.any() else None
            override = (fs & ~reckoning) | waiting
            if override.any():
                u_over = self._failsafe(waiting)
            self.failsafe = fs
        else:
            override = none
            if self.failsafe.any():
                self.fs_since[:] = math.nan
                self.failsafe = none
        ready = self.sources.can_take_off() if (phase == LANDED).any() else _TRUE
        if self.n is None:
            sp = float(setpoint_m) if ready[0] else 0.0
            if hold is not None:
                sp = float(self.z_hold[0])
            u = fl.tick(sp, bool(override[0]), None if u_over is None else float(u_over[0]))
        else:
            uniform = np.ndim(setpoint_m) == 0 and ready.all() and hold is None  # the batch's shared trajectory
            sp = float(setpoint_m) if uniform else np.where(ready, self._vec(setpoint_m), 0.0)
            if hold is not None:
                sp = np.where(hold, self.z_hold, sp)
            u = fl.tick(sp, override if override.any() else None, u_over)
        u = np.broadcast_to(np.asarray(u, dtype=float), (self._n,))
        bad = ~np.isfinite(u) | ~np.isfinite(f.x[:, 0])
        if bad.any():  # cannot happen with finite inputs
            u = np.where(bad, min(max(self.gains.u_trim - self.config.failsafe_margin, self.config.u_min),
                                  self.config.u_max), u)
            self._event(bad, "non-finite estimate: failsafe command")
        return u

    def _step_held(self, applied_u: float | None) -> np.ndarray:
        """A tick while PX4 flies: the command is the thrust flown (idle on the ground), the filter predicted
        with it, the reference at the estimate (no step on release), x_I and the phase as they are."""
        if self.n is not None:
            raise ValueError("a hold is one vehicle's (the node's), not a batch's")
        f, fl = self.filter, self.flight
        lo, hi = fl.flight_bounds()
        if fl.phase == LANDED:
            u = min(max(fl.limits.idle_thrust, self.config.u_min), self.config.u_max)
        else:
            u = min(max(float(fl.hover_command()) if applied_u is None else applied_u, lo), hi)
            fl.traj.reset(float(f.z))
        fl.u = fl.u_cmd = fl.u_roll = u  # the roll-off starts from it on release
        f.predict(fl.filter_input(u if applied_u is None else applied_u))
        return np.array([u])

    def _failsafe(self, waiting: np.ndarray) -> np.ndarray:
        """The command after the dead-reckoning: the learnt hover command minus ``failsafe_margin`` (a slow
        sink; the filter keeps predicting); before the first sample of a start in the air: the learnt hover
        command."""
        hover = self._vec(self.flight.hover_command())
        u = np.where(waiting, hover, hover - self.config.failsafe_margin)
        lo, hi = self.flight.flight_bounds()
        return np.clip(u, lo, hi)

    # -- read-out --------------------------------------------------------------------------------

    def counts(self) -> dict[str, np.ndarray]:
        """Per vehicle (sources summed): gated samples, faults, model resets, frame resets, fallbacks."""
        mon = self.monitor.counts
        return {
            "gated": mon["gated"].sum(axis=0) + mon["fault"].sum(axis=0),
            "faults": self.faults.sum(axis=0),
            "model_resets": self.model_resets.copy(),
            "frame_resets": self.frame_resets.copy(),
            "fallbacks": self.fallbacks.copy(),
            "failsafe_entries": self.failsafe_entries.copy(),
            "adaptation_rises": self.adaptation.rises.copy(),
        }


class FusedEstimator(SetpointMixin):
    """The node's fused estimator: same interface as :class:`~altitude_lqg.estimators.ltr.AltitudeEstimator` (the
    node drives either), over a one-vehicle :class:`FusedCore`."""

    kind = "fused"

    def __init__(self, gains: DigitalGains, config: EstimatorConfig | None = None, fused: FusedSettings | None = None):
        self.gains = gains
        self.config = config or EstimatorConfig()
        self.fused = fused or FusedSettings()
        cfg = self.config
        self.events: list[str] = []
        self.core = FusedCore(gains, cfg, self.fused, None, self.events)
        self.valid = {s: SampleValidator(cfg.sources[s].timeout_s, cfg.sources[s].freeze_samples) for s in SOURCES}
        self._pending: list[tuple[str, float, float, float | None]] = []  # source, altitude, stamp, std
        # a source's reported vertical velocity (GPS): checked on arrival like its altitude, fused after it
        self.velocity_valid = {s: SampleValidator(cfg.sources[s].timeout_s) for s in SOURCES}
        self._pending_v: list[tuple[str, float, float]] = []
        self._setpoint_m = min(max(0.0, cfg.min_altitude_m), cfg.max_altitude_m)
        self._start: float | None = None
        self.u = float(self.core.flight.u)
        self.info = TickInfo(u=self.u, r_m=0.0, failsafe=False)
        self.clock = TickClock(gains.dt, self.events)
        self.ticks = 0
        self.setpoints_rejected = 0
        self.setpoints_clamped = 0
        self.held = False  # PX4 does not fly the commands (set_hold)
        self._hold_u: float | None = None
        self.holds = 0
        self.readout = FusedReadout(self)  # the diagnostics
        if self.fused.initial_altitude_m > 0:
            # hovering there until a setpoint arrives (a setpoint of 0 would land it)
            self._setpoint_m = min(max(self.fused.initial_altitude_m, cfg.min_altitude_m), cfg.max_altitude_m)

    @property
    def filter(self) -> FusedFilter:
        return self.core.filter

    @property
    def flight(self) -> FlightController:
        return self.core.flight

    @property
    def model(self) -> FusionModel:
        return self.core.model

    @property
    def requested(self) -> str:
        return self.core.requested

    @property
    def active(self) -> str | None:
        a = int(self.core.active[0])
        return None if a == NONE else SOURCES[a]

    # -- configuration -------------------------------------------------------------------------

    def request_source(self, name: str) -> None:
        self.core.request(name)
        self.config = self.config.with_(sensor_source=self.core.requested)

    def reconfigure(self, config: EstimatorConfig) -> list[str]:
        """Apply a new configuration in flight, only what changed; returns the changed names.

        A new ``sensor_source`` moves the height reference (bumpless); timeouts and freeze detection take
        effect at once; a source's noise or rate rebuilds the filter's model, keeping its state; a new
        ``max_climb_rate_mps`` is the trajectory's climb limit from the next tick (:func:`trajectory_limits`).
        The LTR estimator's own settings (``params``: ``estimators``) change nothing here; the node refuses
        them.
        ``u_min`` / ``u_max`` shape the controller built at start-up and cannot change (UserError)."""
        old = self.config
        fixed = [k for k in ("u_min", "u_max") if getattr(config, k) != getattr(old, k)]
        if fixed:
            raise UserError(f"{', '.join(fixed)} cannot change in flight")
        changed = [f for f in config.__dataclass_fields__ if f != "sources" and getattr(config, f) != getattr(old, f)]
        model_changed = False
        core = self.core
        for name in SOURCES:
            new, before = config.sources[name], old.sources[name]
            if new == before:
                continue
            changed.append(name)
            self.valid[name].timeout_s = new.timeout_s
            self.valid[name].freeze_samples = new.freeze_samples
            core.timeout_s[name] = new.timeout_s
            model_changed |= (new.spec.noise_std_m, new.spec.rate_hz) != (before.spec.noise_std_m, before.spec.rate_hz)
        model_changed |= config.max_measurement_age_s != old.max_measurement_age_s
        self.config = config
        core.config = config
        if model_changed:
            core.model = FusionModel(self.gains.plant, self.gains.dt, self.fused.noise(config),
                                     config.max_measurement_age_s)
            core.filter.replace_model(core.model)
            core._fast_floor.clear()
        if config.gate_sigma != old.gate_sigma or config.gate_max_consecutive != old.gate_max_consecutive:
            core.monitor.settings = self.fused.monitor(config)
        if config.sensor_source != old.sensor_source:
            core.request(config.sensor_source)
        if config.source_priority != old.source_priority:
            core._dirty = True  # the reference is selected again at the next tick
        if config.max_climb_rate_mps != old.max_climb_rate_mps:
            core.flight.set_trajectory_limits(trajectory_limits(self.fused, config))
        self._setpoint_m = min(max(self._setpoint_m, config.min_altitude_m), config.max_altitude_m)
        return changed

    # -- inputs ----------------------------------------------------------------------------------

    def set_hold(self, held: bool, applied_u: float | None = None) -> None:
        """PX4 flies the vehicle, not these commands (``held``), with the thrust fraction ``applied_u``
        when known (None or NaN: not known; PX4 holds the vehicle on its hover thrust). Takes effect at
        the next tick; see the module docstring."""
        held = bool(held)
        if held != self.held:
            self.holds += held
            self.events.append(
                "PX4 does not fly the commands: holding (no integration, no phase change)"
                if held
                else "PX4 flies the commands again: control resumes from the thrust it flew"
            )
        self.held = held
        self._hold_u = float(applied_u) if applied_u is not None and math.isfinite(applied_u) else None

    def submit(
        self, source: str, value: float | str, stamp_s: float, now_s: float, std_m: float | None = None
    ) -> str | None:
        """A converted sample arriving at ``now_s`` (stamp 0: unstamped). None if queued, else the reason.

        ``std_m``: this sample's noise std (px4: PX4's epv), else the source's ``noise_std_m``."""
        cfg = self.config
        reason = self.valid[source].check(value, stamp_s, now_s, cfg.max_measurement_age_s, cfg.future_tolerance_s)
        if reason is None:
            if not self.filter.within_buffer(self._age_ticks(source, stamp_s, now_s)):
                return self.valid[source].reject("stale")  # older than the latency buffer: never fused as newer
            self._pending.append((source, float(value), float(stamp_s), std_m))
            self.core.arrived(source, now_s)
        return reason

    def fuses_velocity(self, source: str) -> bool:
        """Whether ``source``'s vertical velocity is fused (its ``velocity_noise_std_mps`` > 0)."""
        return self.filter.model.r_velocity[source] > 0

    def submit_velocity(self, source: str, value: float, stamp_s: float, now_s: float) -> str | None:
        """A vertical-velocity sample [m/s, up] of ``source`` arriving at ``now_s``: None if queued, else the
        counted reason (``<source>.velocity_rejected.<reason>``); a source whose velocity is not fused
        ignores it (``ignored``, uncounted)."""
        if not self.fuses_velocity(source):
            return "ignored"
        val = self.velocity_valid[source]
        if math.isfinite(value) and abs(value) > MAX_ABS_VERTICAL_SPEED_MPS:
            return val.reject("out_of_range")
        cfg = self.config
        reason = val.check(value, stamp_s, now_s, cfg.max_measurement_age_s, cfg.future_tolerance_s)
        if reason is None:
            if not self.filter.within_buffer(self._age_ticks(source, stamp_s, now_s)):
                return val.reject("stale")
            self._pending_v.append((source, float(value), float(stamp_s)))
        return reason

    def check_reconfigure(self, config: EstimatorConfig) -> None:
        """Nothing to check beyond the configuration's own rules: :meth:`reconfigure` applies every valid one."""

    def _age_ticks(self, source: str, stamp_s: float, now_s: float) -> int:
        """A sample's age in ticks from its stamp (0: unstamped, the source's assumed latency)."""
        age_s = now_s - stamp_s if stamp_s > 0 else self.fused.latency_s[source]
        return round(max(age_s, 0.0) / self.gains.dt)

    # -- the tick --------------------------------------------------------------------------------

    def tick(self, now_s: float) -> float:
        """Fuse what arrived, select the reference, control; the command is finite and in [u_min, u_max]."""
        core = self.core
        if self._start is None:
            self._start = now_s
            if core.last_arrival[self.requested] == -math.inf:
                core.arrived(self.requested, now_s)  # start-up grace: the requested source's timeout counts from here
        periods = self.clock.periods(now_s)
        self.ticks += 1
        pending, self._pending = self._pending, []
        for source, y, stamp, std_m in pending:
            core.apply(source, y, self._age_ticks(source, stamp, now_s), now_s, None if std_m is None else std_m**2)
        pending_v, self._pending_v = self._pending_v, []
        for source, v, stamp in pending_v:
            core.apply_velocity(source, v, self._age_ticks(source, stamp, now_s), now_s)
        u = float(core.step(now_s, self._setpoint_m, periods - 1, self.held, self._hold_u)[0])
        self.u = u
        self.info = TickInfo(
            u=u,
            r_m=float(self.flight.traj.r),
            failsafe=bool(core.failsafe[0]),
            saturated=self.flight.u_cmd != u,
        )
        return u

    # -- output ----------------------------------------------------------------------------------

    def diagnostics(self, now_s: float) -> dict[str, object]:
        """What the node publishes on /diagnostics (:meth:`status`)."""
        return self.status(now_s)

    def state(self) -> tuple[float, float, float, float]:
        """The estimate the node publishes (:meth:`state_vector`)."""
        return self.state_vector()

    def state_vector(self) -> tuple[float, float, float, float]:
        """(altitude [m], climb rate [m/s], thrust [N], integrator [m s]) for ``controller_state``."""
        f = self.filter
        thrust = float(f.thrust_dev_n) + self.gains.hover_thrust_n
        return float(f.z), float(f.v), thrust, float(self.flight.x_i)

    @property
    def phase(self) -> str:
        return PHASES[int(self.flight.phase)]

    @property
    def phase_index(self) -> int:
        return int(self.flight.phase)

    # counters that the diagnostics name as before (the LTR estimator's where they carry over)
    @property
    def fallbacks(self) -> int:
        return int(self.core.fallbacks[0])

    @property
    def switches(self) -> int:
        return int(self.core.switches[0])

    @property
    def failsafe_entries(self) -> int:
        return int(self.core.failsafe_entries[0])

    @property
    def model_resets(self) -> int:
        return int(self.core.model_resets[0])

    def status(self, now_s: float) -> dict[str, object]:
        """Everything the diagnostics report, as plain values (keys as the LTR estimator's where they carry over;
        FusedReadout)."""
        return self.readout.status(now_s)

    def rejected_total(self) -> int:
        gated = int(self.core.monitor.counts["gated"].sum() + self.core.monitor.counts["fault"].sum())
        return sum(sum(v.rejected.values()) for v in self.valid.values()) + gated

    def estimate_variances(self) -> tuple[float, float]:
        """(z [m^2], z' [(m/s)^2]): the variances of the altitude and climb rate in the filter's covariance P
        (0 on the ground, where the filter holds both at 0; growing while it dead-reckons)."""
        f = self.filter
        return float(f.state_std(Z)) ** 2, float(f.state_std(V)) ** 2
