"""The one interface of the complete estimators, for whoever drives them (the controller node, a test, a
simulation loop): :class:`Estimator`, which both :class:`~altitude_lqg.estimators.fused.FusedEstimator` and
:class:`~altitude_lqg.estimators.ltr.AltitudeEstimator` satisfy; :func:`~altitude_lqg.estimators.factory.make_estimator`
is the one place that chooses between them. Where they differ the method has a natural meaning for both (the
LTR observer fuses no velocity: :meth:`Estimator.fuses_velocity` is False and a velocity sample is ignored; it
has no flight phases: :attr:`Estimator.phase_index` is 2 once initialised).

:class:`BatchEstimator`: the offline batch path of n vehicles at once (arrays of shape (n,)), which
:func:`~altitude_lqg.sim.closed_loop.simulate_fused` drives vectorised: the fused estimator's logic
:class:`~altitude_lqg.estimators.fused.FusedCore` (the node's FusedEstimator wraps one of n = None). The LTR
loop's batch path is :class:`~altitude_lqg.estimation.digital_controller.DigitalController` under
``sim.closed_loop.simulate`` (its ``BatchController``)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from altitude_lqg.estimators.ltr import EstimatorConfig, TickInfo


@runtime_checkable
class Estimator(Protocol):
    """A complete estimator and controller of one vehicle, no ROS; ``now_s`` arguments are seconds on the node's
    clock. Per tick: :meth:`submit` each sample as it arrives, :meth:`tick` at the control rate."""

    config: EstimatorConfig
    events: list[str]  # human-readable log lines, drained by the caller
    u: float  # the last command
    info: TickInfo  # what the last tick did (command, reference, failsafe, saturation)

    def submit(
        self, source: str, value: float | str, stamp_s: float, now_s: float, std_m: float | None = None
    ) -> str | None:
        """A converted altitude sample of ``source`` (or a converter's reason) arriving at ``now_s``, stamped
        ``stamp_s`` (0: unstamped), with its own noise ``std_m`` if known: None if queued, else why rejected."""
        ...

    def submit_velocity(self, source: str, value: float, stamp_s: float, now_s: float) -> str | None:
        """A vertical-velocity sample [m/s, up]: None if queued, ``ignored`` if not fused, else the reason."""
        ...

    def fuses_velocity(self, source: str) -> bool:
        """Whether ``source``'s vertical velocity is fused (then it is worth converting and submitting)."""
        ...

    def tick(self, now_s: float) -> float:
        """One control step: fuse what arrived, control; the thrust command (finite, within [u_min, u_max]).
        :attr:`info` holds the rest of the tick's outcome."""
        ...

    def reconfigure(self, config: EstimatorConfig) -> list[str]:
        """Apply a new configuration at run time, only what changed; the changed names (UserError: refused)."""
        ...

    def check_reconfigure(self, config: EstimatorConfig) -> None:
        """Raise UserError if :meth:`reconfigure` could not apply ``config`` (nothing is changed)."""
        ...

    def diagnostics(self, now_s: float) -> dict[str, object]:
        """Everything the node publishes on /diagnostics, as plain values."""
        ...

    def state(self) -> tuple[float, float, float, float]:
        """(altitude [m], climb rate [m/s], thrust [N], integrator [m s]): the estimate ``controller_state`` and
        ``altitude_estimate`` publish."""
        ...

    def estimate_variances(self) -> tuple[float, float]:
        """(z [m^2], z' [(m/s)^2]) of the estimate (inf: not vouched for)."""
        ...

    def set_setpoint(self, altitude_m: float) -> str | None:
        """New altitude setpoint [m]; a reason if rejected or 'clamped'."""
        ...

    def set_hold(self, held: bool, applied_u: float | None = None) -> None:
        """PX4 flies the vehicle, not these commands (``held``), with the thrust fraction ``applied_u`` if known."""
        ...

    @property
    def setpoint_m(self) -> float: ...

    @property
    def phase_index(self) -> int:
        """The flight phase as ``flight.phases.PHASES`` numbers it."""
        ...

    @property
    def requested(self) -> str: ...

    @property
    def active(self) -> str | None: ...

    @property
    def failsafe_entries(self) -> int: ...


@runtime_checkable
class BatchEstimator(Protocol):
    """The estimator logic of n vehicles at once (``n`` None: one), vectorised: per tick :meth:`arrived` for each
    source that delivered, :meth:`apply` / :meth:`apply_velocity` per sample, then :meth:`step`."""

    n: int | None

    def arrived(self, source: str, now_s: float) -> None: ...

    def apply(
        self,
        source: str,
        y: float | np.ndarray,
        age_ticks: int,
        now_s: float,
        r_m2: float | np.ndarray | None = None,
        present: np.ndarray | bool | None = None,
    ) -> None: ...

    def apply_velocity(
        self, source: str, v: float | np.ndarray, age_ticks: int, now_s: float, present: np.ndarray | bool | None = None
    ) -> None: ...

    def request(self, source: str) -> None:
        """Make ``source`` the requested height reference (every vehicle)."""
        ...

    def step(
        self,
        now_s: float,
        setpoint_m: float | np.ndarray,
        extra_periods: int = 0,
        held: bool = False,
        held_u: float | None = None,
    ) -> np.ndarray:
        """The command of every vehicle (shape (n,))."""
        ...

    def counts(self) -> dict[str, np.ndarray]:
        """Per vehicle counters (gated samples, faults, resets, fallbacks)."""
        ...
