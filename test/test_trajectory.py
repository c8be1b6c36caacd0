"""The jerk-limited reference trajectory: limits, no overshoot, smooth re-planning, batch = scalar."""

import numpy as np
import pytest

from altitude_lqg.core.errors import UserError
from altitude_lqg.flight.trajectory import ReferenceTrajectory, TrajectoryLimits

DT = 1e-3


def fly(target_of_t, seconds: float, limits: TrajectoryLimits | None = None) -> dict[str, np.ndarray]:
    tr = ReferenceTrajectory(limits or TrajectoryLimits(), DT, 0.0)
    out = {k: [] for k in "rvaj"}
    for k in range(round(seconds / DT)):
        tr.step(target_of_t(k * DT))
        for key in "rvaj":
            out[key].append(getattr(tr, key))
    return {k: np.array(v) for k, v in out.items()}


@pytest.mark.parametrize("target", [1.0, 5.0, -2.0])
def test_steps_stay_inside_the_limits_and_do_not_overshoot(target: float) -> None:
    lim = TrajectoryLimits()
    f = fly(lambda t: target, 12.0, lim)
    assert abs(f["r"][-1] - target) < 1e-3
    overshoot = (f["r"].max() - target) if target > 0 else (target - f["r"].min())
    assert overshoot < 1e-9
    assert f["v"].max() <= lim.climb_rate_mps * (1 + 1e-4)
    assert f["v"].min() >= -lim.descent_rate_mps * (1 + 1e-4)
    assert np.abs(f["a"]).max() <= lim.accel_mps2 + 1e-12
    # position, velocity and acceleration are continuous: each tick moves them by a bounded amount
    assert np.abs(np.diff(f["a"])).max() <= 40.0 * DT


def test_a_new_setpoint_mid_trajectory_replans_smoothly() -> None:
    f = fly(lambda t: 5.0 if t < 1.5 else 1.0, 12.0)
    assert abs(f["r"][-1] - 1.0) < 1e-3
    assert np.abs(np.diff(f["v"])).max() <= TrajectoryLimits().accel_mps2 * DT * 1.001
    assert f["r"].max() < 5.0  # it turned round before reaching the old target


def test_batch_equals_scalar() -> None:
    targets = np.array([1.0, -0.5, 3.0])
    batch = ReferenceTrajectory(TrajectoryLimits(), DT, np.zeros(3))
    single = [ReferenceTrajectory(TrajectoryLimits(), DT, 0.0) for _ in targets]
    for _ in range(3000):
        batch.step(targets)
        for tr, tgt in zip(single, targets, strict=True):
            tr.step(float(tgt))
    assert np.allclose(batch.r, [tr.r for tr in single], atol=1e-12)
    assert np.allclose(batch.a, [tr.a for tr in single], atol=1e-12)


@pytest.mark.parametrize("field", ["climb_rate_mps", "descent_rate_mps", "accel_mps2", "jerk_mps3"])
def test_non_positive_limits_are_refused(field: str) -> None:
    with pytest.raises(UserError, match=field):
        TrajectoryLimits(**{field: 0.0})


@pytest.mark.parametrize("margin", [0.0, 0.2, 0.5])
def test_the_reference_cruises_at_the_limits_less_the_margin(margin: float) -> None:
    """A long step climbs at (1 - rate_margin) of the climb limit and descends likewise; the pole (so a step
    too short to reach the cruise rate) is the limits', whatever the margin."""
    lim = TrajectoryLimits(rate_margin=margin)
    up = fly(lambda t: 20.0, 20.0, lim)
    down = fly(lambda t: -20.0, 30.0, lim)
    assert up["v"].max() == pytest.approx(lim.climb_rate_mps * (1 - margin), rel=1e-4)
    assert down["v"].min() == pytest.approx(-lim.descent_rate_mps * (1 - margin), rel=1e-4)
    assert lim.pole == TrajectoryLimits(rate_margin=0.0).pole
    short = fly(lambda t: 0.3, 5.0, lim)
    assert np.array_equal(short["r"], fly(lambda t: 0.3, 5.0, TrajectoryLimits(rate_margin=0.0))["r"])


@pytest.mark.parametrize("margin", [-0.1, 0.95, float("nan")])
def test_a_rate_margin_outside_its_range_is_refused(margin: float) -> None:
    with pytest.raises(UserError, match="rate_margin"):
        TrajectoryLimits(rate_margin=margin)
