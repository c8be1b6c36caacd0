"""Plant model of the paper, section 4.1: parameters (Table 1), linear design model, nonlinear plant.

    m z'' + zeta (z' - w) = T - m g          (7), w: vertical wind, drag acts on air-relative speed
    T' = (Tc Tmax - T) / tau, Tc in [0, 1]    (8)
    x_I' = r - y                              (9)

State of the plant: [z, z', T] (m, m/s, N); the design model adds the integrator state x_I.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import scipy.linalg

from altitude_lqg.core.errors import UserError

GRAVITY = 9.81
PARAMETER_NAMES = ("m", "tau", "zeta", "tmax")


@dataclass(frozen=True)
class PlantParams:
    """One plant: mass m [kg], thrust lag tau [s], damping zeta [kg/s], full thrust tmax [N]."""

    m: float = 1.7
    tau: float = 0.0487
    zeta: float = 0.4286
    tmax: float = 43.5417
    g: float = GRAVITY

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise UserError(f"plant parameter {f.name} must be a positive finite number, got {value!r}")

    @property
    def u_trim(self) -> float:
        """Normalised thrust command that balances gravity: m g / Tmax."""
        return self.m * self.g / self.tmax

    @property
    def hover_thrust_n(self) -> float:
        return self.m * self.g

    def as_dict(self) -> dict[str, float]:
        return {name: float(getattr(self, name)) for name in PARAMETER_NAMES}


@dataclass(frozen=True)
class PlantBox:
    """Table 1: nominal plant and the min/max box of identified parameters."""

    nominal: PlantParams
    low: PlantParams
    high: PlantParams

    def __post_init__(self) -> None:
        for name in PARAMETER_NAMES:
            lo, nom, hi = (getattr(p, name) for p in (self.low, self.nominal, self.high))
            if lo > hi:
                raise UserError(f"plant parameter {name}: min {lo} > max {hi}")
            if not lo <= nom <= hi:
                raise UserError(f"plant parameter {name}: nominal {nom} outside [min {lo}, max {hi}]")

    def corners(self) -> list[PlantParams]:
        """All 2^4 = 16 combinations of min and max values."""
        out = []
        for combo in itertools.product((0, 1), repeat=len(PARAMETER_NAMES)):
            values = {
                name: getattr(self.high if pick else self.low, name)
                for name, pick in zip(PARAMETER_NAMES, combo, strict=True)
            }
            out.append(PlantParams(g=self.nominal.g, **values))
        return out

    def sample(self, rng: np.random.Generator, n: int) -> list[PlantParams]:
        """n plants drawn uniformly inside the box."""
        lo = np.array([getattr(self.low, k) for k in PARAMETER_NAMES])
        hi = np.array([getattr(self.high, k) for k in PARAMETER_NAMES])
        draws = rng.uniform(lo, hi, size=(n, len(PARAMETER_NAMES)))
        return [
            PlantParams(g=self.nominal.g, **dict(zip(PARAMETER_NAMES, map(float, row), strict=True))) for row in draws
        ]

    def to_yaml_dict(self) -> dict:
        return {
            "plant": {
                "g": self.nominal.g,
                "nominal": self.nominal.as_dict(),
                "min": self.low.as_dict(),
                "max": self.high.as_dict(),
            }
        }


def _params_from(section: object, where: str, g: float) -> PlantParams:
    if not isinstance(section, dict):
        raise UserError(f"plant file: '{where}' must be a mapping with keys {', '.join(PARAMETER_NAMES)}")
    missing = [k for k in PARAMETER_NAMES if k not in section]
    if missing:
        raise UserError(f"plant file: '{where}' lacks {', '.join(missing)}")
    values = {}
    for k in PARAMETER_NAMES:
        try:
            values[k] = float(section[k])
        except (TypeError, ValueError):
            raise UserError(f"plant file: {where}.{k} is not a number: {section[k]!r}") from None
    return PlantParams(g=g, **values)


def load_plant(path: str | Path | None = None) -> PlantBox:
    """Read a plant file (config/plant.yaml layout); raises UserError with one line on bad input."""
    if path is None:
        from altitude_lqg.core.paths import config_file

        path = config_file("plant.yaml")
    from altitude_lqg.core.yamlio import read_yaml

    path = Path(path)
    data = read_yaml(path, "plant file")
    if not isinstance(data, dict) or not isinstance(data.get("plant"), dict):
        raise UserError(f"plant file {path} must have a top-level 'plant' mapping")
    plant = data["plant"]
    try:
        g = float(plant.get("g", GRAVITY))
    except (TypeError, ValueError):
        raise UserError(f"plant file: g is not a number: {plant.get('g')!r}") from None
    nominal = _params_from(plant.get("nominal"), "nominal", g)
    low = _params_from(plant.get("min", plant.get("nominal")), "min", g)
    high = _params_from(plant.get("max", plant.get("nominal")), "max", g)
    return PlantBox(nominal=nominal, low=low, high=high)


def linear_plant(p: PlantParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of eqs (7)-(8) in deviation from hover: x = [z, z', T - m g], u = Tc - u_trim, y = z."""
    a = np.array(
        [
            [0.0, 1.0, 0.0],
            [0.0, -p.zeta / p.m, 1.0 / p.m],
            [0.0, 0.0, -1.0 / p.tau],
        ]
    )
    b = np.array([[0.0], [0.0], [p.tmax / p.tau]])
    c = np.array([[1.0, 0.0, 0.0]])
    return a, b, c


