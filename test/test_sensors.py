"""The one sensor conversion (sensors.py): validity rules, frame origins, scalar and vectorised forms agree."""

from __future__ import annotations

import math

import numpy as np
import pytest

from altitude_lqg.core.errors import UserError
from altitude_lqg.plant.sensors import (
    GpsConverter,
    PressureConverter,
    SlamConverter,
    altitude_series,
    altitude_to_pressure_pa,
    gps_home,
)


def test_pressure_converter_reference_and_rejections():
    conv = PressureConverter()
    p0 = 97000.0
    assert conv(p0) == 0.0  # first valid sample defines altitude 0
    p10 = float(altitude_to_pressure_pa(10.0, p0))
    assert conv(p10) == pytest.approx(10.0, abs=1e-9)
    assert conv(math.nan) == "non_finite"
    assert conv(math.inf) == "non_finite"
    assert conv(-5.0) == "out_of_range"
    assert conv(5e6) == "out_of_range"
    fixed = PressureConverter(101325.0)
    assert fixed(float(altitude_to_pressure_pa(3.0, 101325.0))) == pytest.approx(3.0, abs=1e-9)
    with pytest.raises(UserError):
        PressureConverter(-1.0)


def test_gps_converter_home_averaging_and_rejections():
    conv = GpsConverter(home_samples=3)
    assert conv(0, 350.0) == "initialising"
    assert conv(0, 352.0) == "initialising"
    assert conv(0, 351.0) == pytest.approx(0.0)  # home = mean of the first 3 fixes = 351
    assert conv(0, 353.5) == pytest.approx(2.5)
    assert conv(-1, 353.5) == "no_fix"
    assert conv(0, math.nan) == "non_finite"
    assert conv(0, 1e9) == "out_of_range"


def test_slam_converter_origin():
    conv = SlamConverter()
    assert conv(4.0) == 0.0
    assert conv(5.5) == pytest.approx(1.5)
    assert conv(math.nan) == "non_finite"
    assert conv(2e4) == "out_of_range"


def _scalar(source: str, values: np.ndarray) -> tuple[list[float | str], float]:
    """The node's converter over a sequence; GPS status -1 where the value is NaN (how bags read no-fix)."""
    conv = {"pressure": PressureConverter(), "gps": GpsConverter(), "slam": SlamConverter()}[source]
    out = [conv(-1 if math.isnan(v) else 0, v) if source == "gps" else conv(v) for v in values]
    origin = {"pressure": "reference_pa", "gps": "home_m", "slam": "origin_m"}[source]
    return out, getattr(conv, origin)


@pytest.mark.parametrize(
    ("source", "base", "bad"),
    [
        # zero, negative and out-of-range pressures (the identification once took anything > 0)
        ("pressure", 97_000.0, [math.nan, math.inf, 0.0, -5.0, 500.0, 3e5]),
        ("gps", 412.0, [math.nan, math.inf, 3e4, -3e4]),
        ("slam", 1.5, [math.nan, -math.inf, 2e4]),
    ],
)
def test_vectorised_conversion_equals_the_node_converter(source: str, base: float, bad: list[float]):
    rng = np.random.default_rng(1)
    if source == "pressure":
        values = altitude_to_pressure_pa(rng.normal(3.0, 2.0, 200), base)
    else:
        values = base + rng.normal(3.0, 2.0, 200)
    values = np.asarray(values, dtype=float)
    values[[0, 3, 17, 50, 120, 199][: len(bad)]] = bad  # a bad first sample must not become the origin
    z, valid, origin = altitude_series(source, values)
    scalar, scalar_origin = _scalar(source, values)
    assert origin == scalar_origin
    rejected = [isinstance(s, str) and s != "initialising" for s in scalar]
    np.testing.assert_array_equal(~valid, rejected)
    assert int((~valid).sum()) == len(bad)
    numeric = [i for i, s in enumerate(scalar) if not isinstance(s, str)]
    # the node's GPS returns no altitude while it averages home; from then on both give the same
    assert len(numeric) == int(valid.sum()) - (9 if source == "gps" else 0)
    np.testing.assert_allclose(z[numeric], [scalar[i] for i in numeric], rtol=0, atol=1e-12)
    assert np.all(np.isnan(z[~valid]))


def test_gps_home_is_the_mean_of_the_first_ten_fixes():
    fixes = np.array([400.0, 402.0] * 5 + [450.0])
    assert gps_home(fixes) == pytest.approx(401.0)
    assert gps_home(fixes[:3]) == pytest.approx(1202.0 / 3)  # fewer than ten: all of them
    z, _, home = altitude_series("gps", fixes)
    assert home == pytest.approx(401.0)
    assert z[-1] == pytest.approx(49.0)


def test_no_valid_sample_is_a_user_error():
    with pytest.raises(UserError, match="no valid pressure sample"):
        altitude_series("pressure", np.array([0.0, -1.0, math.nan]))
    with pytest.raises(UserError, match="unknown altitude source"):
        altitude_series("sonar", np.array([1.0]))
