"""Identification from PX4 flights (issues 11 and 27): ULog files and bags recorded next to the bridge,
both written by the suite itself (test/px4_fixtures.py).

Flights of a known plant are flown in the package's closed loop with PX4's local position in the loop,
a tilted attitude (roll/pitch up to 8 deg) and PX4's thrust chain: the logged setpoint c goes through
the inverse of PX4's THR_MDL_FAC curve to the motors, whose true curvature is 0.3. With THR_MDL_FAC 0.3
(right) the setpoint is linear in thrust; with 0 (wrong) a residual curvature 0.3 is left, which the
fit estimates. Bags hold only what a stock PX4 publishes over uXRCE-DDS plus the bridge's own
setpoints, with PX4's stamps in ROS time (UXRCE_DDS_SYNCT on) or since its boot (off).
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
    BridgeRecording,
    default_logger_profile,
    simulate_px4_flight,
    steps_reference,
    with_attitude_setpoint_thrust,
    write_bridge_bag,
    write_ulog,
)
from pyulog import ULog

from altitude_lqg.cli import identify as identification_cli
from altitude_lqg.identification.identify import fit_flight
from altitude_lqg.plant.model import GRAVITY, PlantParams
from altitude_lqg.px4.logs import (
    fit_px4_flight,
    flight_data,
    inverse_thrust_curve,
    load_px4_flight,
    read_px4,
    thrust_curve,
    undo_resets,
    vertical_factor,
)

PLANT = PlantParams(m=1.8, tau=0.06, zeta=0.45, tmax=44.0)
A_TRUE = PLANT.tmax / PLANT.m
MOTOR = 0.3  # the motors' true curvature
# 33 s of steps of 1-1.2 m around 2 m: thrust setpoints over about 0.35 of [0, 1] in the air
STEPS = steps_reference(
    [(0.3, 2.0), (4.0, 3.0), (8.0, 2.0), (12.0, 3.2), (16.0, 2.0), (20.0, 3.0), (24.0, 2.0), (28.0, 0.0)]
)
PILOT = ((13.5, 15.5),)  # a pilot in position mode: PX4 flies its own thrust, the bridge streams on


@pytest.fixture(scope="module")
def hop(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("px4")
    # PX4 flies the bridge's 100 Hz stream: every 10th command of the 1 kHz controller, held
    flight = simulate_px4_flight(PLANT, motor_curvature=MOTOR, thr_mdl_fac=MOTOR, command_hold_ticks=10)
    logs = {
        "ulog": write_ulog(root / "hop.ulg", flight),
        "mcap": write_bridge_bag(root / "hop_mcap", flight, storage="mcap"),
        "sqlite3": write_bridge_bag(root / "hop_sqlite3", flight, storage="sqlite3"),
    }
    return flight, logs


@pytest.fixture(scope="module")
def steps(tmp_path_factory: pytest.TempPathFactory):
    """The steps flight with THR_MDL_FAC right (0.3) and wrong (0), as ULogs and as bridge bags."""
    root = tmp_path_factory.mktemp("px4_steps")
    out = {}
    for fac in (MOTOR, 0.0):
        fl = simulate_px4_flight(PLANT, 33.0, seed=3, motor_curvature=MOTOR, thr_mdl_fac=fac, reference=STEPS,
                                 reset_at_s=12.5, command_hold_ticks=10)
        out[fac] = (fl, write_ulog(root / f"steps_{fac}.ulg", fl))
    return out


def identify(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = identification_cli.main(list(argv))
        except SystemExit as exc:  # argparse
            rc = int(exc.code)
    return rc, out.getvalue(), err.getvalue()


def rel(a: float, b: float) -> float:
    return a / b - 1.0


def test_pyulog_reads_the_written_ulog(hop) -> None:
    flight, logs = hop
    ulog = ULog(str(logs["ulog"]))
    assert ulog.initial_parameters["THR_MDL_FAC"] == pytest.approx(MOTOR, abs=1e-7)
    assert ulog.msg_info_dict["sys_name"] == "PX4"
    lp = ulog.get_dataset("vehicle_local_position").data
    assert lp["z"].shape[0] == len(flight.messages["VehicleLocalPosition"])
    assert lp["z_reset_counter"].max() == 1 and lp["delta_z"].max() == pytest.approx(0.0)
    sp = ulog.get_dataset("vehicle_thrust_setpoint").data
    np.testing.assert_array_equal(sp["xyz[2]"], [f["xyz"][2] for _, f in flight.messages["VehicleThrustSetpoint"]])
    assert ulog.get_dataset("hover_thrust_estimate").data["hover_thrust"].shape[0] == 60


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
    """A 6 s hop with THR_MDL_FAC right: the setpoint is linear in thrust; the hop cannot tell a curvature
    (said), Tmax/m from the hover trim is right."""
    flight, logs = hop
    rc, out, err = identify(str(logs[kind]), "--mass", str(PLANT.m), "--json", "--plot", str(tmp_path))
    assert rc == 0, err
    (f,) = json.loads(out)["flights"]
    assert f["short_flight"] is True and "short flight" in err
    assert f["input"]["thrust_model_factor"] == 0.0 and "not determined" in f["input"]["thrust_model_from"]
    assert "residual thrust curvature assumed 0" in err
    topic = "vehicle_local_position" if kind == "ulog" else BAG_TOPICS["VehicleLocalPosition"]
    assert f["input"]["altitude_topic"] == topic
    a = f["tmax_over_m"]
    assert abs(a / (GRAVITY / flight.hover_force) - 1) < 0.05  # issue 11's target against the log's hover
    lo, hi = f["tmax_over_m_ci95"]
    assert lo <= A_TRUE <= hi and hi - lo < 0.01 * a
    assert abs(rel(a, A_TRUE)) < 0.005
    if kind == "ulog":
        assert abs(f["input"]["hover_thrust_check"]) < 0.01  # g / PX4's hover thrust estimate agrees
        assert "not applied again" in f["input"]["thr_mdl_fac_note"]
    else:
        assert "UXRCE_DDS_SYNCT on" in f["input"]["clock"] and "used as they are" in f["input"]["clock"]
    for key, true, tol in (("tau", PLANT.tau, 0.10), ("zeta_over_m", PLANT.zeta / PLANT.m, 0.10)):
        lo, hi = f[f"{key}_ci95"]
        assert lo <= true <= hi, (key, f[key], lo, hi)
        if not f[f"{key.split('_')[0]}_poorly_determined"]:
            assert abs(f[key] / true - 1) < tol, (key, f[key])
    assert f["rms_v_mps"] < 0.05 and f["rms_z_m"] < 0.02
    (png,) = tmp_path.glob("*.png")
    assert png.stat().st_size > 10_000


def test_thr_mdl_fac_right_and_wrong(steps) -> None:
    """Issue 27, item 1: PX4's setpoint is taken as linear in thrust and the residual curvature estimated.
    True motor curvature 0.3: THR_MDL_FAC 0.3 leaves none, THR_MDL_FAC 0 leaves 0.3. Applying the log's
    THR_MDL_FAC again (what identify did) or assuming no curvature when one is left is measured too."""
    rows = {}
    for fac, residual in ((MOTOR, 0.0), (0.0, MOTOR)):
        sig = read_px4(steps[fac][1])
        assert sig.thr_mdl_fac == pytest.approx(fac)
        est = fit_px4_flight(sig, PLANT.m)
        linear = fit_px4_flight(sig, PLANT.m, thrust_model_factor=0.0)
        twice = fit_flight(flight_data(sig, fac), PLANT.m)  # PX4's curve applied to its own setpoint again
        r = est.info["thrust_model_factor"]
        rows[fac] = (r, rel(est.tmax_over_m.value, A_TRUE), rel(linear.tmax_over_m.value, A_TRUE),
                     rel(twice.tmax_over_m.value, A_TRUE))
        assert "estimated" in est.info["thrust_model_from"] and est.info["thrust_curvature_halfwidth"] <= 0.1
        assert abs(r - residual) < 0.03, (fac, r)
        assert abs(rel(est.tmax_over_m.value, A_TRUE)) < 0.015
        assert abs(rel(est.tau.value, PLANT.tau)) < 0.05
    right, wrong = rows[MOTOR], rows[0.0]
    print(
        f"\nTHR_MDL_FAC right (0.3): r {right[0]:.3f}, Tmax/m {right[1]:+.2%}; applied twice {right[3]:+.2%}\n"
        f"THR_MDL_FAC wrong (0):   r {wrong[0]:.3f}, Tmax/m {wrong[1]:+.2%}; assumed linear {wrong[2]:+.2%}"
    )
    assert rows[MOTOR][3] > 0.05  # applying THR_MDL_FAC again: the force understated, Tmax/m too large
    assert rows[0.0][2] < -0.05  # a curvature left and assumed linear: Tmax/m too small


@pytest.mark.parametrize("timesync", [True, False])
def test_bridge_bag_from_stock_topics_in_either_clock(steps, tmp_path: Path, timesync: bool) -> None:
    """Issue 27, items 2 and 9: a bag of what a stock PX4 publishes plus the bridge's own setpoints;
    fitted only where vehicle_status says offboard and armed and the land detector airborne (a pilot
    flew 2 s in position mode meanwhile), PX4's stamps aligned to the bridge's in both clocks."""
    flight, _ = steps[0.0]
    rec = BridgeRecording(timesync=timesync, not_offboard=PILOT)
    bag = write_bridge_bag(tmp_path / "bag", flight, rec)
    rc, out, err = identify(str(bag), "--mass", str(PLANT.m), "--json")
    assert rc == 0, err
    (f,) = json.loads(out)["flights"]
    assert f["input"]["thrust_topic"] == "/fmu/in/vehicle_attitude_setpoint_v1"
    assert f["input"]["windows_from"] == "vehicle_status offboard and armed and vehicle_land_detected airborne"
    assert ("UXRCE_DDS_SYNCT on" if timesync else "UXRCE_DDS_SYNCT off") in f["input"]["clock"]
    assert abs(f["input"]["thrust_model_factor"] - MOTOR) < 0.03
    assert abs(rel(f["tmax_over_m"], A_TRUE)) < 0.015 and abs(rel(f["tau"], PLANT.tau)) < 0.06
    print(f"\nbridge bag (timesync {timesync}): r {f['input']['thrust_model_factor']:.3f}, "
          f"Tmax/m {rel(f['tmax_over_m'], A_TRUE):+.2%}, tau {rel(f['tau'], PLANT.tau):+.1%}")
    # the same bag fitted over the pilot's stretch too: the bridge's stream was not what PX4 flew
    data = flight_data(read_px4(bag), f["input"]["thrust_model_factor"])
    data.valid_y = None
    blind = fit_flight(data, PLANT.m)
    assert blind.tau_poorly_determined or abs(rel(blind.tau.value, PLANT.tau)) > 0.5


def test_bridge_bag_clock_modes_agree(steps, tmp_path: Path) -> None:
    """Both UXRCE_DDS_SYNCT settings give the same plant: synchronised stamps used as they are, boot-time
    stamps mapped by their smallest delay (2 ms here, which stays in: tau a few per cent longer)."""
    flight, _ = steps[MOTOR]
    fits = [
        fit_px4_flight(read_px4(write_bridge_bag(tmp_path / f"b{s}", flight, BridgeRecording(timesync=s))), PLANT.m)
        for s in (True, False)
    ]
    a = [rel(f.tmax_over_m.value, A_TRUE) for f in fits]
    tau = [rel(f.tau.value, PLANT.tau) for f in fits]
    print(f"\nclock modes: Tmax/m {a[0]:+.2%} / {a[1]:+.2%}, tau {tau[0]:+.1%} / {tau[1]:+.1%} (sync on / off)")
    assert fits[0].tmax_over_m.value == pytest.approx(fits[1].tmax_over_m.value, rel=2e-3)
    assert 0.0 < fits[1].tau.value / fits[0].tau.value - 1 < 0.06


def test_default_logger_profile(steps, tmp_path: Path) -> None:
    """Issue 27, item 3: PX4's default logger keeps vehicle_local_position at 10 Hz, the thrust setpoint at
    50 Hz and the attitude at 20 Hz."""
    flight, _ = steps[0.0]
    log = write_ulog(tmp_path / "default.ulg", default_logger_profile(flight))
    sig = read_px4(log)
    assert np.median(np.diff(sig.t_alt_us)) == pytest.approx(100_000, rel=0.01)
    assert np.median(np.diff(sig.t_thrust_us)) == pytest.approx(20_000, rel=0.01)
    fit = fit_px4_flight(sig, PLANT.m)
    r = fit.info["thrust_model_factor"]
    print(f"\ndefault logger profile: r {r:.3f}, Tmax/m {rel(fit.tmax_over_m.value, A_TRUE):+.2%}, "
          f"tau {rel(fit.tau.value, PLANT.tau):+.1%}, zeta/m {rel(fit.zeta_over_m.value, PLANT.zeta / PLANT.m):+.1%}")
    assert abs(r - MOTOR) < 0.05
    assert abs(rel(fit.tmax_over_m.value, A_TRUE)) < 0.02
    lo, hi = fit.tau.ci95
    assert lo <= PLANT.tau <= hi


def test_land_detector_and_hover_thrust_estimate_in_a_ulog(steps, tmp_path: Path) -> None:
    """Issue 27, item 8: a ULog's windows leave out what the land detector calls landed; PX4's hover thrust
    estimate starts Tmax/m and cross-checks it (a wrong one is warned of)."""
    flight, log = steps[MOTOR]
    sig = read_px4(log)
    data = flight_data(sig)
    assert data.info["windows_from"] == "vehicle_land_detected airborne"
    landed_at = [t for t, f in flight.messages["VehicleLandDetected"] if f["landed"]]
    assert len(landed_at) == 2  # before the take-off and after the landing
    assert not data.valid_y[0] and not data.valid_y[-1] and data.valid_y.mean() > 0.8
    fit = fit_px4_flight(sig, PLANT.m)
    assert abs(fit.info["hover_thrust_check"]) < 0.02
    assert fit.info["hover_thrust_estimate"] == pytest.approx(flight.hover_setpoint, abs=0.003)
    # PX4's estimate 10 % off (a payload added after the estimator converged, say): warned of
    sig.hover_thrust = sig.hover_thrust * 1.1
    fit = fit_px4_flight(sig, PLANT.m)
    assert fit.info["hover_thrust_check"] > 0.05
    assert any("hover thrust estimate" in w for w in fit.warnings)


@pytest.mark.parametrize("source", ["air_data", "sensor_baro"])
def test_barometer_sources(hop, source: str) -> None:
    """ULog only: a stock PX4 does not publish vehicle_air_data or sensor_baro over uXRCE-DDS."""
    _, logs = hop
    fit = fit_flight(load_px4_flight(logs["ulog"], source), PLANT.m)
    assert abs(fit.tmax_over_m.value / A_TRUE - 1) < 0.02
    assert fit.tmax_over_m.ci95[0] <= A_TRUE <= fit.tmax_over_m.ci95[1]
    assert fit.zeta_poorly_determined and fit.tau_poorly_determined  # 5 cm of baro noise over 4.6 s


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
    from altitude_lqg.plant.model import load_plant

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


def test_bridge_bag_without_the_topics_it_needs(hop, tmp_path: Path) -> None:
    """A bag without a thrust topic or vehicle_status: one line; without the attitude or the land detector:
    identified, with a warning."""
    flight, _ = hop

    def bag_without(name: str, kind: str = "mcap") -> Path:
        topics = {k: v for k, v in BAG_TOPICS.items() if k != name}
        return write_bridge_bag(tmp_path / f"no_{name}", flight, storage=kind, topics=topics)

    for name, reason in (
        ("VehicleAttitudeSetpoint", "has no thrust topic (px4_msgs/msg/VehicleThrustSetpoint or px4_msgs/msg/Vehicle"),
        ("VehicleStatus", "has no px4_msgs/msg/VehicleStatus topic: the thrust is the bridge's setpoint stream"),
    ):
        rc, out, err = identify(str(bag_without(name)))
        assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1 and reason in err, err
    rc, out, err = identify(str(bag_without("VehicleLandDetected", "sqlite3")), "--json")
    assert rc == 0 and "airborne from the altitude alone" in err, err
    rc, out, err = identify(str(bag_without("VehicleAttitude", "sqlite3")), "--json")
    assert rc == 0 and "thrust taken as vertical" in err
    (f,) = json.loads(out)["flights"]
    assert f["input"]["attitude_topic"] is None
    # without the tilt the vertical force is overstated by about 1 / mean(cos roll cos pitch): Tmax/m low
    assert -0.03 < f["tmax_over_m"] / A_TRUE - 1 < -0.005


def test_bridge_bag_never_in_offboard_is_refused(hop, tmp_path: Path) -> None:
    flight, _ = hop
    bag = write_bridge_bag(tmp_path / "never", flight, BridgeRecording(engaged_at_s=100.0))
    rc, _, err = identify(str(bag))
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "PX4 flew the logged setpoints for 0.0 s only" in err
