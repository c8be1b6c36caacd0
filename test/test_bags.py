"""Bag reading and every bad-input class of `identify`: exit status 2 and one clear line, no traceback."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from altitude_lqg.cli import identify as identification_cli
from altitude_lqg.core.errors import UserError
from altitude_lqg.identification.bags import read_topics, resolve_topic
from altitude_lqg.identification.identify import load_flight
from altitude_lqg.plant.model import PlantParams
from altitude_lqg.plant.sensors import pressure_altitude_m
from altitude_lqg.testing.synthetic_bags import (
    HOME_ALTITUDE_M,
    SyntheticFlight,
    climb_descent_reference,
    simulate_flights,
    write_flight_bag,
)

TS = get_typestore(Stores.ROS2_JAZZY)
PLANT = PlantParams(m=1.8, tau=0.06, zeta=0.45, tmax=44.0)


@pytest.fixture(scope="module")
def flight() -> SyntheticFlight:
    ref = climb_descent_reference(16.0, levels_m=(2.0, 4.0, 2.5), hold_s=4.0, land_s=0.0)
    (f,) = simulate_flights([PLANT], 16.0, "pressure", seed=2, reference=ref)
    return f


@pytest.fixture(scope="module")
def bag_dir(tmp_path_factory: pytest.TempPathFactory, flight: SyntheticFlight) -> Path:
    root = tmp_path_factory.mktemp("bags")
    write_flight_bag(root / "good_sqlite", flight, "sqlite3")
    write_flight_bag(root / "good_mcap", flight, "mcap", start_time_s=0.0)
    write_flight_bag(root / "other_clock", flight, "sqlite3", stamp_offset_s=-3600.0)
    return root


def _storage_file(bag: Path) -> Path:
    (f,) = [p for p in bag.iterdir() if p.suffix in (".db3", ".mcap")]
    return f


def _truncate(src: Path, dst: Path, keep: float) -> Path:
    shutil.copytree(src, dst)
    f = _storage_file(dst)
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * keep)])
    return dst


def _corrupt(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    f = _storage_file(dst)
    data = bytearray(f.read_bytes())
    rng = np.random.default_rng(0)
    mid = len(data) // 3
    data[mid : mid + 20000] = rng.integers(0, 256, 20000, dtype=np.uint8).tobytes()
    f.write_bytes(bytes(data))
    return dst


def _simple_bag(path: Path, t: np.ndarray, u: np.ndarray, gps_alt: np.ndarray, status: np.ndarray) -> Path:
    """thrust_cmd at t and a GPS fix per 10 commands; everything on the same clock."""
    f64, fix, st = (
        TS.types["std_msgs/msg/Float64"],
        TS.types["sensor_msgs/msg/NavSatFix"],
        TS.types["sensor_msgs/msg/NavSatStatus"],
    )
    hdr, time = TS.types["std_msgs/msg/Header"], TS.types["builtin_interfaces/msg/Time"]
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        c_u = w.add_connection("/thrust_cmd", f64.__msgtype__, typestore=TS)
        c_g = w.add_connection("/sensors/gps", fix.__msgtype__, typestore=TS)
        for k, (ti, ui) in enumerate(zip(t, u, strict=True)):
            ns = round(1e9 * (100.0 + float(ti)))
            w.write(c_u, ns, TS.serialize_cdr(f64(data=float(ui)), f64.__msgtype__))
            if k % 10 == 0:
                j = k // 10
                msg = fix(
                    header=hdr(stamp=time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="gps"),
                    status=st(status=int(status[j]), service=1),
                    latitude=0.0,
                    longitude=0.0,
                    altitude=float(gps_alt[j]),
                    position_covariance=np.zeros(9),
                    position_covariance_type=0,
                )
                w.write(c_g, ns, TS.serialize_cdr(msg, fix.__msgtype__))
    return path


def test_read_values_and_conversions(bag_dir: Path, flight: SyntheticFlight) -> None:
    for name in ("good_sqlite", "good_mcap"):
        series = read_topics(bag_dir / name, ["thrust_cmd", "sensors/pressure", "slam/pose"])
        np.testing.assert_array_equal(series["thrust_cmd"].values, flight.u)  # fast Float64 path, bit-exact
        assert series["thrust_cmd"].topic == "/thrust_cmd" and series["thrust_cmd"].stamp_s is None
        # times keep microseconds even on a wall-clock epoch
        np.testing.assert_allclose(series["thrust_cmd"].log_time_s, flight.t_s - flight.t_s[0], atol=2e-9)
        tm, tr, _ = flight.samples["slam"]
        np.testing.assert_allclose(series["slam/pose"].stamp_s, tm - flight.t_s[0], atol=2e-9)
        np.testing.assert_allclose(series["slam/pose"].log_time_s, tr - flight.t_s[0], atol=2e-9)
    # altitude exactly as the controller converts it: ISA relative to the first valid sample
    data = load_flight(bag_dir / "good_sqlite", "pressure")
    raw = read_topics(bag_dir / "good_sqlite", ["sensors/pressure"])["sensors/pressure"].values
    expect = [pressure_altitude_m(p, raw[0]) for p in raw]
    np.testing.assert_allclose(data.y, expect, atol=1e-9)
    _, _, ys = flight.samples["pressure"]
    np.testing.assert_allclose(data.y, ys - ys[0], atol=1e-6)
    gps = load_flight(bag_dir / "good_mcap", "gps")
    _, _, yg = flight.samples["gps"]
    np.testing.assert_allclose(gps.y, yg - np.mean(yg[:10]), atol=1e-6)  # home: the node's mean of 10 fixes
    assert gps.time_base == "header"  # stamps of a sim-time bag start at 0 and are still used


def test_resolve_topic() -> None:
    topics = {"/uav1/thrust_cmd": "std_msgs/msg/Float64", "/sensors/gps": "sensor_msgs/msg/NavSatFix"}
    assert resolve_topic("thrust_cmd", topics, Path("b")) == "/uav1/thrust_cmd"
    assert resolve_topic("sensors/gps", topics, Path("b")) == "/sensors/gps"
    assert resolve_topic("/sensors/gps", topics, Path("b")) == "/sensors/gps"
    with pytest.raises(UserError, match="ambiguous"):
        resolve_topic("thrust_cmd", {**topics, "/uav2/thrust_cmd": "std_msgs/msg/Float64"}, Path("b"))
    with pytest.raises(UserError, match=r"no topic 'slam/pose' \(topics: /sensors/gps"):
        resolve_topic("slam/pose", topics, Path("b"))


def test_other_clock_falls_back_to_log_times(bag_dir: Path) -> None:
    data = load_flight(bag_dir / "other_clock", "pressure")
    assert data.time_base == "log"
    assert any("another clock" in w for w in data.warnings)


def test_rejected_gps_fixes_are_counted(tmp_path: Path) -> None:
    t = np.arange(0, 2.0, 0.001)
    alt = np.full(200, 400.0)
    status = np.zeros(200, dtype=int)
    status[50:60] = -1  # no fix
    alt[70] = np.nan
    data = load_flight(_simple_bag(tmp_path / "g", t, np.full(t.shape, 0.4), alt, status), "gps")
    assert data.rejected_samples == 11
    assert data.y.shape == (189,)
    assert any("11 altitude samples" in w for w in data.warnings)


def _bad_input_cases(bag_dir: Path, flight: SyntheticFlight, tmp: Path) -> dict[str, tuple[list[str], str]]:
    good = bag_dir / "good_sqlite"
    (tmp / "not_a_bag").mkdir()
    (tmp / "text_file").write_text("hello\n")
    empty = tmp / "empty"
    with Writer(empty, version=9) as w:
        w.add_connection("/thrust_cmd", "std_msgs/msg/Float64", typestore=TS)
    short = SyntheticFlight(
        flight.plant,
        flight.control_source,
        flight.dt,
        flight.t_s[:4000],
        flight.u[:4000],
        flight.z[:4000],
        flight.v[:4000],
        flight.r[:4000],
        {s: tuple(a[v[1] < 4.0] for a in v) for s, v in flight.samples.items()},
    )
    write_flight_bag(tmp / "short", short, "sqlite3")
    bad_u = SyntheticFlight(**{**flight.__dict__, "u": flight.u.copy()})
    bad_u.u[5000] = 1.25
    write_flight_bag(tmp / "thrust_high", bad_u, "mcap")
    nan_u = SyntheticFlight(**{**flight.__dict__, "u": flight.u.copy()})
    nan_u.u[7000] = np.nan
    write_flight_bag(tmp / "thrust_nan", nan_u, "sqlite3")
    t = np.arange(0, 20.0, 0.001)
    rng = np.random.default_rng(1)
    ground = _simple_bag(
        tmp / "ground", t, np.zeros(t.shape), HOME_ALTITUDE_M + rng.normal(0, 1.0, 2000), np.zeros(2000, int)
    )
    return {
        "missing path": ([str(tmp / "nope")], "bag not found"),
        "not a bag": ([str(tmp / "not_a_bag")], "cannot open bag"),
        "a file": ([str(tmp / "text_file")], "cannot open bag"),
        "empty bag": ([str(empty)], "is empty"),
        "truncated sqlite3": ([str(_truncate(good, tmp / "trunc_sqlite", 0.4))], "bag"),
        "truncated mcap": ([str(_truncate(bag_dir / "good_mcap", tmp / "trunc_mcap", 0.4))], "bag"),
        "corrupt sqlite3": ([str(_corrupt(good, tmp / "corrupt_sqlite"))], "bag"),
        "corrupt mcap": ([str(_corrupt(bag_dir / "good_mcap", tmp / "corrupt_mcap"))], "bag"),
        "missing topic": ([str(good), "--altitude-topic", "baro"], "has no topic 'baro' (topics: /altitude_setpoint"),
        "wrong thrust type": ([str(good), "--thrust-topic", "sensors/gps"], "type sensor_msgs/msg/NavSatFix"),
        "wrong source type": ([str(good), "--source", "gps", "--altitude-topic", "slam/pose"], "expected"),
        "too short": ([str(tmp / "short")], "too short"),
        "never airborne": ([str(ground), "--source", "gps"], "never airborne"),
        "thrust above 1": ([str(tmp / "thrust_high")], "outside [0, 1]"),
        "thrust NaN": ([str(tmp / "thrust_nan")], "outside [0, 1]"),
        "bad alpha": ([str(good), "--alpha1", "-1"], "alpha1"),
        "bad mass": ([str(good), "--mass", "0"], "mass"),
        "unknown option": ([str(good), "--frobnicate"], "unrecognized"),
        "bad plant file": ([str(good), "--plant", str(tmp / "text_file")], "plant file"),
    }


def test_every_bad_input_exits_2_with_one_line(
    bag_dir: Path, flight: SyntheticFlight, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cases = _bad_input_cases(bag_dir, flight, tmp_path)
    for name, (argv, needle) in cases.items():
        rc = identification_cli.main(argv)
        captured = capsys.readouterr()
        lines = captured.err.strip().splitlines()
        assert rc == 2, (name, captured.err)
        assert len(lines) == 1, (name, lines)
        assert lines[0].startswith("identify: error: "), (name, lines)
        assert needle in lines[0], (name, lines[0])
        assert "Traceback" not in captured.err and captured.out == "", name


def test_subprocess_missing_topic(bag_dir: Path) -> None:
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    proc = subprocess.run(
        [sys.executable, "-m", "altitude_lqg.cli", "identify", str(bag_dir / "good_mcap"), "--altitude-topic", "x"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "has no topic 'x'" in lines[0] and "/thrust_cmd" in lines[0]
    assert "Traceback" not in proc.stderr
