"""Controller parameters -> the core's configuration and gains; no ROS.

:func:`config_from` sets each parameter on the core field its spec entry names
(``altitude_lqg.config.params``); :func:`load_gains` picks the flown gains (a gains file, the gains of a
``--params-file``, or a design at start-up).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from altitude_lqg.config import params
from altitude_lqg.core.errors import UserError
from altitude_lqg.estimators.fused import FusedSettings
from altitude_lqg.estimators.ltr import EstimatorConfig, SourceSettings
from altitude_lqg.flight.controller import FlightLimits
from altitude_lqg.flight.trajectory import TrajectoryLimits
from altitude_lqg.plant.model import load_plant
from altitude_lqg.plant.sensors import DEFAULT_SENSORS, SOURCES
from altitude_lqg.synthesis.design import DesignWeights, DigitalGains, design
from altitude_lqg.synthesis.gains_io import gains_from_dict, load_gains_file


def config_from(values: dict[str, object]) -> EstimatorConfig:
    """EstimatorConfig from parameter values, each set on the core field its spec entry names.

    The core's ``__post_init__`` checks (ranges, choices, cross-field rules) raise UserError with the reason.
    """
    top: dict[str, object] = {}
    per: dict[str, dict[str, dict[str, object]]] = {s: {"SensorSpec": {}, "SourceSettings": {}} for s in SOURCES}
    for p in params.node_params("controller"):
        if not p.field:
            continue
        cls, attr = p.field.split(".", 1)
        if cls in FUSED_CLASSES:
            continue  # fused_from
        value = values[p.name]
        if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
            value = tuple(value)  # type: ignore[arg-type]
        if cls == "EstimatorConfig":
            top[attr] = value
        else:
            per[p.source][cls][attr] = value
    sources = {
        s: SourceSettings(replace(DEFAULT_SENSORS[s], **per[s]["SensorSpec"]), **per[s]["SourceSettings"])  # type: ignore[arg-type]
        for s in SOURCES
    }
    return EstimatorConfig(sources=sources, **top)  # type: ignore[arg-type]


FUSED_CLASSES = ("FusedSettings", "TrajectoryLimits", "FlightLimits", "ForceModel", "AdaptationSettings",
                 "PositionWeight")


def fused_from(values: dict[str, object]) -> FusedSettings:
    """FusedSettings (with its trajectory and flight limits) from parameter values (``estimator: fused``).

    ``max_climb_rate_mps`` is in EstimatorConfig: ``fused_estimator.trajectory_limits`` makes it the
    trajectory's climb limit (also when it is set at run time)."""
    parts: dict[str, dict[str, object]] = {c: {} for c in FUSED_CLASSES}
    for p in params.node_params("controller"):
        if not p.field or p.field.split(".", 1)[0] not in FUSED_CLASSES:
            continue
        cls, attr = p.field.split(".", 1)
        if p.source:
            parts[cls].setdefault(attr, {})[p.source] = values[p.name]  # type: ignore[index]
        else:
            parts[cls][attr] = values[p.name]
    base = FusedSettings()
    per_class: dict[str, dict[str, object]] = {c: {} for c in base.schedule}
    for key, value in parts["ForceModel"].items():
        group, name = key.split(".")
        for c in ("precise", "barometer") if group == "fast" else (group,):
            per_class[c][name] = value
            if group == "gps":  # GPS alone does not adapt: its fastest setting is its calm one
                per_class[c]["fast_" + name] = value
    schedule = {c: replace(base.schedule[c], **kw) for c, kw in per_class.items()}  # type: ignore[arg-type]
    weights = {**base.position_weight, **parts["PositionWeight"]}
    return FusedSettings(
        trajectory=TrajectoryLimits(**parts["TrajectoryLimits"]),  # type: ignore[arg-type]
        flight=FlightLimits(**parts["FlightLimits"]),  # type: ignore[arg-type]
        schedule=schedule,
        position_weight=weights,  # type: ignore[arg-type]
        adaptation=replace(base.adaptation, **parts["AdaptationSettings"]),  # type: ignore[arg-type]
        **parts["FusedSettings"],  # type: ignore[arg-type]
    )


GAINS_SECTIONS = ("gains", "plant", "weights")


def gains_from_overrides(overrides: dict[str, Any]) -> DigitalGains | None:
    """Gains from parameter overrides ``gains.*``, ``plant.*``, ``weights.*`` (the gains file given with
    ``--params-file``), or None if there are none. Raises UserError naming a missing or bad entry."""
    if not any(k.split(".", 1)[0] == "gains" for k in overrides):
        return None
    sections: dict[str, dict[str, Any]] = {k: {} for k in GAINS_SECTIONS}
    for key, value in overrides.items():
        head, _, tail = key.partition(".")
        if head in sections and tail:
            sections[head][tail] = list(value) if isinstance(value, (list, tuple)) else value
    return gains_from_dict({"/**": {"ros__parameters": sections}})


def load_gains(
    gains_file: str,
    plant_file: str,
    rate_hz: float,
    overrides: dict[str, Any] | None = None,
    weights: DesignWeights | None = None,
) -> DigitalGains:
    """The flown gains: ``gains_file``, else a gains file passed with --params-file, else a start-up design
    with ``weights`` (the paper's by default; the node passes FUSED_WEIGHTS for ``estimator: fused``)."""
    gains = load_gains_file(gains_file) if gains_file else gains_from_overrides(overrides or {})
    if gains is None:
        return design(load_plant(plant_file or None).nominal, weights or DesignWeights(), rate_hz)
    if abs(gains.rate_hz - rate_hz) > 1e-6 * rate_hz:
        where = gains_file or "the --params-file gains"
        raise UserError(f"{where} are for {gains.rate_hz:g} Hz but rate_hz is {rate_hz:g}")
    return gains
