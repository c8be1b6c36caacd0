"""Issue 10's manoeuvre targets on every Table 1 corner, with the default fused design and every source
present (the controller's defaults): 5 m steps up and down, and a landing from a 2 m hover."""

import numpy as np
import pytest

from altitude_lqg.core.errors import UserError
from altitude_lqg.evaluation.fused_loop import arrival_time, first_time, settle_time
from altitude_lqg.flight.controller import FLIGHT, LANDED, FlightLimits
from altitude_lqg.flight.trajectory import TrajectoryLimits
from altitude_lqg.plant.model import load_plant
from altitude_lqg.sim.closed_loop import simulate_fused
from altitude_lqg.synthesis.design import FUSED_WEIGHTS, design

BOX = load_plant()
CORNERS = BOX.corners()


@pytest.fixture(scope="module")
def gains():
    return design(BOX.nominal, FUSED_WEIGHTS)


def test_5m_steps_up_and_down_on_every_corner(gains) -> None:
    """Take-off to 2 m, a 5 m step up at 12 s and down at 24 s (issue 10's targets): in the steps no command
    at an in-flight limit, overshoot <= 10 % (5 % nominal), within 5 cm 1 s after each step's trajectory
    ends, climb and descent within the trajectory's 1.5 / 1.0 m/s. The reference cruises at 80 % of them
    (``rate_margin``), the slow motors' overshoot of the reference's rate (the next test), and keeps within
    1.5 cm of the estimate (``tracking_leash_m``, default 0.015 m): at 5 cm one heavy corner arrived 5 cm
    behind and was within 5 cm only 1.37 s after the step down's trajectory."""
    up_s, down_s, end_s = 12.0, 24.0, 36.0
    plants = [BOX.nominal, *CORNERS]

    def setpoint(t: float) -> float:
        return 0.0 if t < 1.0 else 7.0 if up_s <= t < down_s else 2.0

    res = simulate_fused(plants, gains, end_s, setpoint, seed=5)
    t, z, u = res.t, res.z, res.u
    flying = (res.extra["phase"] == FLIGHT) & (t >= up_s)[None, :]
    lim = FlightLimits()
    at_limit = flying & ((u <= lim.min_flight_thrust + 1e-9) | (u >= lim.max_flight_thrust - 1e-9))
    up = (t >= up_s) & (t < down_s)
    down = t >= down_s
    over_up = (z[:, up].max(axis=1) - 7.0) / 5.0
    over_down = (2.0 - z[:, down].min(axis=1)) / 5.0
    settle_up = settle_time(z, t, arrival_time(t, res.extra["r_traj"], 7.0, up_s), down_s, 7.0, 0.05)
    settle_down = settle_time(z, t, arrival_time(t, res.extra["r_traj"], 2.0, down_s), end_s, 2.0, 0.05)
    climb = res.v[:, up].max(axis=1)
    descent = -res.v[:, down].min(axis=1)
    traj = TrajectoryLimits()
    print(
        f"\n5 m steps, nominal + 16 corners: samples at a limit {int(at_limit.sum())}; overshoot up "
        f"{over_up.max():.1%} (nominal {over_up[0]:.1%}), down {over_down.max():.1%}; within 5 cm after "
        f"{np.nanmax(settle_up):.2f} / {np.nanmax(settle_down):.2f} s; climb {climb.max():.2f} m/s, descent "
        f"{descent.max():.2f} m/s; command {u[flying].min():.3f}-{u[flying].max():.3f}"
    )
    assert at_limit.sum() == 0
    assert over_up[0] <= 0.05 and over_down[0] <= 0.05  # the targets
    assert over_up.max() <= 0.10 and over_down.max() <= 0.10
    # measured (seed 5, offline: the same on every run): up 0.3 % (nominal 0.1 %), down 0.4 %
    assert over_up[0] <= 0.002 and over_up.max() <= 0.005 and over_down.max() <= 0.005
    assert np.all(settle_up <= 1.0)  # NaN (never settled) fails too; measured 0 s
    assert np.all(settle_down <= 1.0)  # measured 0 s
    assert climb.max() <= traj.climb_rate_mps and descent.max() <= traj.descent_rate_mps  # measured 1.45, 0.98


