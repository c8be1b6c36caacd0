"""`demo`: the figures on known curves, the output directory rules, and one short lockstep flight.

The flight runs the real nodes as processes over Fast DDS in lockstep (simulated time), so what it
checks does not depend on how loaded the machine is: the bag, the plots and the summary exist and
hold the scenario's events; the controller's performance targets are test_nodes' business, here
the figures only have to be present, finite and plausible.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from altitude_lqg.core.errors import UserError
from altitude_lqg.demo.flight_log import FlightData, FlightLog, Series, analyse, command_limits, step_figures
from altitude_lqg.demo.run import MARKER, main, make_scenario, prepare_out

# measured: the 1 m step of `demo --short --lockstep` (nominal plant, seed 0; deterministic), the README's
# demo row. Re-measure with `altitude-lqg demo --short` (summary.json, figures.step) when the loop changes.
DEMO_STEP = {"overshoot_pct": 0.18, "rise_time_s": 1.41, "settling_time_s": 1.81, "peak_m": 2.0}
DEMO_TOL = {"overshoot_pct": 0.1, "rise_time_s": 0.02, "settling_time_s": 0.02, "peak_m": 0.005}


def _second_order(t: np.ndarray, zeta: float, wn: float) -> np.ndarray:
    wd = wn * math.sqrt(1 - zeta**2)
    return 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t))


def test_step_figures_of_a_known_response() -> None:
    t = np.arange(0, 20, 0.001)
    zeta, wn = 0.5, 2.0
    z = 2.0 + 5.0 * _second_order(t, zeta, wn)
    fig = step_figures(Series(t + 10.0, z), 10.0, 30.0, 2.0, 7.0)
    assert fig["overshoot_pct"] == pytest.approx(100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), abs=0.01)
    # settling into +-2 %: the envelope exp(-zeta wn t) / sqrt(1 - zeta^2) bounds it from above
    assert 0 < fig["settling_time_s"] < -math.log(0.02 * math.sqrt(1 - zeta**2)) / (zeta * wn)
    assert 0.5 < fig["rise_time_s"] < 1.0
    never = step_figures(Series(t, 2.0 + 0.5 * t / 20), 0.0, 20.0, 2.0, 7.0)
    assert never["settling_time_s"] is None and never["overshoot_pct"] == 0.0


def test_command_limits_count_only_airborne_commands_at_the_in_flight_limits() -> None:
    t = np.arange(0.0, 1.0, 0.01)
    truth = Series(t, np.where(t < 0.5, 0.0, 1.0))  # on the ground for the first half
    u = np.full(t.size, 0.4)
    u[10], u[60], u[70], u[80] = 0.0, 0.12, 0.95, 0.5  # the ground's 0.0 is not in flight
    got = command_limits(Series(t, u), truth, 0.0, 1.0)
    assert got == {"u_min_airborne": 0.12, "u_max_airborne": 0.95, "limit_samples": 2}
    assert command_limits(Series(t, u), truth, 0.0, 0.4)["limit_samples"] == 0


def test_command_figures_only_of_a_complete_series() -> None:
    """A recorder that fell behind under load (seen in CI-like contention: 1039 of 12000 commands lost, and
    bursts stamped with one clock tick) leaves no series to take a step or a spectrum of: None, not a crash
    (the median period was 0: ZeroDivisionError) nor a step across a gap."""
    from altitude_lqg.analysis.command_quality import command_quality
    from altitude_lqg.demo.flight_log import _command_figures

    t = np.arange(0.0, 2.0, 0.001)
    u = 0.4 + 0.01 * np.sin(2 * np.pi * 0.5 * t)
    assert _command_figures(Series(t, u), 0.5, 1.5) == command_quality(u[(t >= 0.5) & (t < 1.5)], 0.001)
    burst = np.repeat(t[::4], 4)  # every 4 commands stamped with one tick
    assert set(_command_figures(Series(burst, u), 0.5, 1.5).values()) == {None}
    gap = (t < 1.0) | (t >= 1.3)
    assert set(_command_figures(Series(t[gap], u[gap]), 0.5, 1.5, lost=300).values()) == {None}
    # without reported losses a gap is the controller's own (a late tick in real time): measured
    assert _command_figures(Series(t[gap], u[gap]), 0.5, 1.5)["u_step_max"] > 0.005


def test_setpoint_held_between_messages() -> None:
    from altitude_lqg.demo.flight_log import _held

    held = _held(Series(np.array([1.0, 5.0]), np.array([0.0, 2.0])), 2.0, 8.0)
    assert list(held.t) == [2.0, 5.0, 8.0] and list(held.y) == [0.0, 2.0, 2.0]
    assert _held(Series(np.zeros(0), np.zeros(0)), 0.0, 1.0).t.size == 0


def test_scenario_switches_through_the_other_sources() -> None:
    for first in ("pressure", "slam", "gps"):
        sc = make_scenario(first, short=False)
        assert [s for _, s in sc.switches] == [s for s in ("pressure", "slam", "gps") if s != first]
        assert sc.step_to_m - sc.hover_m == 5.0  # Fig. 12's step
        windows = sc.hover_windows()
        assert [w[0] for w in windows] == [first, first, *[s for _, s in sc.switches]]
        assert all(sc.setpoint(0.5 * (w[1] + w[2])) == w[3] for w in windows)
    assert make_scenario("pressure", short=True).end_s < 20


def test_analyse_switch_shift_on_synthetic_flight() -> None:
    sc = make_scenario("pressure", short=True)
    t = np.arange(0, sc.end_s, 0.001)
    z = np.array([sc.setpoint(x) for x in t])
    t_sw = sc.switches[0][0]
    z[t >= t_sw] += 0.03  # a 3 cm shift after the first switch
    u = np.full_like(t, 0.383)
    data = FlightData(
        truth=Series(t, z),
        truth_v=Series(t, np.zeros_like(t)),
        estimate=Series(t, z),
        thrust=Series(t, u),
        setpoint=Series(t, np.array([sc.setpoint(x) for x in t])),
        source_t=np.array([1.0, t_sw + 0.1]),
        source=["pressure", "slam"],
        reference=Series(np.zeros(0), np.zeros(0)),
    )
    log = FlightLog(
        t0_ns=0, wall_s=1.0, sim_s=sc.end_s, switches=[{"requested_s": t_sw, "done_s": t_sw, "source": "slam"}]
    )
    figures = analyse(data, sc, log)
    sw = figures["switches"][0]
    assert sw["mean_altitude_shift_m"] == pytest.approx(0.03, abs=1e-3)
    assert sw["mean_thrust_shift"] == pytest.approx(0.0, abs=1e-12)
    assert sw["active_after"] == "slam"
    assert figures["controller_rate"]["commands_per_s"] == pytest.approx(1000.0, rel=1e-3)
    assert figures["step"]["overshoot_pct"] == 0.0 and figures["step"]["settling_time_s"] == 0.0


def test_out_directory_rules(tmp_path: Path) -> None:
    foreign = tmp_path / "foreign"
    (foreign / "bag").mkdir(parents=True)
    with pytest.raises(UserError, match="not from an earlier demo"):
        prepare_out(foreign)
    assert (foreign / "bag").is_dir()  # untouched
    ours = tmp_path / "ours"
    prepare_out(ours)
    (ours / "bag").mkdir()
    (ours / "summary.json").write_text("{}")
    prepare_out(ours)  # a rerun replaces the earlier demo's products
    assert (ours / MARKER).is_file() and not (ours / "bag").exists() and not (ours / "summary.json").exists()
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert main(["--out", str(afile), "--short"]) == 2


@pytest.mark.ros
@pytest.mark.slow
def test_short_lockstep_demo(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo"
    code = main(["--out", str(out), "--short", "--lockstep"])
    captured = capsys.readouterr()
    assert code == 0, captured.err + "\n".join(
        f"--- {p.name}\n{p.read_text()[-2000:]}" for p in sorted((out / "logs").glob("*.log"))
    )
    for name in ("flight.png", "step.png", "switches.png", "summary.md", "summary.json"):
        path = out / name
        assert path.is_file() and path.stat().st_size > 0, name
    assert (out / "flight.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((out / "summary.json").read_text())
    sc = make_scenario("pressure", short=True)
    run, fig = summary["run"], summary["figures"]
    assert run["mode"] == "lockstep" and run["sim_s"] >= sc.end_s
    # the scenario happened: took off and climbed the step, both switches accepted and active
    assert fig["takeoff"]["peak_m"] > 0.9 * sc.hover_m
    assert fig["step"]["peak_m"] > 0.9 * sc.step_to_m
    for key, want in DEMO_STEP.items():
        assert fig["step"][key] == pytest.approx(want, abs=DEMO_TOL[key]), (key, fig["step"])
    # issue 10: never at the in-flight limits while airborne (min 0.12, max 0.9), take-off and step
    for name in ("takeoff", "step"):
        m = fig[name]
        print(f"\n{name}: command while airborne {m['u_min_airborne']:.3f} to {m['u_max_airborne']:.3f}")
        assert m["limit_samples"] == 0 and 0.12 < m["u_min_airborne"] and m["u_max_airborne"] < 0.9, m
    assert [s["source"] for s in fig["switches"]] == ["slam", "gps"]
    assert all(s["successful"] and s["active_after"] == s["source"] for s in fig["switches"])
    with AnyReader([out / "bag"]) as reader:
        topics = {c.topic: c.msgcount for c in reader.connections}
        cmd = [c for c in reader.connections if c.topic == "/thrust_cmd"]
        u_log = [(t, reader.deserialize(raw, c.msgtype).data) for c, t, raw in reader.messages(connections=cmd)]
        truth = [c for c in reader.connections if c.topic == "/ground_truth"]
        first = reader.deserialize(next(reader.messages(connections=truth))[2], "nav_msgs/msg/Odometry")
    t_u = (np.array([t for t, _ in u_log]) - summary["run"]["t0_ns"]) / 1e9
    rate = fig["controller_rate"]
    # every hover window the scenario defines, each with its command figures: a window without them (None:
    # the recorder fell behind, ac25526) is a demo that did not deliver its summary, not a pass
    assert [(h["source"], h["from_s"], h["to_s"]) for h in fig["hover"]] == [w[:3] for w in sc.hover_windows()]
    for h in fig["hover"]:
        assert h["rms_m"] is not None and math.isfinite(h["rms_m"])
        inside = (t_u >= h["from_s"]) & (t_u < h["to_s"])
        assert h["u_std"] is not None, (
            f"hover on {h['source']}: no command figures; recorder lost {rate['recorder_lost']}, "
            f"stamps increasing in the window: {bool((np.diff(t_u[inside]) > 0).all())}"
        )
        print(f"\nhover on {h['source']}: u std {h['u_std']:.4f}, largest step {h['u_step_max']:.4f}, "
              f"{100 * h['u_hf_fraction']:.1f} % above 10 Hz")
        # the fused default: issue 10's targets (the paper's design with the LTR estimator: std 0.050-0.073,
        # steps 0.19-0.36, 37-55 % above 10 Hz)
        assert h["u_std"] <= 0.02 and h["u_step_max"] <= 0.02 and h["u_hf_fraction"] <= 0.1, h
    # how many commands the recorder kept under this machine's load is reported, not asserted
    assert rate["thrust_messages"] > 0 and rate["commands_per_s"] > 0
    # the command std of each hover window straight from the bag (the summary's plumbing)
    u_all = np.array([v for _, v in u_log])
    for h in fig["hover"]:
        assert u_all[(t_u >= h["from_s"]) & (t_u < h["to_s"])].std() == pytest.approx(h["u_std"], rel=1e-9)
    # the recorder listened before the simulator's clock started: the flight from t = 0 is in the bag
    assert (first.header.stamp.sec, first.header.stamp.nanosec) == (0, 0)
    for topic in ("/thrust_cmd", "/ground_truth", "/altitude_setpoint", "/sensors/pressure", "/diagnostics"):
        assert topics.get(topic, 0) > 0, topics
    assert "Source switches" in (out / "summary.md").read_text()


@pytest.mark.ros
@pytest.mark.parametrize(
    "broken,expect,timeout_s",
    [
        ("controller", "altitude_controller exited (status 3)", 60.0),
        ("plant_simulator", "no topics from the simulator after 2 s", 2.0),
    ],
)
def test_failures_are_one_line_and_nonzero(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    broken: str,
    expect: str,
    timeout_s: float,
) -> None:
    """A node that dies, or a simulator that never publishes: exit 1, one line, no process left behind."""
    import sys

    import altitude_lqg.demo.run as demo

    real_command = demo.command
    fakes = {
        "controller": [sys.executable, "-c", "import sys; print('bad gains'); sys.exit(3)"],
        "plant_simulator": [sys.executable, "-c", "import time; time.sleep(120)"],
    }

    def command(name: str, *args: str) -> list[str]:
        return fakes[name] if name == broken else real_command(name, *args)

    monkeypatch.setattr(demo, "command", command)
    monkeypatch.setattr(demo, "START_TIMEOUT_S", timeout_s)
    started: list = []
    real_start = demo.ProcessSet.start

    def start(self, name, argv, nice=0):
        proc = real_start(self, name, argv, nice)
        started.append(proc)
        return proc

    monkeypatch.setattr(demo.ProcessSet, "start", start)
    code = main(["--out", str(tmp_path / "out"), "--short"])
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1 and expect in err, err
    assert started and all(not p.alive() for p in started)


def test_readme_states_the_demo_step_figures() -> None:
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    row = next(ln for ln in text.splitlines() if ln.startswith("| 1 m step in the short demo"))
    assert f"{DEMO_STEP['overshoot_pct']:.1f} % overshoot" in row and f"{DEMO_STEP['settling_time_s']:.2f} s" in row


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.realtime
def test_real_time_flight_meets_the_command_quality_targets(tmp_path: Path) -> None:
    """Issue 10 over ROS 2 in real time (the controller's 1 kHz wall-clock timer), nominal plant: take-off to
    2 m, a 5 m step, the reference moved to SLAM. The take-off and the step overshoot <= 5 % with no command
    at an in-flight limit while airborne; in hover the command's std is <= 0.02 on the barometer and <= 0.01 on
    SLAM, its largest step <= 0.02. What `demo --realtime` shows (README), in a shorter flight."""
    from altitude_lqg.demo import run as demo
    from altitude_lqg.demo.flight_log import read_flight

    sc = demo.Scenario(
        takeoff_s=0.5,
        hover_m=2.0,
        step_s=11.0,  # the take-off's trajectory arrives about 7.2 s after its setpoint
        step_to_m=7.0,
        switches=((22.0, "slam"),),  # the step's reference cruises at 1.2 m/s: it arrives after 5.2 s
        end_s=28.0,
        first_source="pressure",
        settle_window_s=7.0,
        switch_settle_s=1.0,
        takeoff_settle_s=7.0,
    )
    out = tmp_path / "flight"
    out.mkdir()
    log = demo.fly(sc, out, demo.parse_args(["--realtime"]))
    fig = analyse(read_flight(out / "bag", log.t0_ns), sc, log)
    rate = fig["controller_rate"]
    print(f"\nreal time: controller {rate['tick_rate_hz_wall']} Hz, recorder lost {rate['recorder_lost']}")
    for name in ("takeoff", "step"):
        m = fig[name]
        print(f"{name}: overshoot {m['overshoot_pct']:.2f} %, command {m['u_min_airborne']:.3f} to "
              f"{m['u_max_airborne']:.3f}")
        assert m["peak_m"] > 0.9 * (sc.hover_m if name == "takeoff" else sc.step_to_m), m
        # target 5 %; measured over 3 runs here (load: the controller ticked at 628-983 Hz): take-off
        # 0.15-2.01 %, step 0.10-1.43 %, no sample at a limit; bound the worst + 1 point
        assert m["overshoot_pct"] <= 3.0 and m["limit_samples"] == 0, m
    assert fig["switches"] and all(s["successful"] for s in fig["switches"])
    measured = {}
    for h in fig["hover"]:
        if h["u_std"] is None:  # the recorder fell behind in this window (reported, as in the demo)
            print(f"hover on {h['source']} from {h['from_s']} s: no series of commands in the bag")
            continue
        print(f"hover on {h['source']} from {h['from_s']} s: u std {h['u_std']:.4f}, largest step "
              f"{h['u_step_max']:.4f}, {100 * h['u_hf_fraction']:.1f} % above 10 Hz")
        # targets 0.02 (barometer), 0.01 (SLAM) and a step <= 0.02; measured over 3 runs: std 0.0068-0.0087
        # on the barometer, 0.0077-0.0079 on SLAM, largest step 0.0014-0.0018; bounds the worst + about 20 %
        limit = {"pressure": 0.011, "slam": 0.0095}[h["source"]]
        assert h["u_std"] <= limit and h["u_step_max"] <= 0.003, h
        measured[h["source"]] = h["u_std"]
    assert set(measured) == {"pressure", "slam"}, fig["hover"]
