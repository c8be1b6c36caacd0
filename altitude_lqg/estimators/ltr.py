"""Altitude-source manager with the paper's LTR observer (``estimator: ltr``): the ROS-free core of the node.

The class is split by concern over three modules: this one (configuration, arrival, the tick, status),
:mod:`altitude_lqg.estimation.source_selection` (per-source offsets, gating, cross-checks, selection and fallback)
and :mod:`altitude_lqg.estimation.failsafe` (held-command prediction, failsafe); arrival checks are
:class:`altitude_lqg.estimation.validation.SampleValidator`'s, shared with the fused estimator.

Wraps one :class:`~altitude_lqg.estimation.digital_controller.DigitalController` and feeds it measurements from three
altitude sources (``pressure``, ``gps``, ``slam``), each with an observer gain matched to its own
sample period and noise (:func:`~altitude_lqg.synthesis.design.sensor_observer_gain`, the paper's "adaptable
for different types of input sensor data"). The node calls :meth:`AltitudeEstimator.submit` from
its message callbacks and :meth:`AltitudeEstimator.tick` from its timer (or once per /clock tick in
lockstep); ``tick(now)`` returns the thrust command, always finite and inside [u_min, u_max].

Measurement path (per source):
    converter (pressure -> ISA altitude, GPS -> above home, SLAM -> above first pose)
    -> validation at arrival (non-finite, out of range, stamp in the future / stale / out of order /
       duplicate; each reason counted) -> queued -> applied at the next tick, in arrival order
       (asynchronous correction at the source's own rate).

Frames and bumpless switching: the altitude frame is the frame of the first source that initialises
the estimate (with the defaults: 0 = where the vehicle started). Every other source that delivers
data gets an offset ``b_s``, a running mean of ``y_s - z_hat`` over a growing window capped at the
source's ``offset_time_constant_s`` (GPS noise of 1 m needs about a minute). The active source's
offset is frozen and its correction uses ``y - b``; on a switch the new source's tracked offset is
taken over, so the innovation, the estimate and the thrust do not jump.

Gating: an active-source measurement whose innovation exceeds ``gate_sigma`` times the steady-state
innovation std is rejected (counted); ``gate_max_consecutive`` rejections in a row mark the source
faulted: the estimator falls back to another source and the faulted source's offset is re-learned
from scratch (so a sensor that jumped becomes usable again, in the new alignment). An inactive
source is gated the same way against its offset.

Selection: the requested source (``sensor_source``) is used while it is healthy (data within its
``timeout_s``, not faulted). Otherwise the first healthy source of ``source_priority`` takes over
(a fallback, counted). When the requested source has delivered again for ``recovery_s`` it takes
over again. A planned switch (request or recovery) waits until the new source's offset has been
averaged over ``min_switch_samples`` samples. GPS serves only after ``gps_home_samples`` fixes
(its home altitude); a GPS requested at start-up is therefore preceded by a fallback.
With no source left (in flight) the observer dead-reckons with the applied command and the output
brakes to a slow descent (``failsafe_descent_mps``) on the dead-reckoned velocity for
``failsafe_dead_reckoning_s``, then ramps over ``failsafe_ramp_s`` to the hover command minus
``failsafe_margin``; when a source returns, the estimate is re-synchronised to it (if outside the
gate), gating pauses for ``gate_settle_s`` and control resumes. Before the first measurement the
output ramps from trim to ``u_trim - failsafe_margin`` (on the ground the vehicle stays there).

Hold (:meth:`AltitudeEstimator.set_hold`, from the px4_bridge's PX4 state): while PX4 does not fly the
commands the observer is corrected and predicted with the thrust flown (else the learnt hover command),
the integrator does not integrate and the reference waits at the estimate; on release the integrator is
set so that the law's command equals the thrust flown (bumpless), and the reference moves on from there.

Each tick advances the observer and integrator over the measured time since the last tick (whole
design periods, the previous command held) and corrects each queued sample at its stamp on the way,
so a late or starved timer neither slows the model down nor meets a burst of samples with a stale
estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np

from altitude_lqg.core.errors import UserError
from altitude_lqg.core.parameters import check_fields
from altitude_lqg.estimation.common import SetpointMixin, TickClock
from altitude_lqg.estimation.digital_controller import DigitalController
from altitude_lqg.estimation.failsafe import FAILSAFE_BRAKE_TIME_S, FailsafeMixin
from altitude_lqg.estimation.source_selection import OFFSET_LEARN_NOISE_RATIO as OFFSET_LEARN_NOISE_RATIO
from altitude_lqg.estimation.source_selection import OFFSET_SLEW_S as OFFSET_SLEW_S
from altitude_lqg.estimation.source_selection import SourceSelection, _Source
from altitude_lqg.estimation.validation import REASONS as REASONS
from altitude_lqg.estimators.ltr_readout import LtrReadout

# The conversions and their limits are defined once, in sensors.py; re-exported for the node and tests.
from altitude_lqg.plant.sensors import (
    DEFAULT_SENSORS,
    SOURCES,
    SensorSpec,
)
from altitude_lqg.plant.sensors import MAX_PRESSURE_PA as MAX_PRESSURE_PA
from altitude_lqg.plant.sensors import MIN_PRESSURE_PA as MIN_PRESSURE_PA
from altitude_lqg.plant.sensors import GpsConverter as GpsConverter
from altitude_lqg.plant.sensors import PressureConverter as PressureConverter
from altitude_lqg.plant.sensors import SlamConverter as SlamConverter
from altitude_lqg.synthesis.design import DigitalGains, sensor_observer_gain

DEFAULT_TIMEOUT_S = {"pressure": 0.2, "gps": 1.0, "slam": 0.3, "px4": 0.3}
DEFAULT_OFFSET_TIME_CONSTANT_S = {"pressure": 2.0, "gps": 60.0, "slam": 2.0, "px4": 2.0}
DEFAULT_PRIORITY = ("slam", "pressure", "gps")


@dataclass(frozen=True)
class SourceSettings:
    """What the estimator assumes of one source.

    ``spec``: rate_hz (expected sample rate -> observer period), noise_std_m, input_noise_scale;
    ``timeout_s``: no accepted sample for this long -> source unhealthy;
    ``offset_time_constant_s``: averaging window of the offset tracker;
    ``integrate_estimate``: the integrator (eq. 9) integrates r - z_hat (held from this source's
    corrections) instead of r - y. The controller integrates the raw measurement y, which keeps the
    integrator a true one (no leak through the observer, so off-nominal plants hover at the
    setpoint); with 1 m of GPS noise that injects the raw noise into the thrust, so GPS integrates z_hat
    by default (the GPS step figures of ``test/test_nodes.py`` measure the result);
    ``freeze_samples``: this many bit-identical values in a row mean a stuck sensor (a noisy sensor
    never repeats itself); the repeats are rejected as 'frozen' until the value changes (0 = off; off
    for the barometer by default, whose quantisation can repeat values in a steady hover).
    """

    spec: SensorSpec
    timeout_s: float
    offset_time_constant_s: float
    integrate_estimate: bool = False
    freeze_samples: int = 0

    def __post_init__(self) -> None:
        check_fields(self, f"{self.spec.name}.")  # the parameter spec's ranges (altitude_lqg.config.params)
        if self.freeze_samples == 1:
            raise UserError(f"{self.spec.name}.freeze_samples must be 0 (off) or >= 2, got {self.freeze_samples}")


DEFAULT_INTEGRATE_ESTIMATE = {"pressure": False, "gps": True, "slam": False, "px4": False}
DEFAULT_FREEZE_SAMPLES = {"pressure": 0, "gps": 5, "slam": 10, "px4": 10}


def default_sources() -> dict[str, SourceSettings]:
    return {
        name: SourceSettings(
            DEFAULT_SENSORS[name],
            DEFAULT_TIMEOUT_S[name],
            DEFAULT_OFFSET_TIME_CONSTANT_S[name],
            DEFAULT_INTEGRATE_ESTIMATE[name],
            DEFAULT_FREEZE_SAMPLES[name],
        )
        for name in SOURCES
    }


def _source_values(st: SourceSettings) -> dict[str, object]:
    """A source's settings as parameter suffixes -> values (``rate_hz``, ``timeout_s``, ...)."""
    out = {f.name: getattr(st.spec, f.name) for f in fields(st.spec) if f.name != "name"}
    out.update({f.name: getattr(st, f.name) for f in fields(st) if f.name != "spec"})
    return out


