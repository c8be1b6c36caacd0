"""Identification from bags of simulated closed-loop flights with known, non-nominal plants.

Targets of issue 4: Tmax/m within 1 %, zeta/m within 5 %, tau within 10 %; where the data cannot
resolve tau, its 95 % interval contains the truth and the output says tau is poorly determined.
GPS (1 m noise at 5 Hz) cannot pin zeta/m to 5 % in a 40 s flight either; there the same rule as for
tau applies (interval contains the truth, flagged), and the test says so rather than hiding it.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from altitude_lqg.cli import identify as identification_cli
from altitude_lqg.identification.identify import (
    FlightData,
    _Problem,
    estimate_noise_std,
    fit_flight,
    load_flight,
    regularise_command_times,
)
from altitude_lqg.plant.model import PlantParams, load_plant
from altitude_lqg.plant.sensors import ONBOARD_SOURCES as SOURCES
from altitude_lqg.synthesis.design import design
from altitude_lqg.testing.synthetic_bags import simulate_flights, write_flight_bag

# inside the Table 1 box; outside it (every parameter); inside with a lag too short for 50 Hz baro
PLANTS = {
    "inside": PlantParams(m=1.9, tau=0.07, zeta=0.5, tmax=44.5),
    "outside": PlantParams(m=1.6, tau=0.14, zeta=0.2, tmax=46.5),
    "short_lag": PlantParams(m=1.7, tau=0.02, zeta=0.3, tmax=42.5),
}
# (storage, start time of the recording's clock): wall-clock epoch or sim time from 0
STORAGE = {"inside": ("sqlite3", 1_765_000_000.0), "outside": ("mcap", 0.0), "short_lag": ("mcap", 1_765_000_000.0)}
DURATION_S = 40.0


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    root = tmp_path_factory.mktemp("ident")
    flights = simulate_flights(list(PLANTS.values()), DURATION_S, "pressure", seed=11)
    out = {}
    for (name, _), flight in zip(PLANTS.items(), flights, strict=True):
        storage, start = STORAGE[name]
        out[name] = str(write_flight_bag(root / name, flight, storage, start_time_s=start))
    return out


@pytest.fixture(scope="module")
def hover_bag(tmp_path_factory: pytest.TempPathFactory) -> str:
    root = tmp_path_factory.mktemp("hover")
    (flight,) = simulate_flights([PLANTS["inside"]], 16.0, "pressure", seed=5, reference=lambda t: 3.0, z0_m=3.0)
    return str(write_flight_bag(root / "hover", flight, "sqlite3"))


def _rel(est: float, true: float) -> float:
    return abs(est / true - 1.0)


@pytest.mark.parametrize("name", list(PLANTS))
@pytest.mark.parametrize("source", SOURCES)
def test_parameters_recovered(bags: dict[str, str], name: str, source: str) -> None:
    p = PLANTS[name]
    fit = fit_flight(load_flight(bags[name], source), p.m, prior=PlantParams())
    assert fit.time_base == "header"
    assert _rel(fit.tmax_over_m.value, p.tmax / p.m) < 0.01
    assert _rel(fit.tmax.value, p.tmax) < 0.01  # with the true mass as the scale
    assert fit.tmax_over_m.ci95[0] < fit.tmax_over_m.value < fit.tmax_over_m.ci95[1]
    b = p.zeta / p.m
    if source == "gps" and fit.zeta_poorly_determined:
        assert fit.zeta_over_m.ci95[0] <= b <= fit.zeta_over_m.ci95[1]
        assert any("zeta/m is poorly determined" in w for w in fit.warnings)
    else:
        assert _rel(fit.zeta_over_m.value, b) < 0.05
    if fit.tau_poorly_determined:
        assert fit.tau.ci95[0] <= p.tau <= fit.tau.ci95[1]
        assert any("tau is poorly determined" in w for w in fit.warnings)
    else:
        assert _rel(fit.tau.value, p.tau) < 0.10


def test_lag_resolution_depends_on_source(bags: dict[str, str]) -> None:
    """A 20 ms lag is below what 50 Hz barometer altitude resolves; a 140 ms lag is resolved by
    pressure and SLAM; GPS resolves neither. Checks that both branches above are exercised."""
    short = fit_flight(load_flight(bags["short_lag"], "pressure"), 1.7)
    assert short.tau_poorly_determined
    long_p = fit_flight(load_flight(bags["outside"], "pressure"), 1.6)
    long_s = fit_flight(load_flight(bags["outside"], "slam"), 1.6)
    assert not long_p.tau_poorly_determined and not long_s.tau_poorly_determined
    gps = fit_flight(load_flight(bags["inside"], "gps"), 1.9)
    assert gps.tau_poorly_determined
    # a better sensor gives a narrower interval
    assert long_s.tau.ci95[1] - long_s.tau.ci95[0] < long_p.tau.ci95[1] - long_p.tau.ci95[0]


def test_cli_json_out_and_plots(bags: dict[str, str], tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "plant_identified.yaml"
    plots = tmp_path / "plots"
    names = ["inside", "outside"]
    rc = identification_cli.main(
        [bags[n] for n in names]
        + ["--source", "slam", "--mass", "1.75", "--out", str(out), "--plot", str(plots), "--json"]
    )
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    doc = json.loads(captured.out)
    assert [f["bag"] for f in doc["flights"]] == [bags[n] for n in names]
    for f, n in zip(doc["flights"], names, strict=True):
        p = PLANTS[n]
        for key in ("tau", "tmax_over_m", "zeta_over_m", "m", "tmax", "zeta"):
            assert math.isfinite(f[key]) and f[f"{key}_std"] >= 0
            lo, hi = f[f"{key}_ci95"]
            assert lo <= f[key] <= hi
        assert f["m"] == 1.75
        assert _rel(f["tmax"] / f["m"], p.tmax / p.m) < 0.01  # only the ratio is identifiable
        assert _rel(f["zeta"] / 1.75, p.zeta / p.m) < 0.05
    combined = doc["combined"]
    assert combined["flights"] == 2
    taus = sorted(f["tau"] for f in doc["flights"])
    assert combined["min"]["tau"] == taus[0] and combined["max"]["tau"] == taus[1]
    # the plant file is what `design --plant` reads
    box = load_plant(out)
    assert box.low.tau <= box.nominal.tau <= box.high.tau
    assert box.nominal.m == 1.75
    assert _rel(box.nominal.tau, combined["nominal"]["tau"]) < 1e-9
    gains = design(box.nominal)
    assert np.all(np.isfinite(gains.kd))
    pngs = sorted(p.name for p in plots.glob("*.png"))
    assert pngs == ["inside_fit.png", "outside_fit.png"]
    assert all((plots / p).stat().st_size > 10_000 for p in pngs)
    assert "[1/2]" in captured.err and "[2/2]" in captured.err  # progress on stderr


def test_cli_says_tau_poorly_determined(bags: dict[str, str], capsys: pytest.CaptureFixture[str]) -> None:
    rc = identification_cli.main([bags["short_lag"], "--source", "pressure", "--json"])
    captured = capsys.readouterr()
    assert rc == 0
    (flight,) = json.loads(captured.out)["flights"]
    assert flight["tau_poorly_determined"] is True
    lo, hi = flight["tau_ci95"]
    assert lo <= PLANTS["short_lag"].tau <= hi
    assert "tau is poorly determined" in captured.err
    # the plain report says it too
    assert identification_cli.main([bags["short_lag"]]) == 0
    assert "POORLY DETERMINED" in capsys.readouterr().out


def test_single_flight_plant_file_uses_interval(bags: dict[str, str], tmp_path) -> None:
    out = tmp_path / "one.yaml"
    assert identification_cli.main([bags["inside"], "--source", "slam", "--out", str(out)]) == 0
    box = load_plant(out)
    assert box.low.tau < box.nominal.tau < box.high.tau  # 95 % interval, not a zero-width box
    assert box.low.zeta < box.nominal.zeta < box.high.zeta


def test_hover_only_warns(hover_bag: str, capsys: pytest.CaptureFixture[str]) -> None:
    rc = identification_cli.main([hover_bag, "--json"])
    captured = capsys.readouterr()
    assert rc == 0
    (flight,) = json.loads(captured.out)["flights"]
    assert flight["excited"] is False
    assert any("does not excite" in w for w in flight["warnings"])
    assert "does not excite the dynamics" in captured.err
    assert flight["tau_poorly_determined"] is True
    # the trim still fixes Tmax/m
    p = PLANTS["inside"]
    assert _rel(flight["tmax_over_m"], p.tmax / p.m) < 0.01


def test_simulation_is_exact_against_direct_integration() -> None:
    """The vectorised modal simulation equals a plain state-space ZOH recursion (the reference)."""
    import scipy.linalg

    rng = np.random.default_rng(3)
    h, n = 1e-3, 4000
    t_u = np.arange(n) * h
    u = np.clip(0.4 + 0.3 * np.sign(np.sin(t_u * 3.0)) + 0.05 * rng.normal(size=n), 0, 1)
    tau, a, b, g = 0.05, 25.0, 0.3, 9.81
    t_y = np.arange(0.5, 3.9, 0.02)
    data = FlightData("ref", "pressure", t_u, u, t_y, np.zeros_like(t_y), "header")
    windows = np.arange(t_y.shape[0]).reshape(1, -1)
    problem = _Problem(data, windows, 0.02, 21, 1.0, 0.5, g)
    zp, vp, ap = problem._particular(tau, a, b, derivs=2)
    # reference: x = [z, v, f], f' = (u - f)/tau, v' = a f - g - b v, exact ZOH per step
    big = np.zeros((5, 5))
    big[:3, :3] = [[0, 1, 0], [0, -b, a], [0, 0, -1 / tau]]
    big[:3, 3] = [0, 0, 1 / tau]
    big[:3, 4] = [0, -g, 0]
    e = scipy.linalg.expm(big * h)
    x = np.array([0.0, 0.0, g / a])  # the particular solution starts with the thrust at hover
    states = [x]
    for k in range(n - 1):
        x = e[:3, :3] @ x + e[:3, 3] * u[k] + e[:3, 4]
        states.append(x)
    states = np.array(states)
    j = np.round(t_y / h).astype(int)
    assert np.max(np.abs(states[j, 0] - zp[0])) < 1e-9
    assert np.max(np.abs(states[j, 1] - vp[0])) < 1e-9
    assert np.max(np.abs(a * states[j, 2] - g - b * states[j, 1] - ap[0])) < 1e-9


def test_noise_estimate_follows_the_measurement() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(0, 30, 0.02)
    z = 3 * np.tanh(np.sin(0.7 * t) * 3)  # climbs and descents of several metres
    for sigma in (0.01, 0.05, 1.0):
        est = estimate_noise_std(z + rng.normal(0, sigma, t.shape))
        assert abs(est / sigma - 1) < 0.15


def test_thrust_gaps_drop_windows(bags: dict[str, str]) -> None:
    """Thrust messages lost by a recorder: windows over the gap are dropped, the rest still fit."""
    p = PLANTS["outside"]
    data = load_flight(bags["outside"], "slam")
    keep = (data.t_u < 20.0) | (data.t_u > 20.4)
    data.t_u, data.u = data.t_u[keep], data.u[keep]
    fit = fit_flight(data, p.m)
    assert any("fit windows dropped" in w for w in fit.warnings)
    assert fit.windows >= 2
    assert _rel(fit.tmax_over_m.value, p.tmax / p.m) < 0.01
    assert _rel(fit.zeta_over_m.value, p.zeta / p.m) < 0.05


def test_stamped_commands_give_the_command_times_of_a_bursty_recording(tmp_path) -> None:
    """thrust_setpoint's stamps are the ticks' times: a recorder that logs in batches of 40 ms changes
    nothing; without it the times are rebuilt from the message order (and the warning says so)."""
    p = PLANTS["inside"]
    (flight,) = simulate_flights([p], 30.0, "slam", seed=2)
    stamped = write_flight_bag(tmp_path / "stamped", flight, "mcap", stamped_commands=True, command_batch=40)
    plain = write_flight_bag(tmp_path / "plain", flight, "mcap", command_batch=40)
    exact, rebuilt = load_flight(stamped, "slam"), load_flight(plain, "slam")
    assert exact.info == {"thrust_topic": "/thrust_setpoint", "command_times": "header"}
    assert rebuilt.info == {"thrust_topic": "/thrust_cmd", "command_times": "rebuilt"}
    assert any("bursty" in w for w in rebuilt.warnings) and not any("bursty" in w for w in exact.warnings)
    np.testing.assert_allclose(exact.t_u, flight.t_s - flight.t_s[0], atol=1e-9)
    np.testing.assert_array_equal(exact.u, rebuilt.u)
    fit = fit_flight(exact, p.m)  # measured: tau -0.09 %, zeta/m -0.02 %
    assert _rel(fit.tau.value, p.tau) < 0.01 and _rel(fit.zeta_over_m.value, p.zeta / p.m) < 0.01
    assert _rel(fit_flight(rebuilt, p.m).tau.value, p.tau) > 0.1  # rebuilt times: +27 %
    # an explicit --thrust-topic is taken as given
    assert load_flight(stamped, "slam", "thrust_cmd").info["thrust_topic"] == "/thrust_cmd"


def test_bursty_command_log_times_are_rebuilt() -> None:
    """A recorder that drains its queue in batches stamps a batch with one (stale) time."""
    rng = np.random.default_rng(4)
    true = np.arange(20_000) * 1e-3
    groups = np.arange(true.shape[0]) // 7  # batches of 7 messages share the time of their first
    logged = true[groups * 7]
    logged[9_000:9_300] = logged[9_000]  # a stall of 0.3 s
    rebuilt, repeated = regularise_command_times(logged)
    assert repeated > 0.5
    assert np.all(np.diff(rebuilt) >= 0)
    assert np.max(np.abs(rebuilt - true)) < 0.004
    assert np.max(np.abs(logged - true)) > 0.2  # what the fit would have seen
    regular = true + rng.normal(0, 1e-5, true.shape)
    same, repeated = regularise_command_times(regular)
    assert repeated == 0.0 and same is regular
