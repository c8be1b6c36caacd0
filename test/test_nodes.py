"""Closed loop over real rclpy + Fast DDS: controller and simulator as separate processes, in lockstep.

Lockstep (the simulator publishes /clock and advances one control period per thrust command) makes
these runs deterministic and independent of the machine load; the simulator's ``pause_at_s``
parameter stops the simulated time while the test sends a setpoint or switches the source, so both
act at exact simulated times. No assertion depends on wall-clock timing (waits have generous
timeouts that only turn a hang into a failure). Figures are printed (pytest -s shows them).
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import astuple

import numpy as np
import pytest
from nodes_harness import CTL_MODULE, SIM_MODULE, log_dir, logs, node_argv, start_pair, window

from altitude_lqg.core.procs import ProcessSet, ros_env
from altitude_lqg.demo.client import LoopClient

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.fixture
def observers(procs):
    made: list[LoopClient] = []

    def make(ns: str = "", clock_topic: str | None = None) -> LoopClient:
        obs = LoopClient(ns, name="test_observer", clock_topic=clock_topic, procs=procs)
        made.append(obs)
        return obs

    yield make
    for obs in made:
        obs.close()


def test_help_and_bad_override_exit_cleanly():
    env = ros_env()
    for module in (CTL_MODULE, SIM_MODULE):
        res = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True, env=env)
        assert res.returncode == 0, res.stderr
        assert "usage:" in res.stdout
    res = subprocess.run(
        node_argv(CTL_MODULE, {"sensor_source": "sonar"}), capture_output=True, text=True, env=env, timeout=120
    )
    assert res.returncode == 2, (res.returncode, res.stderr)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "sonar" in lines[0], res.stderr
    res = subprocess.run(
        node_argv(SIM_MODULE, {"plant_draw": "median"}), capture_output=True, text=True, env=env, timeout=120
    )
    assert res.returncode == 2, (res.returncode, res.stderr)
    assert "median" in res.stderr and "Traceback" not in res.stderr


STEP_AT = 3.0  # [s]: the start in the air hovers at once (every source fused, whichever is the reference)
START_M = 2.0  # initial_altitude_m of start_pair: the commanded hover before the step

# Measured in lockstep (seed 1, deterministic): re-measure with `pytest -s -k step_from_hover` when the
# controller, the estimator or the default design changes, here and in the README's ROS table.
# source: (hover error before the step vs the commanded 2 m [m], overshoot of the 1 m step over the
#          altitude flown before it, max |error| from 5 s after the step [m], time to half the step [s])
STEP_FIGURES = {
    "pressure": (0.008, 0.011, 0.011, 0.900),
    "slam": (0.025, -0.005, 0.019, 0.920),
    "gps": (0.008, 0.008, 0.008, 0.900),
}
FIGURE_TOL = 0.005  # [m], [fraction of the step] and [s]: lockstep runs are reproducible sample for sample


@pytest.mark.parametrize("source", ["pressure", "slam", "gps"])
def test_step_from_hover(procs, observers, source):
    """1 m step from hover at 2 m on the nominal plant, measured on ground_truth."""
    obs = observers()
    # SLAM dropouts off: this is the step on SLAM (dropouts and fallback have their own test)
    start_pair(procs, sim_params={"slam.dropout_rate_hz": 0.0}, ctl_params={"sensor_source": source})
    t_step = STEP_AT
    end = t_step + 12.0
    obs.run_until(t_step)
    obs.publish_setpoint(START_M + 1.0)  # the fused frame is the ground's: the start is at 2 m
    obs.run_until(end)
    t, z = obs.truth()
    hover = window(t, z, t_step - 2.0, t_step).mean()
    target = hover + 1.0
    after = window(t, z, t_step, end)
    overshoot = (after.max() - target) / 1.0
    late = window(t, z, t_step + 5.0, end) - target
    half = float(t[(t >= t_step) & (z >= hover + 0.5)][0] - t_step)  # the setpoint acts at t_step exactly
    figures = (hover - START_M, overshoot, float(np.abs(late).max()), half)
    print(
        f"\n{source}: hover {hover:.3f} m ({hover - START_M:+.3f} m off the commanded {START_M:g} m), overshoot "
        f"{100 * overshoot:.1f} %, half the step after {half:.3f} s, error from 5 s after the step: max "
        f"{np.abs(late).max():.3f} m, mean {late.mean():+.3f} m, RMS {np.sqrt(np.mean(late**2)):.3f} m"
    )
    # the requested source was the reference for the whole step
    flown = {d.values["active_source"] for d in obs.diag if d.stamp_s >= t_step}
    assert flown == {source}, flown
    assert figures == pytest.approx(STEP_FIGURES[source], abs=FIGURE_TOL), figures


# measured (lockstep, seed 1): mean altitude shift [m], mean thrust shift, max deviation after [m]
SWITCH_FIGURES = {"slam": (0.002, 0.0003, 0.007), "gps": (0.0004, 0.0002, 0.005)}


def test_bumpless_switch_pressure_slam_gps(procs, observers):
    """Hover, switch pressure -> slam -> gps with real parameter service calls; mean shifts measured on truth."""
    obs = observers()
    start_pair(procs, sim_params={"slam.dropout_rate_hz": 0.0}, ctl_params={"sensor_source": "pressure"})
    t_slam, t_gps, end = 15.0, 50.0, 62.0
    figures = {}
    obs.run_until(t_slam)
    assert obs.set_params("altitude_controller", {"sensor_source": "slam"}) == [(True, "")]
    obs.run_until(t_gps)
    assert obs.set_params("altitude_controller", {"sensor_source": "gps"}) == [(True, "")]
    obs.run_until(end)
    t, z = obs.truth()
    ts, st = obs.states()
    for name, ts_sw, w_after in (("slam", t_slam, 10.0), ("gps", t_gps, 10.0)):
        before = window(t, z, ts_sw - 5.0, ts_sw)
        after = window(t, z, ts_sw, ts_sw + w_after)
        u_before = window(ts, st[:, 4], ts_sw - 5.0, ts_sw).mean()
        u_after = window(ts, st[:, 4], ts_sw, ts_sw + w_after).mean()
        figures[name] = (
            after.mean() - before.mean(),
            u_after - u_before,
            np.abs(after - before.mean()).max(),
        )
    print(
        "\n"
        + "\n".join(
            f"switch to {k}: mean altitude shift {dz * 100:+.1f} cm, mean thrust shift {du:+.4f}, "
            f"max deviation after {dev * 100:.1f} cm"
            for k, (dz, du, dev) in figures.items()
        )
    )
    d = obs.diag[-1].values
    assert d["active_source"] == "gps" and d["switches"] == "2" and d["fallbacks"] == "0", d
    dz, du, dev = figures["slam"]
    assert abs(dz) <= 0.05 and abs(du) <= 0.02 and dev <= 0.05
    # GPS becomes the reference with its bias as estimated against the others: nothing moves (issue 9's
    # targets 5 cm, 0.02)
    dz, du, dev = figures["gps"]
    assert abs(dz) <= 0.05 and abs(du) <= 0.02 and dev <= 0.1, figures["gps"]
    # and what the README's ROS table states (measured; re-measure with -s)
    for name, want in SWITCH_FIGURES.items():
        assert figures[name] == pytest.approx(want, abs=FIGURE_TOL / 5), (name, figures[name])


def test_dropout_fallback_failsafe_and_invalid_source(procs, observers):
    obs = observers()
    start_pair(procs, ctl_params={"sensor_source": "slam"})
    obs.run_until(3.0)
    res = obs.set_params("altitude_controller", {"sensor_source": "sonar"})
    assert not res[0][0] and "sonar" in res[0][1], res
    # SLAM drops out: fallback along source_priority (slam, pressure, gps) -> pressure
    assert obs.set_params("plant_simulator", {"slam.enabled": False})[0][0]
    obs.run_until(5.0)
    _, level, msg, d = astuple(obs.wait_for_diagnostic(lambda x: x.stamp_s >= 4.0))
    print(f"\nafter SLAM dropout: level {level}, '{msg}', fallbacks {d['fallbacks']}, slam age {d['slam.age_s']} s")
    assert d["requested_source"] == "slam", "an invalid sensor_source must leave the node unchanged"
    assert d["active_source"] == "pressure" and d["fallback"] == "True" and int(d["fallbacks"]) >= 1, d
    assert level == 1  # WARN
    # SLAM back: after recovery_s it takes over again
    assert obs.set_params("plant_simulator", {"slam.enabled": True})[0][0]
    obs.run_until(8.0)
    _, level, _, d = astuple(obs.wait_for_diagnostic(lambda x: x.stamp_s >= 7.5))
    assert d["active_source"] == "slam" and level == 0, d
    # every source gone: failsafe descent, thrust finite and in range
    assert obs.set_params("plant_simulator", {"slam.enabled": False, "pressure.enabled": False, "gps.enabled": False})[
        0
    ][0]
    obs.run_until(12.0)
    _, level, msg, d = astuple(obs.wait_for_diagnostic(lambda x: x.stamp_s >= 11.5))
    ts, st = obs.states()
    u = window(ts, st[:, 4], 8.0, 12.0)
    _, z = obs.truth()
    print(f"no source: '{msg}', thrust {d['thrust_cmd']}, truth z {z[-1]:.2f} m, v {obs.gt[-1][2]:.2f} m/s")
    assert level == 2 and d["failsafe"] == "True" and d["active_source"] == "none", d
    assert np.all(np.isfinite(u)) and u.min() >= 0.0 and u.max() <= 1.0
    assert -2.0 < obs.gt[-1][2] < 0.0  # sinking, slowly


def test_two_vehicles_side_by_side(procs, observers):
    """-r __ns:=/uav1 and /uav2 (each with its own lockstep clock, /clock remapped into the namespace)."""
    remap = {"/clock": "clock"}
    start_pair(procs, ns="/uav1", remap=remap, tag="1", config_files=True)
    start_pair(procs, ns="/uav2", remap=remap, tag="2", config_files=True)
    o1 = observers("/uav1", "/uav1/clock")
    o2 = observers("/uav2", "/uav2/clock")
    o1.run_until(1.0)
    o2.run_until(1.0)
    o1.publish_setpoint(3.0)  # 1 m above the start
    o1.run_until(5.0)
    o2.run_until(5.0)
    t1, z1 = o1.truth()
    t2, z2 = o2.truth()
    rise1 = window(t1, z1, 4.0, 5.0).mean() - window(t1, z1, 0.5, 1.0).mean()
    rise2 = window(t2, z2, 4.0, 5.0).mean() - window(t2, z2, 0.5, 1.0).mean()
    print(f"\nuav1 rose {rise1:.3f} m (setpoint +1 m), uav2 moved {rise2:+.3f} m (no setpoint)")
    assert rise1 > 0.8, logs(procs)
    assert abs(rise2) < 0.1, logs(procs)


def test_lockstep_runs_are_reproducible(tmp_path):
    """Two lockstep runs with the same seed give the same ground truth, sample for sample: lockstep
    makes the closed loop independent of timing (and shows that the sensor samples of tick k always
    reach the command of tick k)."""
    runs = []
    for i in range(2):
        procs = ProcessSet(log_dir(tmp_path / f"run{i}"), env=ros_env())
        obs = LoopClient(name="test_observer", procs=procs)
        try:
            start_pair(procs, ctl_params={"sensor_source": "slam"})
            obs.run_until(1.0)
            obs.publish_setpoint(0.5)
            obs.run_until(4.0)
            runs.append(np.array(obs.gt))
        finally:
            obs.close()
            procs.stop_all(grace_s=5.0)
    # align by stamp: the observer may join after the first sample of a run
    a, b = ({round(row[0], 6): tuple(row[1:]) for row in r} for r in runs)
    common = sorted(set(a) & set(b))
    assert len(common) >= 390  # 100 Hz ground truth over 4 s
    dz = max(abs(a[t][0] - b[t][0]) for t in common)
    print(f"\ntwo lockstep runs: {len(common)} common ground-truth samples, max |dz| {dz:.3g} m")
    assert all(a[t] == b[t] for t in common)


def test_readme_ros_table_states_the_measured_figures():
    """The README's ROS rows are these files' measured figures (no ROS run: the figures are the constants)."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    rows = {src: next(ln for ln in text.splitlines() if ln.startswith(label)) for src, label in (
        ("pressure", "| 1 m step from hover at 2 m, barometer"), ("slam", "| same on SLAM"), ("gps", "| same on GPS"))}
    for src, (hover, overshoot, late, _half) in STEP_FIGURES.items():
        hover_text = f"{100 * hover:+.1f} cm"
        assert hover_text in rows[src] and f"{100 * overshoot:.1f} %" in rows[src], (src, rows[src])
        assert f"{100 * late:.1f} cm" in rows[src], (src, rows[src])
    switch = next(ln for ln in text.splitlines() if ln.startswith("| bumpless source switch"))
    (dz_s, du_s, dev_s), (dz_g, du_g, _) = SWITCH_FIGURES["slam"], SWITCH_FIGURES["gps"]
    assert f"mean shift {100 * dz_s:+.1f} cm, thrust {du_s:+.4f}, max deviation {100 * dev_s:.1f} cm" in switch
    assert f"SLAM -> GPS: {100 * dz_g:+.1f} cm, {du_g:+.3f}" in switch