def _observer_inputs(st: SourceSettings) -> tuple[float, float, float]:
    return (st.spec.rate_hz, st.spec.noise_std_m, st.spec.input_noise_scale)


@dataclass(frozen=True)
class EstimatorConfig:
    """Settings of :class:`AltitudeEstimator` (the controller node's parameters, same names)."""

    sensor_source: str = "pressure"
    source_priority: tuple[str, ...] = DEFAULT_PRIORITY
    sources: dict[str, SourceSettings] = field(default_factory=default_sources)
    gate_sigma: float = 6.0
    gate_max_consecutive: int = 10
    max_measurement_age_s: float = 0.5
    future_tolerance_s: float = 0.05
    recovery_s: float = 1.0
    min_switch_samples: int = 10
    min_altitude_m: float = 0.0
    max_altitude_m: float = 100.0
    max_climb_rate_mps: float = 0.0
    failsafe_margin: float = 0.01
    failsafe_ramp_s: float = 2.0
    failsafe_descent_mps: float = 0.5
    failsafe_dead_reckoning_s: float = 3.0
    gate_settle_s: float = 1.0
    reference_time_constant_s: float = -1.0  # < 0: the gains file's prefilter (0 unless --search set one)
    u_min: float = 0.0
    u_max: float = 1.0

    def __post_init__(self) -> None:
        check_fields(self)  # ranges and choices of the parameter spec (altitude_lqg.config.params)
        if not self.source_priority:
            raise UserError("source_priority must name at least one source")
        if len(set(self.source_priority)) != len(self.source_priority):
            raise UserError(f"source_priority has duplicates: {list(self.source_priority)}")
        if set(self.sources) != set(SOURCES):
            raise UserError(f"sources must configure exactly {', '.join(SOURCES)}")
        if -1.0 < self.reference_time_constant_s < 0.0:
            raise UserError(f"reference_time_constant_s must be >= 0 or -1, got {self.reference_time_constant_s!r}")
        if self.min_altitude_m >= self.max_altitude_m:
            raise UserError(f"min_altitude_m {self.min_altitude_m} must be below max_altitude_m {self.max_altitude_m}")
        if self.u_min >= self.u_max:
            raise UserError(f"u_min {self.u_min} must be below u_max {self.u_max}")

    def with_(self, **changes: object) -> EstimatorConfig:
        return replace(self, **changes)