def augmented_plant(p: PlantParams) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) with the integrator state x_I' = r - z appended (eq. 9): x = [z, z', T, x_I]."""
    a, b, c = linear_plant(p)
    aa = np.zeros((4, 4))
    aa[:3, :3] = a
    aa[3, :3] = -c[0]
    ba = np.vstack([b, [[0.0]]])
    return aa, ba


class NonlinearPlant:
    """The flying plant: eqs (7)-(8) with gravity, wind, Tc clipped to [0, 1] and ground contact.

    Vectorised over n plants (arrays of shape (n,)); the thrust command is held over each step
    (zero-order hold), so the linear part is integrated exactly with the matrix exponential.
    The vehicle cannot sink below z = 0: on the ground it rests (z = 0, z' >= 0).
    """

    def __init__(self, params: PlantParams | list[PlantParams], dt: float) -> None:
        plist = [params] if isinstance(params, PlantParams) else list(params)
        if dt <= 0 or not math.isfinite(dt):
            raise UserError(f"plant step must be positive, got {dt!r}")
        self.params = plist
        self.dt = dt
        n = len(plist)
        self.phi = np.empty((n, 3, 3))
        self.gam = np.empty((n, 3, 3))  # columns: Tc, g, w
        for i, p in enumerate(plist):
            a = np.array([[0.0, 1.0, 0.0], [0.0, -p.zeta / p.m, 1.0 / p.m], [0.0, 0.0, -1.0 / p.tau]])
            b = np.array([[0.0, 0.0, 0.0], [0.0, -1.0, p.zeta / p.m], [p.tmax / p.tau, 0.0, 0.0]])
            big = np.zeros((6, 6))
            big[:3, :3] = a * dt
            big[:3, 3:] = b * dt
            e = scipy.linalg.expm(big)
            self.phi[i] = e[:3, :3]
            self.gam[i] = e[:3, 3:]
        self.g = np.array([p.g for p in plist])
        self.state = np.zeros((n, 3))

    @property
    def n(self) -> int:
        return self.state.shape[0]

    def reset(
        self, z: float | np.ndarray = 0.0, v: float | np.ndarray = 0.0, thrust_n: float | np.ndarray | None = None
    ) -> None:
        """Set the state; thrust defaults to hover thrust when airborne and 0 on the ground."""
        self.state[:, 0] = np.maximum(z, 0.0)
        self.state[:, 1] = v
        if thrust_n is None:
            hover = np.array([p.m * p.g for p in self.params])
            thrust_n = np.where(self.state[:, 0] > 0, hover, 0.0)
        self.state[:, 2] = thrust_n

    def step(self, tc: float | np.ndarray, wind_mps: float | np.ndarray = 0.0) -> np.ndarray:
        """Advance one dt under thrust command tc (clipped to [0, 1]); returns the state (n, 3)."""
        # fmax ignores NaN, so a NaN command becomes 0 (as nan_to_num + clip did, at a fraction of the cost)
        u = np.fmin(np.fmax(np.asarray(tc, dtype=float), 0.0), 1.0)
        x = np.einsum("nij,nj->ni", self.phi, self.state)
        x += self.gam[:, :, 0] * u[..., None] if u.ndim else self.gam[:, :, 0] * u
        x += self.gam[:, :, 1] * self.g[:, None]
        x += (
            self.gam[:, :, 2] * np.asarray(wind_mps, dtype=float)[..., None]
            if np.ndim(wind_mps)
            else self.gam[:, :, 2] * wind_mps
        )
        grounded = x[:, 0] <= 0.0
        if grounded.any():
            x[grounded, 0] = 0.0
            x[grounded, 1] = np.maximum(x[grounded, 1], 0.0)
        self.state = x
        return x
