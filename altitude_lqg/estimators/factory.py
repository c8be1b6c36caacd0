"""The one switch between the estimators: ``estimator: fused`` (the default) or ``ltr`` (the paper's LQG/LTR).

:func:`make_estimator` builds the one named, behind :class:`~altitude_lqg.estimators.interface.Estimator`;
:func:`design_weights` gives the weights its gains are designed with at start-up when no gains file is given.
Nothing else needs to know which estimator flies."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from altitude_lqg.core.errors import UserError
from altitude_lqg.core.parameters import ESTIMATORS as ESTIMATORS  # the names KINDS must build (a test checks)
from altitude_lqg.estimators.fused import FusedEstimator, FusedSettings
from altitude_lqg.estimators.interface import Estimator
from altitude_lqg.estimators.ltr import AltitudeEstimator, EstimatorConfig
from altitude_lqg.synthesis.design import FUSED_WEIGHTS, DesignWeights, DigitalGains

# the fused estimator's own settings, or a function that makes them (read only by the estimator that uses them:
# an LTR node does not build, nor validate, settings it ignores)
FusedSource = FusedSettings | Callable[[], FusedSettings] | None


def _settings(fused: FusedSource) -> FusedSettings | None:
    return fused() if callable(fused) else fused


@dataclass(frozen=True)
class _Kind:
    build: Callable[[DigitalGains, EstimatorConfig, FusedSource], Estimator]
    weights: DesignWeights | None  # the start-up design's (None: the paper's)
    settings: Callable[[FusedSource], object]  # builds (so validates) the settings it reads


KINDS: dict[str, _Kind] = {
    "fused": _Kind(lambda g, c, f: FusedEstimator(g, c, _settings(f)), FUSED_WEIGHTS, _settings),
    "ltr": _Kind(lambda g, c, f: AltitudeEstimator(g, c), None, lambda f: None),
}


def _kind(name: str) -> _Kind:
    if name not in KINDS:
        raise UserError(f"unknown estimator {name!r} (one of: {', '.join(ESTIMATORS)})")
    return KINDS[name]


def make_estimator(
    name: str, gains: DigitalGains, config: EstimatorConfig | None = None, fused: FusedSource = None
) -> Estimator:
    """The estimator ``name`` (``fused`` or ``ltr``; else UserError) over ``gains``; ``fused``: the fused
    estimator's settings or a function making them (default: FusedSettings()), ignored by the LTR one."""
    return _kind(name).build(gains, config or EstimatorConfig(), fused)


def design_weights(name: str) -> DesignWeights | None:
    """The weights the gains of estimator ``name`` are designed with at start-up (None: the paper's)."""
    return _kind(name).weights


def check_settings(name: str, fused: FusedSource) -> None:
    """Build the settings estimator ``name`` reads (UserError if they are invalid); the LTR one reads none."""
    _kind(name).settings(fused)
