"""Bad bags against the `identify` command: truncated, corrupt, wrong types, huge gaps, empty, odd values.

Invariant for every case: exit status 0 or 2, never a traceback; 2 comes with exactly one stderr
line ``identify: error: ...``; 0 comes with JSON whose figures are all finite. Which of the two each
case gives is stated (TRUNCATED, CORRUPTED, REWRITTEN below) and asserted, as the README says it.
test_bags.py (H3) covers the named error classes;
this file sweeps the damage (truncation points, corruption offsets, metadata damage) and rewrites
a good bag's messages (gaps, time going backwards, duplicates, NaN values, wrong types).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from altitude_lqg.cli import identify as identification_cli
from altitude_lqg.plant.model import PlantParams
from altitude_lqg.testing.synthetic_bags import climb_descent_reference, simulate_flights, write_flight_bag

TS = get_typestore(Stores.ROS2_JAZZY)

# What identify does with each damaged bag (README "Reliability" and docs/reliability.md say the same):
# "error" = exit 2 with one line, "fit" = exit 0 with finite figures. Seeded damage, so deterministic.
FLIGHT_S = 24.0  # long enough that each half, and the flight less every 7th sample, can be fitted
DAMAGE_AT_S = 12.0  # where the gap and the clock reset go
TRUNCATED = {"sqlite3": {}, "mcap": {}}  # cut point -> outcome where it is not "error"
CORRUPTED = {"sqlite3": ["error", "fit", "error", "error"], "mcap": ["fit", "error", "fit", "fit"]}
REWRITTEN = {
    "1 h gap": "fit",
    "time backwards": "fit",
    "duplicates": "fit",
    "pressure nan": "fit",
    "pressure inf": "fit",
    "pressure -5000.0": "fit",
    "pressure 0.0": "fit",
}


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bad_bags")
    ref = climb_descent_reference(FLIGHT_S, levels_m=(2.0, 4.0, 2.5), hold_s=4.0, land_s=0.0)
    (flight,) = simulate_flights([PlantParams(m=1.8, tau=0.06, zeta=0.45, tmax=44.0)], FLIGHT_S, "pressure", 5, ref)
    return {
        "sqlite3": write_flight_bag(root / "good_sqlite3", flight, "sqlite3"),
        "mcap": write_flight_bag(root / "good_mcap", flight, "mcap"),
    }


def identify(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = identification_cli.main([*argv, "--json"])
        except SystemExit as exc:  # argparse paths
            rc = exc.code if isinstance(exc.code, int) else 2
    return rc, out.getvalue(), err.getvalue()


def _numbers(obj) -> list[float]:
    if isinstance(obj, bool):
        return []
    if isinstance(obj, (int, float)):
        return [float(obj)]
    if isinstance(obj, dict):
        return [x for v in obj.values() for x in _numbers(v)]
    if isinstance(obj, list):
        return [x for v in obj for x in _numbers(v)]
    return []


def check_clean(rc: int, out: str, err: str, case: str, must_fail: bool, progress: bool = False) -> str:
    """The invariant; returns 'error' or 'fit'. ``progress``: several bags, progress lines allowed before."""
    assert "Traceback" not in err, (case, err[-2000:])
    assert rc in (0, 2), (case, rc, err[-500:])
    if rc == 2:
        lines = [ln for ln in err.strip().splitlines() if ln.strip()]
        if progress:  # several bags: progress and warnings about the good ones come first
            assert lines[-1].startswith("identify: error: "), (case, lines)
            lines = [ln for ln in lines if "error" in ln.split(":")[1]]
        assert len(lines) == 1 and lines[0].startswith("identify: error: "), (case, lines)
        assert out == "", (case, out[:200])
        return "error"
    assert not must_fail, (case, "identified a bag that cannot be identified", err[-300:])
    data = json.loads(out)
    nums = _numbers(data["flights"])
    assert nums and all(math.isfinite(x) for x in nums), (case, data)
    return "fit"


def _storage(bag: Path) -> Path:
    (f,) = [p for p in bag.iterdir() if p.suffix in (".db3", ".mcap")]
    return f


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


# --- damage to the files ---------------------------------------------------------------------------


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_truncated_at_any_point(good, tmp_path, storage):
    """Storage file cut at 0 bytes, 1 byte and 1..99.9 % of its length."""
    outcome = {}
    size = _storage(good[storage]).stat().st_size
    for keep in (0, 1, 0.01, 0.1, 0.5, 0.9, 0.999):
        bag = _copy(good[storage], tmp_path / f"cut_{keep}")
        f = _storage(bag)
        n = keep if isinstance(keep, int) else int(size * keep)
        f.write_bytes(f.read_bytes()[:n])
        # sqlite may still read a file cut after its last used page; everything else must be an error
        outcome[keep] = check_clean(*identify(str(bag)), f"{storage} cut to {n} bytes", must_fail=keep != 0.999)
    assert outcome == {k: TRUNCATED[storage].get(k, "error") for k in outcome}


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_corrupted_at_random_offsets(good, tmp_path, storage):
    """200 random bytes overwritten at 4 seeded offsets each: an error or a finite fit, never a crash."""
    data = _storage(good[storage]).read_bytes()
    rng = np.random.default_rng(11)
    outcome = []
    for i in range(4):
        bag = _copy(good[storage], tmp_path / f"corrupt_{i}")
        buf = bytearray(data)
        at = int(rng.integers(0, len(buf) - 200))
        buf[at : at + 200] = rng.integers(0, 256, 200, dtype=np.uint8).tobytes()
        _storage(bag).write_bytes(bytes(buf))
        outcome.append((at, check_clean(*identify(str(bag)), f"{storage} corrupt at {at}", must_fail=False)))
    assert [o for _, o in outcome] == CORRUPTED[storage], outcome


def test_metadata_damage(good, tmp_path):
    """metadata.yaml missing, garbage, cut in half, valid YAML of the wrong shape; storage file gone."""
    src = good["sqlite3"]
    cases = {}
    bag = _copy(src, tmp_path / "no_meta")
    (bag / "metadata.yaml").unlink()
    cases["no metadata.yaml"] = bag
    bag = _copy(src, tmp_path / "garbage_meta")
    (bag / "metadata.yaml").write_bytes(b"\x00\xff{{{: ][")
    cases["garbage metadata"] = bag
    bag = _copy(src, tmp_path / "half_meta")
    text = (bag / "metadata.yaml").read_text()
    (bag / "metadata.yaml").write_text(text[: len(text) // 2])
    cases["half metadata"] = bag
    bag = _copy(src, tmp_path / "wrong_meta")
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: 9\n  foo: 1\n")
    cases["wrong metadata"] = bag
    bag = _copy(src, tmp_path / "no_storage")
    _storage(bag).unlink()
    cases["storage file missing"] = bag
    for name, path in cases.items():
        check_clean(*identify(str(path)), name, must_fail=True)
    # one bad bag among good ones: still one line, naming the bad one
    rc, out, err = identify(str(good["mcap"]), str(cases["garbage metadata"]))
    check_clean(rc, out, err, "good + bad", must_fail=True, progress=True)
    assert "garbage_meta" in err.strip().splitlines()[-1]


def test_no_connections_at_all(tmp_path):
    with Writer(tmp_path / "nothing", version=9):
        pass
    check_clean(*identify(str(tmp_path / "nothing")), "no connections", must_fail=True)


# --- rewritten messages -----------------------------------------------------------------------------


def rewrite(src: Path, dst: Path, edit, storage: StoragePlugin = StoragePlugin.SQLITE3) -> Path:
    """Copy bag ``src`` to ``dst`` through ``edit(topic, msgtype, t_ns, raw) -> [(topic, msgtype, t_ns, raw)]``."""
    with Reader(src) as r, Writer(dst, version=9, storage_plugin=storage) as w:
        conns: dict[tuple[str, str], object] = {}
        for conn, t_ns, raw in r.messages():
            for topic, msgtype, t2, raw2 in edit(conn.topic, conn.msgtype, t_ns, raw):
                key = (topic, msgtype)
                if key not in conns:
                    conns[key] = w.add_connection(topic, msgtype, typestore=TS)
                w.write(conns[key], t2, raw2)
    return dst


def _start_ns(src: Path) -> int:
    with Reader(src) as r:
        return r.start_time


def test_huge_gap_in_the_middle(good, tmp_path):
    """All messages after DAMAGE_AT_S moved one hour later: a fit of the two stretches, never the gap
    integrated as flight."""
    t8 = _start_ns(good["sqlite3"]) + int(DAMAGE_AT_S * 1e9)

    def gap(topic, msgtype, t, raw):
        return [(topic, msgtype, t + 3600 * 10**9 if t >= t8 else t, raw)]

    bag = rewrite(good["sqlite3"], tmp_path / "gap", gap)
    rc, out, err = identify(str(bag))
    print(err)
    assert check_clean(rc, out, err, "1 h gap", must_fail=False) == REWRITTEN["1 h gap"]
    (fit,) = json.loads(out)["flights"]
    assert fit["airborne_s"] < FLIGHT_S  # the stretches either side, not the hour between them


def test_time_going_backwards(good, tmp_path):
    """Log times after DAMAGE_AT_S moved one hour back (a clock reset while recording)."""
    t8 = _start_ns(good["sqlite3"]) + int(DAMAGE_AT_S * 1e9)

    def back(topic, msgtype, t, raw):
        return [(topic, msgtype, t - 3600 * 10**9 if t >= t8 else t, raw)]

    bag = rewrite(good["sqlite3"], tmp_path / "backwards", back)
    rc, out, err = identify(str(bag))
    print(err)
    assert check_clean(rc, out, err, "time backwards", must_fail=False) == REWRITTEN["time backwards"]


def test_duplicated_messages(good, tmp_path):
    """Every message recorded twice (two recorders on one topic): a clean error or a finite fit."""
    bag = rewrite(good["sqlite3"], tmp_path / "dup", lambda *m: [m, m])
    rc, out, err = identify(str(bag))
    print(err)
    assert check_clean(rc, out, err, "duplicates", must_fail=False) == REWRITTEN["duplicates"]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -5000.0, 0.0])
def test_bad_pressure_values(good, tmp_path, bad):
    """Every 7th barometer message carries NaN, Inf, a negative or zero pressure."""
    counter = [0]

    def poison(topic, msgtype, t, raw):
        if msgtype == "sensor_msgs/msg/FluidPressure":
            counter[0] += 1
            if counter[0] % 7 == 0:
                msg = TS.deserialize_cdr(raw, msgtype)
                msg.fluid_pressure = bad
                raw = TS.serialize_cdr(msg, msgtype)
        return [(topic, msgtype, t, raw)]

    bag = rewrite(good["sqlite3"], tmp_path / "poison", poison, StoragePlugin.MCAP)
    rc, out, err = identify(str(bag))
    print(err)
    assert check_clean(rc, out, err, f"pressure {bad}", must_fail=False) == REWRITTEN[f"pressure {bad}"]


def test_wrong_types_on_the_default_topics(good, tmp_path):
    """thrust_cmd recorded as std_msgs/String, the barometer topic as std_msgs/Float64."""
    string, f64 = TS.types["std_msgs/msg/String"], TS.types["std_msgs/msg/Float64"]

    def thrust_as_string(topic, msgtype, t, raw):
        if topic.endswith("thrust_cmd"):
            return [(topic, string.__msgtype__, t, TS.serialize_cdr(string(data="0.4"), string.__msgtype__))]
        return [(topic, msgtype, t, raw)]

    def pressure_as_float(topic, msgtype, t, raw):
        if msgtype == "sensor_msgs/msg/FluidPressure":
            value = TS.deserialize_cdr(raw, msgtype).fluid_pressure
            return [(topic, f64.__msgtype__, t, TS.serialize_cdr(f64(data=value), f64.__msgtype__))]
        return [(topic, msgtype, t, raw)]

    for name, edit in (("thrust as String", thrust_as_string), ("pressure as Float64", pressure_as_float)):
        bag = rewrite(good["sqlite3"], tmp_path / name.replace(" ", "_"), edit)
        check_clean(*identify(str(bag)), name, must_fail=True)


def test_corrupt_bag_from_the_command_line(good, tmp_path):
    """The installed entry point (a subprocess): one line on stderr, exit 2, no traceback."""
    bag = _copy(good["mcap"], tmp_path / "cli_corrupt")
    f = _storage(bag)
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    proc = subprocess.run(
        [sys.executable, "-m", "altitude_lqg.cli", "identify", str(bag)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    check_clean(proc.returncode, "", proc.stderr, "cli corrupt", must_fail=True)


@pytest.mark.parametrize(
    ("argv", "reason"),
    [
        # the altitude topic given as thrust: its type is checked (the two checks once shared one dict key)
        (
            ["--thrust-topic", "sensors/pressure"],
            "topic /sensors/pressure has type sensor_msgs/msg/FluidPressure, expected std_msgs/msg/Float64",
        ),
        (["--thrust-topic", "/sensors/pressure", "--source", "pressure"], "expected std_msgs/msg/Float64"),
        # a Float64 topic that is not a normalised command: plain numbers in the message
        (
            ["--thrust-topic", "altitude_setpoint"],
            "thrust commands on /altitude_setpoint outside [0, 1] (first 2 at 1.000 s)",
        ),
    ],
)
def test_wrong_thrust_topic_is_checked(good, argv, reason):
    rc, out, err = identify(str(good["sqlite3"]), *argv)
    check_clean(rc, out, err, " ".join(argv), must_fail=True)
    assert reason in err and "np.float64" not in err, err