def test_the_slow_motors_climb_too_fast_because_of_their_lag() -> None:
    """Why the reference cruises below the climb limit (``rate_margin``, README): with no margin the
    slow-motor corners (tau 0.119 s against the design's 0.049) climb above the trajectory's 1.5 m/s
    because the filter's thrust model lags less than their motors; the same plants flown with a design for
    their own tau, or on a gentler trajectory (1.5 m/s^2), climb within 5 % of it; with the default margin
    within the limit."""
    import dataclasses

    slow = [p for p in CORNERS if p.tau > 0.1]

    def climb(plants, gains, trajectory=None) -> np.ndarray:
        sp = lambda t: 0.0 if t < 1.0 else 7.0 if t >= 12.0 else 2.0  # noqa: E731
        res = simulate_fused(plants, gains, 20.0, sp, seed=5, trajectory=trajectory, record_every=10)
        return res.v[:, res.t >= 12.0].max(axis=1)

    nominal = design(BOX.nominal, FUSED_WEIGHTS)
    full = TrajectoryLimits(rate_margin=0.0)
    as_designed = climb(slow, nominal, full)
    assert len({p.tau for p in slow}) == 1  # Table 1's slow corners share one tau: one design for them
    own_tau = climb(slow, design(dataclasses.replace(BOX.nominal, tau=slow[0].tau), FUSED_WEIGHTS), full)
    gentle = climb(slow, nominal, TrajectoryLimits(accel_mps2=1.5, rate_margin=0.0))
    margin = climb(slow, nominal)
    print(
        f"\nslow-motor corners, 5 m step: climb {as_designed.max():.3f} m/s with the design's tau, "
        f"{own_tau.max():.3f} with their own, {gentle.max():.3f} at 1.5 m/s^2, {margin.max():.3f} with the "
        "default rate margin"
    )
    assert as_designed.max() > 1.7  # measured 1.755
    assert own_tau.max() <= 1.59 and gentle.max() <= 1.54  # measured 1.570, 1.521
    assert margin.max() <= 1.45  # measured 1.422


def test_the_heavy_corners_take_off_figures_are_one_noise_realisation(gains) -> None:
    """The report flies each corner with one noise stream. The eight heaviest corners (m 2.45) with 16 noise
    streams each, every source fused: no take-off command at the in-flight maximum and within 5 cm 1 s
    after the take-off trajectory (issue 10's targets). With the take-off climbing at the trajectory's 3
    m/s^2 (before ``takeoff_accel_mps2``) the slow-motor ones with the weaker motors put commands at the
    maximum in a quarter of the streams, while d learnt the weight at lift-off, and the fast-motor ones
    with little drag settled only 2.1 s after the trajectory."""
    heavy = [p for p in CORNERS if p.m == max(c.m for c in CORNERS)]
    n = 16
    plants = [p for p in heavy for _ in range(n)]
    res = simulate_fused(
        plants, gains, 14.0, lambda t: 0.0 if t < 1.0 else 2.0, seed=0, noise_seeds=[[7, i] for i in range(len(plants))]
    )
    t, u, phase = res.t, res.u, res.extra["phase"]
    at_max = (phase == FLIGHT) & (u >= FlightLimits().max_flight_thrust - 1e-9)
    hits = (at_max.sum(axis=1) > 0).reshape(len(heavy), n).sum(axis=1)
    end = arrival_time(t, res.extra["r_traj"], 2.0, 1.0)
    trim = settle_time(res.z, t, end, 14.0, 2.0, 0.05).reshape(len(heavy), n)
    weak_slow = np.array([p.tau > 0.1 and p.tmax < 42.0 for p in heavy])
    print(
        f"\nheavy corners x {n} noise streams: streams at the in-flight maximum {hits.tolist()}, within 5 cm "
        f"after the take-off up to {np.nanmax(trim):.2f} s"
    )
    assert weak_slow.sum() == 2 and np.all(hits == 0)  # was 4 and 4 streams on the weak slow ones
    assert np.all(np.isfinite(trim)) and np.nanmax(trim) <= 0.9  # target 1 s; measured 0.78 s (was 2.06 s)


def test_landing_from_a_2m_hover_on_every_corner(gains) -> None:
    """A setpoint of 0 in a 2 m hover: on the ground and idling within 2 m / landing rate + 2 s, no bounce
    above 5 cm after the first touchdown, and the phase stays landed."""
    land_s, end_s = 14.0, 24.0
    lim = FlightLimits()
    res = simulate_fused(CORNERS, gains, end_s, lambda t: 2.0 if 1.0 <= t < land_s else 0.0, seed=6)
    t, z, phase = res.t, res.z, res.extra["phase"]
    after = t >= land_s
    landed = (phase == LANDED) & after[None, :]
    landing_s = first_time(landed, t) - land_s
    first_touch = np.argmax((z <= 0.0) & after[None, :], axis=1)
    bounce = np.array([z[i, k:].max() for i, k in enumerate(first_touch)])
    stays = np.array([np.all(phase[i, k:] == LANDED) for i, k in enumerate(np.argmax(landed, axis=1))])
    idle = np.array([np.all(res.u[i, k:] == lim.idle_thrust) for i, k in enumerate(np.argmax(landed, axis=1))])
    target = 2.0 / lim.landing_rate_mps + 2.0
    print(f"\nlanding from 2 m: {np.nanmax(landing_s):.2f} s (target {target:.2f} s), bounce {bounce.max():.3f} m")
    assert np.all(landing_s <= target)  # NaN (never landed) fails too
    assert bounce.max() <= 0.05 and stays.all() and idle.all()


