"""The fused estimator for the controller node (``estimator: fused``): every healthy source, one filter.

The orchestrator of small units, no ROS:

    validation.SampleValidator  per source, at arrival (reasons counted)
    fusion.FusedFilter          the Kalman filter over z, z', T, d and a bias per source
    _Health (here)              per-source gate streak, faults, re-anchoring
    _select (here)              the height reference: the requested source while healthy, else the first
                                healthy one of ``source_priority`` (a fallback: the reference moves, the
                                estimate does not)
    flight.FlightController     trajectory, control law, flight phases
    _failsafe (here)            no healthy source in flight: dead-reckoning on the learnt trim

``sensor_source`` names the height reference (PX4's EKF2_HGT_REF). Samples are applied at the tick
after their arrival, with their age from the stamp (``now - stamp``; unstamped samples use the
source's configured latency), so latency is compensated in the filter. A source is *healthy* while it
delivers within its timeout, is not faulted and its bias is known; a sample whose innovation exceeds
``gate_sigma`` predicted standard deviations is rejected ('gated'), ``gate_max_consecutive`` in a row
fault the source: its bias is re-anchored at its next sample and it serves again after ``recovery_s``
(a SLAM jump re-anchors SLAM; a barometer step does the same for the barometer). The cross-check, for
the height reference (whose bias is the frame): a sample beyond the gate that no other healthy source
contradicts (with its latest frame-corrected altitude beyond the pair's gate), or that no other source
can check, is model error, not a sensor fault (a vehicle heavier than the design, before d has learnt
it: the estimate runs ahead of a vehicle still on the ground, and re-anchoring the height reference
there would move the frame by that error). Such a sample is applied with the filter's z, z' and d
uncertainty opened up (``model_resets``, :meth:`~altitude_lqg.fusion.FusedFilter.open_motion_uncertainty`).

Take-off needs the reference's frame zero: ``frame_samples`` samples of it averaged on the ground.

Hold (:meth:`FusedEstimator.set_hold`, from the px4_bridge's PX4 state): while PX4 does not fly this
controller's commands (not engaged yet, a pilot's mode, PX4's failsafe) the samples are still fused, the
filter is predicted with the thrust flown when known (else the learnt hover command: PX4 holds the
vehicle), the reference waits at the estimate, the integrator and the flight phase stand still, and the
command is the thrust flown; on release the law starts from it through the command's roll-off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from altitude_lqg.design import DigitalGains
from altitude_lqg.errors import UserError
from altitude_lqg.estimator import EstimatorConfig, TickInfo, check_source
from altitude_lqg.estimator_common import SetpointMixin, TickClock
from altitude_lqg.flight import LANDED, PHASES, FlightController, FlightLimits
from altitude_lqg.fusion import DEFAULT_BIAS_RW, FusedFilter, FusionModel, FusionNoise, SourceNoise
from altitude_lqg.sensors import SOURCES
from altitude_lqg.trajectory import TrajectoryLimits
from altitude_lqg.validation import REASONS, SampleValidator

FAILSAFE_BRAKE_TIME_S = 0.5
CROSS_CHECK_S = 0.5  # another source's altitude this recent confirms or contradicts a gated sample
MAX_ABS_VERTICAL_SPEED_MPS = 100.0  # a reported vertical velocity beyond this is absurd (out_of_range)
DEFAULT_LATENCY_S = {"pressure": 0.0, "gps": 0.1, "slam": 0.03, "px4": 0.0}


@dataclass(frozen=True)
class FusedSettings:
    """What the fused estimator adds to :class:`~altitude_lqg.estimator.EstimatorConfig`."""

    force_noise_n: float = FusionNoise.force_noise_n
    disturbance_rw_n: float = FusionNoise.disturbance_rw_n
    thrust_noise_n: float = FusionNoise.thrust_noise_n
    drag_uncertainty_n_s_per_m: float = FusionNoise.drag_uncertainty_n_s_per_m
    gps_only_disturbance_rw_n: float = FusionNoise.gps_only_disturbance_rw_n
    gps_only_force_noise_n: float = FusionNoise.gps_only_force_noise_n
    bias_rw_m_per_sqrt_s: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_BIAS_RW))
    latency_s: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_LATENCY_S))
    trajectory: TrajectoryLimits = field(default_factory=TrajectoryLimits)
    flight: FlightLimits = field(default_factory=FlightLimits)
    frame_samples: int = 10
    initial_altitude_m: float = 0.0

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

    def noise(self, config: EstimatorConfig) -> FusionNoise:
        return FusionNoise(
            force_noise_n=self.force_noise_n,
            disturbance_rw_n=self.disturbance_rw_n,
            thrust_noise_n=self.thrust_noise_n,
            drag_uncertainty_n_s_per_m=self.drag_uncertainty_n_s_per_m,
            gps_only_disturbance_rw_n=self.gps_only_disturbance_rw_n,
            gps_only_force_noise_n=self.gps_only_force_noise_n,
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


class _Health:
    """Gate streak, faults and ground samples of one source."""

    def __init__(self) -> None:
        self.gate_streak = 0
        self.faulted_until = -math.inf
        self.faults = 0
        self.ground_samples = 0
        self.applied = 0
        self.z_meas = math.nan  # latest frame-corrected altitude (y - bias) [m], gated or not
        self.z_meas_t = -math.inf


class FusedEstimator(SetpointMixin):
    """Same interface as :class:`~altitude_lqg.estimator.AltitudeEstimator` (the node drives either)."""

    kind = "fused"

    def __init__(self, gains: DigitalGains, config: EstimatorConfig | None = None, fused: FusedSettings | None = None):
        self.gains = gains
        self.config = config or EstimatorConfig()
        self.fused = fused or FusedSettings()
        cfg = self.config
        self.model = FusionModel(gains.plant, gains.dt, self.fused.noise(cfg))
        self.requested = check_source(cfg.sensor_source)
        self.filter = FusedFilter(self.model, self.requested)
        self.flight = FlightController(
            gains, self.filter, self.fused.trajectory, self.fused.flight, cfg.u_min, cfg.u_max
        )
        self.valid = {s: SampleValidator(cfg.sources[s].timeout_s, cfg.sources[s].freeze_samples) for s in SOURCES}
        self.health = {s: _Health() for s in SOURCES}
        self.active: str | None = self.requested
        self._pending: list[tuple[str, float, float, float | None]] = []  # source, altitude, stamp, std
        # a source's reported vertical velocity (GPS): checked on arrival like its altitude, fused after it
        self.velocity_valid = {s: SampleValidator(cfg.sources[s].timeout_s) for s in SOURCES}
        self.velocity_applied = dict.fromkeys(SOURCES, 0)
        self._pending_v: list[tuple[str, float, float]] = []
        self._setpoint_m = min(max(0.0, cfg.min_altitude_m), cfg.max_altitude_m)
        self._start: float | None = None
        self._frame_std_m = math.nan
        self._seen_sample = False  # any source's sample applied yet (an airborne start waits for one)
        self._fs_since: float | None = None
        self._k_brake = gains.plant.m / (gains.thrust_max_n * FAILSAFE_BRAKE_TIME_S)
        self.u = self.flight.u
        self.info = TickInfo(u=self.u, r_m=0.0, failsafe=False)
        self.events: list[str] = []
        self.clock = TickClock(gains.dt, self.events)
        self.ticks = 0
        self.fallbacks = 0
        self.switches = 0
        self.model_resets = 0  # gated samples taken as model error (see the module docstring)
        self.failsafe_entries = 0
        self.setpoints_rejected = 0
        self.setpoints_clamped = 0
        self.held = False  # PX4 does not fly the commands (set_hold)
        self._hold_u: float | None = None
        self.holds = 0
        if self.fused.initial_altitude_m > 0:
            self.flight.start_airborne(self.fused.initial_altitude_m)
            # hovering there until a setpoint arrives (a setpoint of 0 would land it)
            self._setpoint_m = min(max(self.fused.initial_altitude_m, cfg.min_altitude_m), cfg.max_altitude_m)

    # -- configuration -------------------------------------------------------------------------

    def request_source(self, name: str) -> None:
        self.requested = check_source(name)
        self.config = self.config.with_(sensor_source=self.requested)

    def reconfigure(self, config: EstimatorConfig) -> list[str]:
        """Apply a new configuration in flight, only what changed; returns the changed names.

        A new ``sensor_source`` moves the height reference (bumpless); timeouts and freeze detection take
        effect at once; a source's noise or rate rebuilds the filter's model, keeping its state.
        ``u_min`` / ``u_max`` shape the controller built at start-up and cannot change (UserError)."""
        old = self.config
        fixed = [k for k in ("u_min", "u_max") if getattr(config, k) != getattr(old, k)]
        if fixed:
            raise UserError(f"{', '.join(fixed)} cannot change in flight")
        changed = [f for f in config.__dataclass_fields__ if f != "sources" and getattr(config, f) != getattr(old, f)]
        model_changed = False
        for name in SOURCES:
            new, before = config.sources[name], old.sources[name]
            if new == before:
                continue
            changed.append(name)
            self.valid[name].timeout_s = new.timeout_s
            self.valid[name].freeze_samples = new.freeze_samples
            model_changed |= (new.spec.noise_std_m, new.spec.rate_hz) != (before.spec.noise_std_m, before.spec.rate_hz)
        self.config = config
        if model_changed:
            self.model = FusionModel(self.gains.plant, self.gains.dt, self.fused.noise(config))
            self.filter.replace_model(self.model)
        if config.sensor_source != old.sensor_source:
            self.requested = check_source(config.sensor_source)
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
            self._pending.append((source, float(value), float(stamp_s), std_m))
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
            self._pending_v.append((source, float(value), float(stamp_s)))
        return reason

    # -- the tick --------------------------------------------------------------------------------

    def tick(self, now_s: float) -> float:
        """Fuse what arrived, select the reference, control; the command is finite and in [u_min, u_max]."""
        if self._start is None:
            self._start = now_s
            req = self.valid[self.requested]
            if req.last_arrival == -math.inf:
                req.last_arrival = now_s  # start-up grace: the requested source's timeout counts from here
        periods = self.clock.periods(now_s)
        for _ in range(periods - 1):  # a late tick: the plant held the last command meanwhile
            self.filter.predict(self.flight.filter_input(self.u))
        self.ticks += 1
        pending, self._pending = self._pending, []
        for source, y, stamp, std_m in pending:
            self._apply(source, y, stamp, now_s, std_m)
        pending_v, self._pending_v = self._pending_v, []
        for source, v, stamp in pending_v:
            self._apply_velocity(source, v, stamp, now_s)
        self._select(now_s)
        self.filter.set_gps_only(not any(self._healthy(s, now_s) for s in SOURCES if s != "gps"))
        if self.held:
            u = self._tick_held()
        elif self.active is None and self.flight.phase != LANDED:
            # nothing lost before the first sample of a start in the air: hold the state and the hover
            # command (dead-reckoning a descent would move the frame the first sample then anchors)
            u = self._failsafe(now_s) if self._seen_sample else self._await_first_sample()
        else:
            self._fs_since = None
            setpoint = self._setpoint_m if self._can_take_off() else 0.0
            u = float(self.flight.tick(setpoint))
        if not math.isfinite(u) or not math.isfinite(float(self.filter.z)):
            u = self._clip(self.gains.u_trim - self.config.failsafe_margin)  # cannot happen with finite inputs
            self.events.append("non-finite estimate: failsafe command")
        self.u = u
        self.info = TickInfo(
            u=u,
            r_m=float(self.flight.traj.r),
            failsafe=self.active is None and self._seen_sample,
            saturated=self.flight.u_cmd != u,
        )
        return u

    def _tick_held(self) -> float:
        """A tick while PX4 flies (set_hold): the command is the thrust flown (idle on the ground), the
        filter predicted with it, the reference at the estimate, x_I and the phase as they are."""
        fl = self.flight
        lo, hi = fl.flight_bounds()
        if fl.phase == LANDED:
            u = min(max(fl.limits.idle_thrust, self.config.u_min), self.config.u_max)
        else:
            u = min(max(float(fl.hover_command()) if self._hold_u is None else self._hold_u, lo), hi)
            fl.traj.reset(float(self.filter.z))  # no step of the reference on release
        fl.u = fl.u_cmd = fl.u_roll = u  # the roll-off starts from it on release
        self.filter.predict(fl.filter_input(u if self._hold_u is None else self._hold_u))
        return u

    def _can_take_off(self) -> bool:
        ref = self.active
        if ref is None:
            return False
        if self.flight.phase != LANDED:
            return True
        return self.filter.bias_known[ref] and self.health[ref].ground_samples >= self.fused.frame_samples

    def _apply(self, source: str, y: float, stamp_s: float, now_s: float, std_m: float | None = None) -> None:
        h = self.health[source]
        f = self.filter
        if now_s < h.faulted_until:
            return
        self._seen_sample = True
        age = self._age_ticks(source, stamp_s, now_s)
        landed = self.flight.phase == LANDED
        if not f.bias_known[source]:
            f.initialise_bias(source, y, age)
            h.ground_samples = 1 if landed else 0
            return
        r_m2 = None if std_m is None else std_m * std_m
        e, std, row = f.innovation(source, y, age, r_m2)
        z_meas = y - float(f.bias_m(source))
        beyond = abs(float(e)) > self.config.gate_sigma * std
        # only the reference: re-anchoring another source on a gate streak is harmless (the frame is the
        # reference's), re-anchoring the reference moves the frame by the model's error
        if beyond and not landed and source == f.reference:
            others = [(self.health[s], f.model.r[s]) for s in SOURCES if s != source and self._healthy(s, now_s)]
            confirmed = not _contradicted(others, z_meas, f.model.r[source], self.config.gate_sigma, now_s)
        else:
            confirmed = False
        h.z_meas, h.z_meas_t = z_meas, now_s
        if confirmed:
            self.model_resets += 1
            f.open_motion_uncertainty(float(e))
            e, std, row = f.innovation(source, y, age, r_m2)
        elif beyond:
            self.valid[source].reject("gated")
            h.gate_streak += 1
            if h.gate_streak >= self.config.gate_max_consecutive:
                self._fault(source, now_s)
            return
        h.gate_streak = 0
        f.update(e, std, row)
        h.applied += 1
        if landed:
            h.ground_samples += 1
            if source == f.reference:
                self._frame_std_m = f.frame_std_m()

    def _age_ticks(self, source: str, stamp_s: float, now_s: float) -> int:
        """A sample's age in ticks from its stamp (0: unstamped, the source's assumed latency)."""
        age_s = now_s - stamp_s if stamp_s > 0 else self.fused.latency_s[source]
        return round(max(age_s, 0.0) / self.gains.dt)

    def _apply_velocity(self, source: str, v: float, stamp_s: float, now_s: float) -> None:
        # only beside its fused altitude: a faulted, stale or re-anchoring source's velocity is not trusted
        if not self._healthy(source, now_s):
            return
        f = self.filter
        e, std, row = f.velocity_innovation(source, v, self._age_ticks(source, stamp_s, now_s))
        if abs(float(e)) > self.config.gate_sigma * std:
            self.velocity_valid[source].reject("gated")
            return
        f.update(e, std, row)
        self.velocity_applied[source] += 1

    def _fault(self, source: str, now_s: float) -> None:
        h = self.health[source]
        h.faults += 1
        h.gate_streak = 0
        h.faulted_until = now_s + self.config.recovery_s
        self.filter.forget_bias(source)  # re-anchored at its first sample after recovery
        self.events.append(
            f"{source}: {self.config.gate_max_consecutive} gated samples in a row, source faulted and re-anchored"
        )

    def _healthy(self, source: str, now_s: float) -> bool:
        return (
            self.valid[source].fresh(now_s)
            and now_s >= self.health[source].faulted_until
            and self.filter.bias_known[source]
        )

    def _select(self, now_s: float) -> None:
        cfg = self.config
        if self._healthy(self.requested, now_s):
            target: str | None = self.requested
        elif self.active is not None and self._healthy(self.active, now_s):
            target = self.active
        else:
            target = next((s for s in cfg.source_priority if self._healthy(s, now_s)), None)
        if target == self.active:
            return
        old, self.active = self.active, target
        if target is None:
            if self.flight.phase != LANDED and self._seen_sample:
                self.failsafe_entries += 1
                self.events.append(f"no altitude source left (last: {old}): failsafe, braking to a slow descent")
            return
        self.filter.set_reference(target)
        if old is not None:
            self.switches += 1
        if target != self.requested:
            self.fallbacks += 1
        self.events.append(
            f"height reference {old or 'none'} -> {target}"
            + ("" if target == self.requested else f" (fallback; {self.requested} unavailable)")
        )

    def _failsafe(self, now_s: float) -> float:
        """No healthy source in flight: brake to a slow descent on the dead-reckoned climb rate, then hold
        the learnt hover command minus ``failsafe_margin``; the filter keeps predicting."""
        cfg, f = self.config, self.filter
        if self._fs_since is None:
            self._fs_since = now_s
        hover = float(self.flight.hover_command())
        if now_s - self._fs_since < cfg.failsafe_dead_reckoning_s:
            u = hover - self._k_brake * (float(f.v) + cfg.failsafe_descent_mps)
        else:
            u = hover - cfg.failsafe_margin
        lo, hi = self.flight.flight_bounds()
        u = min(max(u, lo), hi)
        f.predict(self.flight.filter_input(u))
        return u

    def _await_first_sample(self) -> float:
        """A start in the air before any sample: the learnt hover command, the filter held where it started."""
        lo, hi = self.flight.flight_bounds()
        return min(max(float(self.flight.hover_command()), lo), hi)

    def _clip(self, u: float) -> float:
        return min(max(u, self.config.u_min), self.config.u_max)

    # -- output ----------------------------------------------------------------------------------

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

    def status(self, now_s: float) -> dict[str, object]:
        """Everything the diagnostics report, as plain values (keys as the LTR estimator's where they carry over)."""
        f = self.filter
        z, v, thrust, x_i = self.state_vector()
        out: dict[str, object] = {
            "estimator": self.kind,
            "requested_source": self.requested,
            "active_source": self.active or "none",
            "initialised": bool(f.bias_known.get(self.active or "", False)),
            "failsafe": self.info.failsafe,
            "fallback": self.active is not None and self.active != self.requested,
            "fallbacks": self.fallbacks,
            "switches": self.switches,
            "failsafe_entries": self.failsafe_entries,
            "setpoint_m": self._setpoint_m,
            "reference_m": float(self.flight.traj.r),
            "z_hat_m": z,
            "v_hat_mps": v,
            "thrust_hat_n": thrust,
            "integrator_m_s": x_i,
            "thrust_cmd": self.u,
            "saturated": self.info.saturated,
            "setpoints_rejected": self.setpoints_rejected,
            "setpoints_clamped": self.setpoints_clamped,
            "u_hover": float(self.flight.hover_command()),
            "clock_jumps": self.clock.clock_jumps,
            "phase": self.phase,
            "disturbance_n": float(f.disturbance_n),
            "model_resets": self.model_resets,
            "px4_hold": self.held,
            "holds": self.holds,
            "frame_std_m": self._frame_std_m if self.flight.phase != LANDED else f.frame_std_m(),
            "z_std_m": f.z_std_m(),
        }
        for name in SOURCES:
            val, h = self.valid[name], self.health[name]
            age = now_s - val.last_arrival
            out[f"{name}.age_s"] = age if math.isfinite(age) else -1.0
            out[f"{name}.healthy"] = self._healthy(name, now_s)
            out[f"{name}.accepted"] = val.accepted
            out[f"{name}.applied"] = h.applied
            out[f"{name}.offset_m"] = float(f.bias_m(name)) if f.bias_known[name] else 0.0
            out[f"{name}.bias_std_m"] = f.bias_std_m(name)
            out[f"{name}.faults"] = h.faults
            for reason in REASONS:
                out[f"{name}.rejected.{reason}"] = val.rejected[reason]
        for name in (s for s in SOURCES if self.fuses_velocity(s)):
            out[f"{name}.velocity_applied"] = self.velocity_applied[name]
            for reason in REASONS:
                out[f"{name}.velocity_rejected.{reason}"] = self.velocity_valid[name].rejected[reason]
        return out

    def rejected_total(self) -> int:
        return sum(sum(v.rejected.values()) for v in self.valid.values())


def _contradicted(others: list[tuple[_Health, float]], z_meas: float, r_m2: float, gate: float, now_s: float) -> bool:
    """Another healthy source's recent altitude (its health, its noise variance) disagrees beyond the
    pair's gate: a sensor fault. Otherwise a sample beyond the gate is model error: every source that
    can check sees it too."""
    return any(
        abs(h.z_meas - z_meas) > gate * math.sqrt(r + r_m2)
        for h, r in others
        if now_s - h.z_meas_t <= CROSS_CHECK_S
    )