def check_source(name: object) -> str:
    if name not in SOURCES:
        raise UserError(f"unknown altitude source {name!r} (one of: {', '.join(SOURCES)})")
    return str(name)



def _check_observers(gains: DigitalGains, old: EstimatorConfig, new: EstimatorConfig) -> None:
    """An observer gain exists for every source whose settings' spec changes (UserError naming it if not)."""
    for name, st in new.sources.items():
        if st.spec == old.sources[name].spec:
            continue
        try:
            sensor_observer_gain(gains, st.spec.period_s, st.spec.noise_std_m, st.spec.input_noise_scale)
        except UserError:
            raise
        except Exception as err:
            raise UserError(f"no observer for these {name} settings: {err}") from None


@dataclass
class TickInfo:
    """What happened at the last tick (for the node's diagnostics)."""

    u: float = 0.0
    r_m: float = 0.0
    failsafe: bool = True
    saturated: bool = False


class AltitudeEstimator(SetpointMixin, SourceSelection, FailsafeMixin):
    """Source selection, validation, gating, bumpless offsets and the digital controller, no ROS.

    ``now`` arguments are seconds on the node's clock (simulated time in lockstep).
    """

    def __init__(self, gains: DigitalGains, config: EstimatorConfig | None = None) -> None:
        self.gains = gains
        self.config = config or EstimatorConfig()
        cfg = self.config
        self.ctl = DigitalController(
            gains,
            u_min=cfg.u_min,
            u_max=cfg.u_max,
            ref_time_constant_s=None if cfg.reference_time_constant_s < 0 else cfg.reference_time_constant_s,
        )
        self.sources: dict[str, _Source] = {}
        for name in SOURCES:
            st = cfg.sources[name]
            gain = sensor_observer_gain(gains, st.spec.period_s, st.spec.noise_std_m, st.spec.input_noise_scale)
            self.sources[name] = _Source(name, st, gain)
        self.requested = cfg.sensor_source
        self.active: str | None = None
        self.initialised = False
        self._ever_initialised = False
        self._resync = False
        self._gate_open_at = -math.inf
        p = gains.phi
        self._phi = tuple(float(v) for v in np.asarray(p).ravel())
        self._gam = tuple(float(v) for v in gains.gamma)
        # failsafe braking: u = u_hover - k (v_hat + v_descent), k for a velocity time constant
        self._k_brake = gains.plant.m / (gains.thrust_max_n * FAILSAFE_BRAKE_TIME_S)
        # the hover command the real vehicle needs, learnt as a 2 s mean of the command in steady hover
        self.u_hover = float(gains.u_trim)
        self._fs_u_ref = self.u_hover
        self._user_switch = True
        self._pending: list[tuple[str, float, float]] = []  # source, altitude, stamp (0: unstamped)
        self._setpoint_m = min(max(0.0, cfg.min_altitude_m), cfg.max_altitude_m)
        self._r_m = self._setpoint_m
        self._last_now: float | None = None
        self._start: float | None = None
        u_trim = float(gains.u_trim)
        self._u_failsafe = self._clip(u_trim - cfg.failsafe_margin)
        self._fs_from_u = self._clip(u_trim)
        self._fs_since: float | None = None
        self.u = self._fs_from_u
        self.info = TickInfo(u=self.u, r_m=self._r_m)
        # counters
        self.ticks = 0
        self.fallbacks = 0
        self.switches = 0
        self.failsafe_entries = 0
        self.failsafe_ticks = 0
        self.saturated_ticks = 0
        self.setpoints_rejected = 0
        self.setpoints_clamped = 0
        self.forced_accepts = 0
        self.model_accepts = 0
        self.active_residual_m = 0.0  # latest accepted innovation of the active source
        self.nonfinite_guard = 0
        self.resyncs = 0
        self.held = False  # PX4 does not fly the commands (set_hold)
        self._hold_u: float | None = None
        self._release = False  # the first tick after a hold: bumpless start
        self.holds = 0
        self.events: list[str] = []  # human-readable log lines for the node to emit, drained by it
        self.clock = TickClock(gains.dt, self.events)
        self.readout = LtrReadout(self)  # the diagnostics and the estimate's variances

    # -- configuration changes (the node's post-set callback) ---------------------------------

    def request_source(self, name: str) -> None:
        """Switch to ``name`` (bumpless) at the next tick where it is healthy."""
        self.reconfigure(replace(self.config, sensor_source=name))
        self._user_switch = True  # also a repeated request: take it over without waiting recovery_s

    def reconfigure(self, config: EstimatorConfig) -> list[str]:
        """Apply a new configuration in flight, only what changed; returns the changed names.

        A source whose settings changed gets its observer gain recomputed (its offset is kept); a new
        ``sensor_source`` is requested (bumpless switch at the next tick where it is healthy); new
        altitude limits re-clamp the setpoint. ``u_min``, ``u_max`` and ``reference_time_constant_s``
        shape the controller built at start-up and cannot change here (UserError). Raises before
        changing anything if a new observer gain cannot be designed.
        """
        old = self.config
        fixed = [k for k in ("u_min", "u_max", "reference_time_constant_s") if getattr(config, k) != getattr(old, k)]
        if fixed:
            raise UserError(f"{', '.join(fixed)} cannot change in flight")
        gains = {
            name: sensor_observer_gain(self.gains, st.spec.period_s, st.spec.noise_std_m, st.spec.input_noise_scale)
            for name, st in config.sources.items()
            if _observer_inputs(st) != _observer_inputs(old.sources[name])
        }
        changed = [
            f.name for f in fields(config) if f.name != "sources" and getattr(config, f.name) != getattr(old, f.name)
        ]
        for name, st in config.sources.items():
            before = old.sources[name]
            changed += [f"{name}.{k}" for k, v in _source_values(st).items() if _source_values(before)[k] != v]
            s = self.sources[name]
            s.set_settings(st)
            if name in gains:
                s.gain = gains[name]
        self.config = config
        if config.sensor_source != old.sensor_source:
            self.requested = config.sensor_source
            self._user_switch = True
        self._setpoint_m = min(max(self._setpoint_m, config.min_altitude_m), config.max_altitude_m)
        self._u_failsafe = self._clip(float(self.gains.u_trim) - config.failsafe_margin)
        return changed

    # -- inputs ----------------------------------------------------------------------------------

    def set_hold(self, held: bool, applied_u: float | None = None) -> None:
        """PX4 flies the vehicle, not these commands (``held``), with the thrust fraction ``applied_u`` when
        known (None or NaN: not known, the learnt hover command is assumed). Takes effect at the next tick."""
        held = bool(held)
        if held != self.held:
            self.holds += held
            self._release = not held
            self.events.append(
                "PX4 does not fly the commands: holding (no integration)"
                if held
                else "PX4 flies the commands again: control resumes from the thrust it flew"
            )
        self.held = held
        self._hold_u = float(applied_u) if applied_u is not None and math.isfinite(applied_u) else None

    def submit(
        self, source: str, value: float | str, stamp_s: float, now_s: float, std_m: float | None = None
    ) -> str | None:
        """A converted measurement (altitude [m] or a converter's reason) arriving at ``now_s``.

        ``stamp_s`` is the message's header stamp (0 = not stamped: the stamp checks are skipped).
        ``std_m``: the sample's own noise (px4's epv); the LTR observer's gains are fixed per source, so
        it is not used here (the fused estimator weighs each sample with it).
        Returns None if accepted (queued for the next tick), else the rejection reason (counted).
        """
        cfg = self.config
        reason = self.sources[source].valid.check(
            value, stamp_s, now_s, cfg.max_measurement_age_s, cfg.future_tolerance_s
        )
        if reason is None:
            self._pending.append((source, float(value), float(stamp_s)))
        return reason

    def submit_velocity(self, source: str, value: float, stamp_s: float, now_s: float) -> str | None:
        """A vertical-velocity sample: the LTR observer flies the altitude alone, so it is ``ignored``."""
        return "ignored"

    def fuses_velocity(self, source: str) -> bool:
        return False  # the observer's measurement is the altitude alone

    def check_reconfigure(self, config: EstimatorConfig) -> None:
        """Raise UserError if no observer gain exists for a source whose rate, noise or LTR weight changes."""
        _check_observers(self.gains, self.config, config)

    # -- the tick --------------------------------------------------------------------------------

    def tick(self, now_s: float) -> float:
        """Apply the measurements that arrived since the last tick, select the source, control.

        Returns the thrust command Tc, finite and in [u_min, u_max].
        """
        if self._start is None:
            self._start = now_s
            # the requested source, if it has not delivered yet, gets its timeout counted from the first
            # tick before the estimator falls back from it (a start-up grace period); the others count
            # as available only once they have delivered
            req = self.sources[self.requested]
            if req.last_arrival == -math.inf:
                req.last_arrival = now_s
        dt = 0.0 if self._last_now is None else min(max(now_s - self._last_now, 0.0), 0.1)
        self._last_now = now_s
        periods = self.clock.periods(now_s)
        self.ticks += 1
        if self.active is None:
            self._select(now_s)  # so that the first sample can initialise the estimate at this tick
        pending, self._pending = self._pending, []
        if periods > 1 and self.initialised:
            # a late tick (timer starved, or a stall): the plant held the previous command since the
            # last tick. Predict with it up to each queued sample's stamp, correct there, and on to
            # the start of this period, so a burst of samples meets the estimate of its own time.
            prev_t = now_s - periods * self.gains.dt
            done = 0
            for name, y, stamp in sorted(pending, key=lambda p: p[2] if p[2] > 0 else now_s):
                k = periods - 1 if stamp <= 0 else min(max(round((stamp - prev_t) / self.gains.dt), 0), periods - 1)
                if k > done:
                    self._hold_previous(k - done)
                    done = k
                self._apply(self.sources[name], y, now_s)
            if done < periods - 1:
                self._hold_previous(periods - 1 - done)
        else:
            for name, y, _ in pending:
                self._apply(self.sources[name], y, now_s)
        self._select(now_s)
        self._advance_reference(dt)
        if self.held and self.active is not None and self.initialised:
            u, sat = self._tick_held(periods), False
        elif self.active is None or not self.initialised:
            u = self._failsafe(now_s, 1)
            sat = False
        else:
            self._fs_since = None
            if self._release:
                self._bumpless_start()
            u = self.ctl.update(self._r_m)
            sat = self.ctl.u_cmd != u
            ctl = self.ctl
            if not sat and abs(ctl.v) < 0.3 and abs(ctl.z - self._r_m) < 0.3:
                self.u_hover += min(1.0, periods * self.gains.dt / 2.0) * (u - self.u_hover)
            if not (math.isfinite(u) and math.isfinite(self.ctl.z) and math.isfinite(self.ctl.v)):
                # cannot happen with finite gains and validated inputs; never fly it if it does
                self.nonfinite_guard += 1
                self.events.append("non-finite controller state: estimate re-initialised, failsafe output")
                self.initialised = False
                self._ever_initialised = False
                self.active = None
                u = self._failsafe(now_s, 1)
                sat = False
        if sat:
            self.saturated_ticks += 1
        self.u = u
        self.info = TickInfo(u=u, r_m=self._r_m, failsafe=self.active is None or not self.initialised, saturated=sat)
        return u

    def _clip(self, u: float) -> float:
        return min(max(u, self.config.u_min), self.config.u_max)

    def _tick_held(self, periods: int) -> float:
        """A tick while PX4 flies (set_hold): the observer predicted with the thrust flown, no integration,
        the reference at the estimate; the command is the thrust flown."""
        ctl = self.ctl
        flown = self.u_hover if self._hold_u is None else self._hold_u
        u = self._clip(flown)
        self._hold(flown, periods, integrate=False)
        ctl.r_filtered = float(ctl.z)
        self._r_m = float(ctl.z) if self.config.max_climb_rate_mps > 0 else self._r_m
        ctl.u = ctl.u_cmd = u
        return u

    def _bumpless_start(self) -> None:
        """On release: the integrator that makes the law give the last command at the estimate's altitude."""
        self._release = False
        ctl, (kz, kv, kt, ki) = self.ctl, (float(k) for k in self.gains.kd)
        if ki != 0.0:
            rf = float(ctl.z)
            ctl.x_i = (float(self.gains.u_trim) - self.u - kz * (ctl.z - rf) - kv * ctl.v - kt * ctl.dt_n) / ki

    kind = "ltr"

    @property
    def clock_jumps(self) -> int:
        return self.clock.clock_jumps

    @property
    def multi_period_ticks(self) -> int:
        return self.clock.multi_period_ticks

    def diagnostics(self, now_s: float) -> dict[str, object]:
        """What the node publishes on /diagnostics (:meth:`status`)."""
        return self.status(now_s)

    def state(self) -> tuple[float, float, float, float]:
        """The estimate the node publishes (:meth:`state_vector`)."""
        return self.state_vector()

    def state_vector(self) -> tuple[float, float, float, float]:
        """(altitude [m], climb rate [m/s], thrust [N], integrator [m s]) for ``controller_state``."""
        ctl = self.ctl
        return float(ctl.z), float(ctl.v), float(ctl.dt_n + self.gains.hover_thrust_n), float(ctl.x_i)

    @property
    def phase_index(self) -> int:
        """The flight phase as the fused estimator numbers it: this estimator has none, so 2 (flight) once
        it is initialised, else 0 (on the ground)."""
        return 2 if self.initialised else 0

    def rejected_total(self) -> int:
        return sum(sum(s.rejected.values()) for s in self.sources.values())

    def status(self, now_s: float) -> dict[str, object]:
        """Everything the diagnostics report, as plain values (LtrReadout)."""
        return self.readout.status(now_s)

    def estimate_variances(self) -> tuple[float, float]:
        """(z [m^2], z' [(m/s)^2]) as the active source's observer design expects them (LtrReadout)."""
        return self.readout.estimate_variances()