@pytest.mark.parametrize("sources", [("gps",), ("gps", "pressure")], ids=["gps_alone", "gps_and_barometer"])
def test_gps_alone_takes_off_once_its_home_is_known(gains, sources) -> None:
    """The estimator passes the setpoint on once the reference has its ``frame_samples`` (10) fixes on the
    ground (the 10th arrives 1.9 s in: 5 Hz, 0.1 s late). With GPS alone the flight controller then waits
    until the GPS home is known to ``takeoff_frame_std_m`` (16 fixes: lift-off 3.2 s after the first fix,
    plus the spool-up), at most ``takeoff_frame_wait_s`` from then; with the barometer fused beside GPS it
    takes off at once."""
    def lift_off_s(flight: FlightLimits) -> float:
        res = simulate_fused(BOX.nominal, gains, 6.0, lambda t: 2.0 if t >= 0.5 else 0.0, sources=sources,
                             reference="gps", seed=2, flight=flight, record_every=10)
        return float(first_time(res.extra["phase"] == FLIGHT, res.t)[0])

    lim = FlightLimits()
    t_wait = lift_off_s(lim)
    t_cap = lift_off_s(FlightLimits(takeoff_frame_wait_s=1.0))
    print(f"\n{'+'.join(sources)}: lift-off at {t_wait:.2f} s (at most 1 s of waiting: {t_cap:.2f} s)")
    if sources == ("gps",):
        assert 3.2 + lim.spool_time_s <= t_wait <= 3.4 + lim.spool_time_s
        assert t_cap == pytest.approx(1.9 + 1.0 + lim.spool_time_s, abs=0.02)
    else:
        assert t_wait == t_cap == pytest.approx(1.9 + lim.spool_time_s, abs=0.02)


def test_the_take_off_climbs_at_its_own_acceleration_and_the_steps_at_the_trajectorys(gains) -> None:
    """The take-off trajectory accelerates at most at ``takeoff_accel_mps2`` until its plan arrives; a
    later step has the trajectory's full acceleration (``max_accel_mps2``); never above the trajectory's."""
    from altitude_lqg.estimation.fusion_filter import FusedFilter, FusionModel
    from altitude_lqg.flight.controller import FlightController
    from altitude_lqg.sim.closed_loop import default_fusion_noise

    model = FusionModel(gains.plant, gains.dt, default_fusion_noise())
    traj = TrajectoryLimits()

    def accelerations(lim: FlightLimits) -> tuple[float, float]:
        ctl = FlightController(gains, FusedFilter(model, "pressure"), traj, lim)
        acc = np.array([(ctl.tick(5.0 if k < 15000 else 6.0), ctl.traj.a)[1] for k in range(30000)])
        return float(acc[:15000].max()), float(acc[15000:].max())

    take_off, step = accelerations(FlightLimits())
    as_trajectory, _ = accelerations(FlightLimits(takeoff_accel_mps2=9.0))
    print(f"\ntake-off acceleration up to {take_off:.2f} m/s^2 ({as_trajectory:.2f} at the trajectory's), "
          f"the step's {step:.2f}")
    assert take_off <= FlightLimits().takeoff_accel_mps2 + 1e-9 and step > 1.9  # measured 1.38, 2.06
    assert 1.9 < as_trajectory <= traj.accel_mps2 + 1e-9
    with pytest.raises(UserError, match="takeoff_accel_mps2"):
        FlightLimits(takeoff_accel_mps2=0.0)


def test_the_braking_curve_takes_off_within_4_s_and_what_it_costs(gains) -> None:
    """``brake_fraction`` 0.5 (not the default): the trajectory brakes on a curve at half its acceleration
    instead of its linear law's tail. Take-off to 2 m, every source fused, 16 corners: the true altitude within
    5 cm of 2 m at most 3.4 s after the setpoint (issue 24's 4 s; the default's linear law: 5.1-6.0 s), but the
    heaviest corners' take-off reaches the in-flight maximum (why it is not the default)."""
    from altitude_lqg.flight.trajectory import TrajectoryLimits

    def flown(trajectory: TrajectoryLimits):
        res = simulate_fused(BOX.corners(), gains, 12.0, lambda t: 2.0 if t >= 1.0 else 0.0, seed=0, record_every=5,
                             trajectory=trajectory)
        out = (np.abs(res.z - 2.0) >= 0.05) & (res.t[None, :] >= 1.0)
        within = np.array([res.t[np.flatnonzero(o)[-1]] for o in out]) - 1.0
        return within, res.u.max()

    fast, u_fast = flown(TrajectoryLimits(brake_fraction=0.5))
    slow, u_slow = flown(TrajectoryLimits())
    print(f"\nbraking curve: within 5 cm after {fast.min():.2f}..{fast.max():.2f} s (u max {u_fast:.3f}); linear "
          f"law {slow.min():.2f}..{slow.max():.2f} s (u max {u_slow:.3f})")
    assert fast.max() <= 3.45 and slow.min() >= 5.0
    assert u_fast >= FlightLimits().max_flight_thrust - 1e-9 > u_slow
