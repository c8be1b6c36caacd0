"""Identification from PX4 flights (issue 11): ULog files and bridge bags the suite writes itself.

A 6 s hop (take-off to 2 m, land) of a known plant is flown in the package's closed loop with PX4's
local position in the loop, a tilted attitude (roll/pitch up to 8 deg) and the thrust curve
THR_MDL_FAC = 0.3, and written as PX4 logs it: a ULog (test/px4_fixtures.ULogWriter, after the
format spec; pyulog reads it) and bags (mcap, sqlite3) of px4_msgs types from test/px4_msgs/msg.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
from px4_fixtures import (
    BAG_TOPICS,
    simulate_px4_flight,
    with_attitude_setpoint_thrust,
    write_px4_bag,
    write_ulog,
)
from pyulog import ULog

from altitude_lqg import identification_cli
from altitude_lqg.identification import fit_flight
from altitude_lqg.model import GRAVITY, PlantParams
from altitude_lqg.px4_logs import (
    inverse_thrust_curve,
    load_px4_flight,
    thrust_curve,
    undo_resets,
    vertical_factor,
)

PLANT = PlantParams(m=1.8, tau=0.06, zeta=0.45, tmax=44.0)
FACTOR = 0.3


@pytest.fixture(scope="module")
def hop(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("px4")
    flight = simulate_px4_flight(PLANT, thrust_model_factor=FACTOR)
    logs = {
        "ulog": write_ulog(root / "hop.ulg", flight),
        "mcap": write_px4_bag(root / "hop_mcap", flight, "mcap"),
        "sqlite3": write_px4_bag(root / "hop_sqlite3", flight, "sqlite3"),
    }
    return flight, logs


def identify(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = identification_cli.main(list(argv))
        except SystemExit as exc:  # argparse
            rc = int(exc.code)
    return rc, out.getvalue(), err.getvalue()


def test_pyulog_reads_the_written_ulog(hop) -> None:
    flight, logs = hop
    ulog = ULog(str(logs["ulog"]))
    assert ulog.initial_parameters["THR_MDL_FAC"] == pytest.approx(FACTOR, abs=1e-7)
    assert ulog.msg_info_dict["sys_name"] == "PX4"
    lp = ulog.get_dataset("vehicle_local_position").data
    assert lp["z"].shape[0] == len(flight.messages["VehicleLocalPosition"])
    assert lp["z_reset_counter"].max() == 1 and lp["delta_z"].max() == pytest.approx(0.0)
    sp = ulog.get_dataset("vehicle_thrust_setpoint").data
    np.testing.assert_array_equal(sp["xyz[2]"], [f["xyz"][2] for _, f in flight.messages["VehicleThrustSetpoint"]])


def test_thrust_curve_tilt_and_resets() -> None:
    u = np.linspace(0, 1, 11)
    np.testing.assert_allclose(inverse_thrust_curve(thrust_curve(u, 0.4), 0.4), u, atol=1e-12)
    rng = np.random.default_rng(2)
    roll, pitch, yaw = rng.uniform(-0.5, 0.5, (3, 50))
    cr, sr, cp, sp = np.cos(roll / 2), np.sin(roll / 2), np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    w, x = cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy
    y, z = cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy
    q = np.stack([w, x, y, z], 1)
    np.testing.assert_allclose(vertical_factor(3.0 * q), np.cos(roll) * np.cos(pitch), atol=1e-12)
    z = np.array([-1.0, -1.1, -0.4, -0.5, 0.2])  # resets of +0.7 twice
    np.testing.assert_allclose(undo_resets(z, [0, 0, 1, 1, 2], [0, 0, 0.7, 0.7, 0.7]), [-1, -1.1, -1.1, -1.2, -1.2])


@pytest.mark.parametrize("kind", ["ulog", "mcap", "sqlite3"])
def test_hop_is_identified(hop, kind: str, tmp_path: Path) -> None:
    flight, logs = hop
    extra = [] if kind == "ulog" else ["--thrust-model-factor", str(FACTOR)]  # a bag has no parameters
    rc, out, err = identify(str(logs[kind]), "--mass", str(PLANT.m), "--json", "--plot", str(tmp_path), *extra)
    assert rc == 0, err
    (f,) = json.loads(out)["flights"]
    assert f["short_flight"] is True and "short flight" in err
    assert f["input"]["thrust_model_factor"] == pytest.approx(FACTOR)
    assert ("THR_MDL_FAC" if kind == "ulog" else "--thrust-model-factor") in f["input"]["thrust_model_from"]
    topic = "vehicle_local_position" if kind == "ulog" else BAG_TOPICS["VehicleLocalPosition"]
    assert f["input"]["altitude_topic"] == topic
    # Tmax/m against the hover thrust in the log (issue 11's target: 5 %) and the truth, with intervals
    a = f["tmax_over_m"]
    assert abs(a / (GRAVITY / flight.hover_force) - 1) < 0.05
    assert abs(a / (PLANT.tmax / PLANT.m) - 1) < 0.005
    lo, hi = f["tmax_over_m_ci95"]
    assert lo <= PLANT.tmax / PLANT.m <= hi and hi - lo < 0.01 * a
    for key, true, tol in (("tau", PLANT.tau, 0.10), ("zeta_over_m", PLANT.zeta / PLANT.m, 0.10)):
        lo, hi = f[f"{key}_ci95"]
        assert lo <= true <= hi, (key, f[key], lo, hi)
        if not f[f"{key.split('_')[0]}_poorly_determined"]:
            assert abs(f[key] / true - 1) < tol, (key, f[key])
    assert not f["tau_poorly_determined"]  # 50 Hz, 1 cm over 4.5 s resolve the lag (+-8 % measured)
    # the model reproduces the logged climb and descent
    assert f["rms_v_mps"] < 0.05 and f["rms_z_m"] < 0.02
    (png,) = tmp_path.glob("*.png")
    assert png.stat().st_size > 10_000


def test_bag_without_thrust_model_says_which_was_used(hop) -> None:
    _, logs = hop
    rc, out, err = identify(str(logs["mcap"]), "--mass", str(PLANT.m))
    assert rc == 0, err
    assert "THR_MDL_FAC = 0 (default (no THR_MDL_FAC in the bag" in out
    assert "RMS" in out and "SHORT FLIGHT" in out


@pytest.mark.parametrize("source", ["air_data", "sensor_baro"])
def test_barometer_sources(hop, source: str) -> None:
    _, logs = hop
    loaded = [load_px4_flight(logs[k], source, thrust_model_factor=FACTOR) for k in ("ulog", "sqlite3")]
    fits = [fit_flight(data, PLANT.m) for data in loaded]
    for fit in fits:
        assert abs(fit.tmax_over_m.value / (PLANT.tmax / PLANT.m) - 1) < 0.02
        assert fit.tmax_over_m.ci95[0] <= PLANT.tmax / PLANT.m <= fit.tmax_over_m.ci95[1]
        assert fit.zeta_poorly_determined and fit.tau_poorly_determined  # 5 cm of baro noise over 4.6 s
    # float32 in both logs: the same figures from ULog and bag
    assert fits[0].tmax_over_m.value == pytest.approx(fits[1].tmax_over_m.value, rel=1e-6)


def test_altitude_is_continuous_across_the_reset(hop) -> None:
    flight, logs = hop
    data = load_px4_flight(logs["ulog"])
    tm, _, ys = flight.synthetic.samples["slam"]
    np.testing.assert_allclose(data.y, ys - ys[0], atol=2e-6)  # float32 in the log
    assert data.time_base == "px4"
    np.testing.assert_allclose(data.t_y, tm - flight.synthetic.t_s[0], atol=1.5e-6)  # microseconds


@pytest.mark.parametrize(
    ("argv", "reason"),
    [
        (["--source", "gps"], "is not one of a PX4 log's"),
        (["--thrust-model-factor", "1.5"], "must be in [0, 1]"),
        (["--altitude-topic", "vehicle_gps_position"], "has no topic 'vehicle_gps_position'"),
    ],
)
def test_bad_px4_options(hop, argv: list[str], reason: str) -> None:
    _, logs = hop
    rc, out, err = identify(str(logs["ulog"]), *argv)
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1 and reason in err, err


def test_px4_options_on_a_ros_bag_are_refused(tmp_path: Path) -> None:
    rc, _, err = identify(str(tmp_path), "--source", "local_position")
    assert rc == 2 and "not a PX4 log" in err


def test_damaged_ulog_never_a_traceback(hop, tmp_path: Path) -> None:
    _, logs = hop
    data = logs["ulog"].read_bytes()
    outcomes = set()
    for frac in (0.0005, 0.01, 0.3, 0.7, 0.97):
        cut = tmp_path / f"cut_{frac}.ulg"
        cut.write_bytes(data[: int(len(data) * frac)])
        rc, out, err = identify(str(cut), "--json")
        assert "Traceback" not in err and rc in (0, 2), (frac, err)
        if rc == 2:
            assert len(err.strip().splitlines()) == 1 and out == ""
        else:
            assert all(math.isfinite(v) for v in json.loads(out)["flights"][0]["tmax_over_m_ci95"])
        outcomes.add(rc)
    assert 2 in outcomes  # a header-only file cannot be identified


def test_thrust_from_the_attitude_setpoint(hop, tmp_path: Path) -> None:
    """A log without vehicle_thrust_setpoint: thrust_body[2] of vehicle_attitude_setpoint, same fit."""
    flight, logs = hop
    older = write_ulog(tmp_path / "older.ulg", with_attitude_setpoint_thrust(flight))
    data = load_px4_flight(older)
    assert data.info["thrust_topic"] == "vehicle_attitude_setpoint"
    fit, ref = fit_flight(data, PLANT.m), fit_flight(load_px4_flight(logs["ulog"]), PLANT.m)
    assert fit.tmax_over_m.value == pytest.approx(ref.tmax_over_m.value, rel=1e-12)
    assert fit.tau.value == pytest.approx(ref.tau.value, rel=1e-9)


def test_short_flight_intervals_hold_the_truth(tmp_path: Path) -> None:
    """10 hops of plants from the Table 1 box, each through a ULog: the single-window intervals
    hold the truth (measured: 10, 9 and 10 of 10 for tau, Tmax/m, zeta/m; 39 of 40 each in a longer run)."""
    from altitude_lqg.model import load_plant

    held = {"tau": 0, "tmax_over_m": 0, "zeta_over_m": 0}
    plants = load_plant().sample(np.random.default_rng(5), 10)
    for i, p in enumerate(plants):
        log = write_ulog(tmp_path / f"hop{i}.ulg", simulate_px4_flight(p, seed=100 + i))
        fit = fit_flight(load_px4_flight(log), p.m)
        assert fit.short_flight
        for name, true in (("tau", p.tau), ("tmax_over_m", p.tmax / p.m), ("zeta_over_m", p.zeta / p.m)):
            lo, hi = getattr(fit, name).ci95
            held[name] += lo <= true <= hi
    assert all(n >= 9 for n in held.values()), held


def test_px4_bag_without_thrust_or_attitude(hop, tmp_path: Path) -> None:
    flight, _ = hop
    no_thrust = {k: v for k, v in BAG_TOPICS.items() if k != "VehicleThrustSetpoint"}
    bag = write_px4_bag(tmp_path / "no_thrust", flight, "mcap", topics=no_thrust)
    rc, out, err = identify(str(bag))
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1, err
    assert "has no thrust topic (px4_msgs/msg/VehicleThrustSetpoint or px4_msgs/msg/VehicleAttitudeSetpoint" in err
    level = {k: v for k, v in BAG_TOPICS.items() if k != "VehicleAttitude"}
    bag = write_px4_bag(tmp_path / "no_attitude", flight, "sqlite3", topics=level)
    rc, out, err = identify(str(bag), "--thrust-model-factor", str(FACTOR), "--json")
    assert rc == 0 and "thrust taken as vertical" in err
    (f,) = json.loads(out)["flights"]
    assert f["input"]["attitude_topic"] is None
    # without the tilt the vertical force is overstated by about 1 / mean(cos roll cos pitch): Tmax/m low
    assert -0.0125 < f["tmax_over_m"] / (PLANT.tmax / PLANT.m) - 1 < -0.0075  # measured -0.98 %
