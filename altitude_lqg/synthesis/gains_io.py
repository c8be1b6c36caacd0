"""The gains file: a ROS 2 parameters YAML that `design` writes and the controller node loads.

Layout (wildcard node name, so it applies under any namespace)::

    /**:
      ros__parameters:
        gains:
          rate_hz: 1000.0
          kd: [4 floats]            # discrete LQR gain, u = u_trim - kd [z - r, z', T - m g, x_I]
          phi: [9 floats]           # ZOH plant matrix, row-major
          gamma: [3 floats]
          k_continuous: [4 floats]
          kf_continuous: [3 floats]
          u_trim, hover_thrust_n, thrust_max_n, anti_windup_gain: floats
          ref_time_constant_s: float    # optional, reference prefilter (0 = plain error feed-forward)
        plant: {m, tau, zeta, tmax, g}      # nominal plant of the design
        weights: {q_z, q_v, q_t, q_i, r, mu, rn0}

The numbers under ``gains`` are the ones flown; ``plant`` and ``weights`` let the node compute the
observer gain of each altitude source for its own rate and noise.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import yaml

from altitude_lqg.core.errors import UserError
from altitude_lqg.core.parameters import ESTIMATORS as ESTIMATORS  # the controller's estimator choices
from altitude_lqg.plant.model import PARAMETER_NAMES, PlantParams
from altitude_lqg.synthesis.design import DesignWeights, DigitalGains, ObserverGain, design_continuous, observer_gain


def gains_to_dict(gains: DigitalGains, estimator: str | None = None) -> dict:
    """The gains file's content as a dict (see module docstring); ``estimator``: the estimator the gains were
    designed for (``gains.estimator``: fused or ltr), recorded so that a tool can refuse a mismatch."""
    plant = gains.plant.as_dict()
    plant["g"] = float(gains.plant.g)
    out = {
        "/**": {
            "ros__parameters": {
                "gains": {
                    "rate_hz": float(gains.rate_hz),
                    "kd": [float(v) for v in gains.kd],
                    "phi": [float(v) for v in gains.phi.ravel()],
                    "gamma": [float(v) for v in gains.gamma],
                    "k_continuous": [float(v) for v in gains.k_continuous],
                    "kf_continuous": [float(v) for v in gains.kf_continuous],
                    "u_trim": float(gains.u_trim),
                    "hover_thrust_n": float(gains.hover_thrust_n),
                    "thrust_max_n": float(gains.thrust_max_n),
                    "anti_windup_gain": float(gains.anti_windup_gain),
                    "ref_time_constant_s": float(gains.ref_time_constant_s),
                },
                "plant": plant,
                "weights": {k: float(v) for k, v in asdict(gains.weights).items()},
            }
        }
    }
    if estimator is not None:
        if estimator not in ESTIMATORS:
            raise UserError(f"gains estimator must be one of {', '.join(ESTIMATORS)}, got {estimator!r}")
        out["/**"]["ros__parameters"]["gains"]["estimator"] = estimator
    return out


def write_gains_file(gains: DigitalGains, path: str | Path, estimator: str | None = None) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = "# LQG/LTR gains written by `altitude-lqg design`; load with --params-file or `gains_file`.\n"
    path.write_text(header + yaml.safe_dump(gains_to_dict(gains, estimator), sort_keys=False))
    return path


def gains_file_estimator(path: str | Path) -> str | None:
    """The estimator a gains file was designed for (``gains.estimator``), None if it does not say (older
    files)."""
    from altitude_lqg.core.yamlio import read_yaml

    data = read_yaml(path, "gains file")
    try:
        value = next(iter(data.values()))["ros__parameters"]["gains"].get("estimator")
    except (AttributeError, KeyError, TypeError, StopIteration):
        return None
    if value is not None and value not in ESTIMATORS:
        raise UserError(f"gains file {path}: gains.estimator must be one of {', '.join(ESTIMATORS)}, got {value!r}")
    return value


def _floats(section: dict, key: str, n: int | None, where: str) -> np.ndarray:
    if key not in section:
        raise UserError(f"gains file: {where}.{key} is missing")
    try:
        arr = np.asarray(section[key], dtype=float).ravel()
    except (TypeError, ValueError):
        raise UserError(f"gains file: {where}.{key} is not numeric") from None
    if n is not None and arr.size != n:
        raise UserError(f"gains file: {where}.{key} needs {n} numbers, has {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise UserError(f"gains file: {where}.{key} has non-finite values")
    return arr


def gains_from_dict(data: object) -> DigitalGains:
    """Inverse of :func:`gains_to_dict`; raises UserError naming the first bad entry."""
    if not isinstance(data, dict) or not data:
        raise UserError("gains file: expected a ROS 2 parameters mapping ('/**: ros__parameters: ...')")
    node = next(iter(data.values()))
    params = node.get("ros__parameters") if isinstance(node, dict) else None
    if not isinstance(params, dict):
        raise UserError("gains file: no 'ros__parameters' section")
    for key in ("gains", "plant", "weights"):
        if not isinstance(params.get(key), dict):
            raise UserError(f"gains file: section '{key}' is missing")
    g, p, w = params["gains"], params["plant"], params["weights"]
    plant = PlantParams(**{k: float(_floats(p, k, 1, "plant")[0]) for k in (*PARAMETER_NAMES, "g")})
    weights = DesignWeights(**{k: float(_floats(w, k, 1, "weights")[0]) for k in asdict(DesignWeights())})
    rate = float(_floats(g, "rate_hz", 1, "gains")[0])
    if rate <= 0:
        raise UserError(f"gains file: gains.rate_hz must be positive, got {rate}")
    design = design_continuous(plant, weights)
    dt = 1.0 / rate
    every_tick = observer_gain(design, dt, float(np.sqrt(design.rn / dt)))
    scalars = {
        k: float(_floats(g, k, 1, "gains")[0]) for k in ("u_trim", "hover_thrust_n", "thrust_max_n", "anti_windup_gain")
    }
    # optional (older files lack it): the reference prefilter time constant, 0 = plain feed-forward
    ref_tc = float(_floats(g, "ref_time_constant_s", 1, "gains")[0]) if "ref_time_constant_s" in g else 0.0
    if ref_tc < 0:
        raise UserError(f"gains file: gains.ref_time_constant_s must be >= 0, got {ref_tc}")
    return DigitalGains(
        rate_hz=rate,
        ref_time_constant_s=ref_tc,
        dt=dt,
        phi=_floats(g, "phi", 9, "gains").reshape(3, 3),
        gamma=_floats(g, "gamma", 3, "gains"),
        kd=_floats(g, "kd", 4, "gains"),
        k_continuous=_floats(g, "k_continuous", 4, "gains"),
        kf_continuous=_floats(g, "kf_continuous", 3, "gains"),
        observer_every_tick=every_tick,
        plant=plant,
        weights=weights,
        **scalars,
    )


def load_gains_file(path: str | Path) -> DigitalGains:
    from altitude_lqg.core.yamlio import read_yaml

    data = read_yaml(path, "gains file")
    return gains_from_dict(data)


__all__ = [
    "ESTIMATORS",
    "ObserverGain",
    "gains_file_estimator",
    "gains_from_dict",
    "gains_to_dict",
    "load_gains_file",
    "write_gains_file",
]
