"""Evaluation: per-draw metrics and aggregates checked against directly simulated single cases; CLI."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from altitude_lqg.cli.evaluate import main
from altitude_lqg.core.cli_common import exit_code
from altitude_lqg.estimation.digital_controller import DigitalController
from altitude_lqg.evaluation.ltr_loop import (
    StepMetrics,
    StepScenario,
    aggregate,
    fly_steps,
    gust_rejection,
    monte_carlo,
    step_metrics,
)
from altitude_lqg.plant.model import load_plant
from altitude_lqg.plant.sensors import DEFAULT_SENSORS
from altitude_lqg.sim.closed_loop import SimResult, simulate
from altitude_lqg.synthesis.design import design

# a short flight keeps the test cheap: take-off to 1 m, step to 2 m at 2.5 s, end at 5 s
SHORT = StepScenario(step_time_s=2.5, duration_s=5.0, hover_window_s=(1.5, 2.5), stable_window_s=1.5)
SENSOR = DEFAULT_SENSORS["pressure"]


@pytest.fixture(scope="module")
def box():
    return load_plant()


@pytest.fixture(scope="module")
def gains(box):
    return design(box.nominal)


def _direct_metrics(res: SimResult, sc: StepScenario) -> dict[str, float]:
    """The metric definitions of evaluation.py, written out again for one vehicle, loop by loop."""
    t, z, r = res.t, res.z[0], res.r
    after = [zi for ti, zi in zip(t, z, strict=True) if ti >= sc.step_time_s]
    overshoot = (max(after) - (sc.hover_m + sc.step_m)) / sc.step_m
    trim = float("nan")
    hover = [(ti, zi - ri) for ti, zi, ri in zip(t, z, r, strict=True) if ti < sc.step_time_s]
    for k in range(len(hover)):
        if all(abs(e) <= sc.trim_band_m for _, e in hover[k:]):
            trim = hover[k][0]
            break
    win = [zi - ri for ti, zi, ri in zip(t, z, r, strict=True) if sc.hover_window_s[0] <= ti < sc.hover_window_s[1]]
    last = [(zi, zi - ri) for ti, zi, ri in zip(t, z, r, strict=True) if ti >= t[-1] - sc.stable_window_s + 1e-9]
    ptp = max(zi for zi, _ in last) - min(zi for zi, _ in last)
    stable = ptp < sc.stable_ptp_m and max(abs(e) for _, e in last) < sc.stable_error_m
    return {
        "overshoot": overshoot,
        "trim": trim,
        "hover_rms": float(np.sqrt(np.mean(np.square(win)))),
        "hover_peak": float(np.max(np.abs(win))),
        "stable": stable,
        "saturation": float(res.saturated_s[0]),
    }


def test_monte_carlo_statistics_equal_those_of_single_simulate_runs(box, gains):
    """Each Monte Carlo draw, re-flown alone with plain simulate(), gives the same metrics and aggregates."""
    seed = 5
    mc = monte_carlo(box, gains, "lqg_ltr", SENSOR, draws=1, seed=seed, scenario=SHORT, batch_size=7)
    assert len(mc.plants) == 17 and mc.plants[:16] == box.corners()
    direct = []
    for i, plant in enumerate(mc.plants):
        ctl = DigitalController(gains, batch=1)  # on the ground, estimate 0, thrust at the trim guess
        res = simulate(
            [plant],
            gains,
            SHORT.duration_s,
            SHORT.reference(),
            sensor=SENSOR,
            seed=seed,
            controller=ctl,
            record_every=SHORT.record_every,
            process_noise_n=SHORT.process_noise_n,
            noise_seeds=[[seed, i]],
        )
        direct.append(_direct_metrics(res, SHORT))
    m = mc.metrics
    np.testing.assert_allclose(m.overshoot, [d["overshoot"] for d in direct], rtol=0, atol=1e-9)
    np.testing.assert_allclose(m.trim_time_s, [d["trim"] for d in direct], rtol=0, atol=1e-9)
    np.testing.assert_allclose(m.hover_rms_m, [d["hover_rms"] for d in direct], rtol=0, atol=1e-9)
    np.testing.assert_allclose(m.hover_peak_m, [d["hover_peak"] for d in direct], rtol=0, atol=1e-9)
    np.testing.assert_allclose(m.saturation_s, [d["saturation"] for d in direct], rtol=0, atol=1e-9)
    assert list(m.stable) == [d["stable"] for d in direct]
    s = mc.summary
    ok = [d for d in direct if d["stable"]]
    assert s["draws"] == 17 and s["random_draws"] == 1
    assert 0 < len(ok) and any(np.isfinite(d["trim"]) for d in ok)  # the comparison below is not vacuous
    assert s["stable_fraction"] == pytest.approx(len(ok) / 17)
    assert s["overshoot_max"] == pytest.approx(max(d["overshoot"] for d in ok), abs=1e-9)
    assert s["overshoot_p95"] == pytest.approx(np.percentile([d["overshoot"] for d in ok], 95), abs=1e-9)
    assert s["hover_rms_m"] == pytest.approx(np.mean([d["hover_rms"] for d in ok]), abs=1e-9)
    assert s["saturation_time_max_s"] == pytest.approx(max(d["saturation"] for d in ok), abs=1e-9)
    trimmed = [d["trim"] for d in ok if np.isfinite(d["trim"])]
    assert s["trimmed_fraction"] == pytest.approx(len(trimmed) / len(ok))
    assert s["trim_time_max_trimmed_s"] == pytest.approx(max(trimmed), abs=1e-9)
    assert (s["trim_time_max_s"] is None) == (len(trimmed) < len(ok))


def test_baseline_flies_the_same_draws_with_the_same_noise(box, gains):
    """Per-draw noise: draw i of the baseline Monte Carlo equals draw i re-flown alone."""
    plants = [box.nominal, box.corners()[15]]
    batch = fly_steps(plants, gains, "baseline", SENSOR, 3, SHORT)
    alone = fly_steps([plants[1]], gains, "baseline", SENSOR, 3, SHORT, seed_offset=1)
    np.testing.assert_allclose(batch.z[1], alone.z[0], rtol=0, atol=1e-9)
    other_seed = fly_steps([plants[1]], gains, "baseline", SENSOR, 4, SHORT, seed_offset=1)
    assert not np.allclose(other_seed.z[0], alone.z[0])


def test_broken_gain_is_flagged_unstable_and_the_design_is_not(box, gains):
    """An integrator gain of the wrong sign (positive feedback) makes the nominal plant run away."""
    broken = dataclasses.replace(gains, kd=gains.kd * np.array([1.0, 1.0, 1.0, -1.0]))
    sc = StepScenario(step_time_s=4.0, duration_s=10.0, hover_window_s=(3.0, 4.0))
    good = step_metrics(fly_steps([box.nominal], gains, "lqg_ltr", SENSOR, 0, sc), sc)
    bad = step_metrics(fly_steps([box.nominal], broken, "lqg_ltr", SENSOR, 0, sc), sc)
    assert good.stable[0] and not bad.stable[0]
    summary = aggregate(bad, corners=1)
    assert summary["stable_fraction"] == 0.0 and summary["overshoot_max"] is None


def _synthetic(z: np.ndarray, t: np.ndarray, sc: StepScenario) -> SimResult:
    r = np.where(t >= sc.step_time_s, sc.hover_m + sc.step_m, sc.hover_m)
    n = z.shape[0]
    zeros = np.zeros_like(z)
    return SimResult(t=t, r=r, z=z, v=zeros, thrust_n=zeros, u=zeros + 0.4, z_hat=z, wind_mps=zeros,
                     saturated_s=np.arange(n, dtype=float))  # fmt: skip


def test_metric_definitions_on_hand_made_trajectories():
    sc = StepScenario()
    t = np.arange(1, 2001) * 0.01
    settle = np.where(t < 10.0, 1.0, 2.0)
    z = np.vstack([settle.copy(), settle.copy(), settle.copy()])
    z[0, t < 3.0] = 0.5  # outside the trim band until 3 s
    z[0, (t >= 11.0) & (t < 11.5)] = 2.15  # 15 % overshoot
    z[1, (t >= 9.0) & (t < 10.0)] = 1.2  # leaves the band just before the step: never trimmed
    z[2, t >= 17.0] = 2.0 + 0.5 * np.sin(np.arange(np.sum(t >= 17.0)))  # limit cycle at the end: unstable
    m = step_metrics(_synthetic(z, t, sc), sc)
    assert list(m.stable) == [True, True, False]
    assert m.overshoot[0] == pytest.approx(0.15) and m.overshoot[1] == pytest.approx(0.0)
    assert (
        m.trim_time_s[0] == pytest.approx(3.0)
        and np.isnan(m.trim_time_s[1])
        and m.trim_time_s[2] == pytest.approx(0.01)
    )
    assert m.hover_rms_m[0] == pytest.approx(0.0)
    assert m.hover_rms_m[1] == pytest.approx(np.sqrt(0.04 * 100 / 400))
    s = aggregate(m, corners=0)
    assert s["stable_fraction"] == pytest.approx(2 / 3)
    assert s["trim_time_max_s"] is None and s["trimmed_fraction"] == pytest.approx(0.5)
    assert s["saturation_time_max_s"] == 1.0  # the unstable draw (2 s) is not counted


def test_aggregate_percentiles_and_empty_input():
    n = 40
    rng = np.random.default_rng(1)
    m = StepMetrics(
        stable=np.ones(n, bool),
        overshoot=rng.uniform(0, 0.2, n),
        trim_time_s=rng.uniform(1, 5, n),
        hover_rms_m=rng.uniform(0, 0.1, n),
        hover_peak_m=rng.uniform(0, 0.3, n),
        steady_error_m=rng.normal(0, 0.01, n),
        saturation_s=rng.uniform(0, 1, n),
    )
    s = aggregate(m)
    assert s["overshoot_p95"] == pytest.approx(np.percentile(m.overshoot, 95))
    assert s["trim_time_max_s"] == pytest.approx(m.trim_time_s.max())
    assert s["hover_rms_p95_m"] == pytest.approx(np.percentile(m.hover_rms_m, 95))
    assert s["hover_peak_max_m"] == pytest.approx(m.hover_peak_m.max())
    empty = aggregate(
        StepMetrics(*(np.empty(0, dtype=bool if f == "stable" else float) for f in StepMetrics.__dataclass_fields__))
    )
    assert empty["draws"] == 0 and empty["stable_fraction"] is None


def test_gust_deviation_grows_with_amplitude_and_stays_physical(box, gains):
    rows, traces = gust_rejection(box, gains, SENSOR, 0, cases=[(1.0, 2.0), (4.0, 2.0)], settle_s=3.0, start_s=4.0)
    for kind in ("lqg_ltr", "baseline"):
        small, big = rows[0][kind], rows[1][kind]
        assert 0 < small["peak_m"] < big["peak_m"]
        # the air mass moves A d / 2 during the gust; the controlled vehicle must move less
        assert big["peak_m"] < 4.0 * 2.0 / 2
        assert big["rms_m"] < big["peak_m"]
        assert np.max(traces[kind].wind_mps) == pytest.approx(4.0, abs=0.01)


def test_cli_writes_results_and_prints_json(tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(["--estimator", "ltr", "--draws", "0", "--seed", "2", "--out", str(out), "--json", "--no-gusts"]) == 0
    data = json.loads(capsys.readouterr().out)
    for key in ("monte_carlo", "baseline"):
        for k in ("draws", "stable_fraction", "overshoot_max", "overshoot_p95", "trim_time_max_s", "hover_rms_m"):
            assert k in data[key]
        assert data[key]["draws"] == 16
    assert set(data["steps"]) == {"step_1m", "step_5m"}
    assert json.loads((out / "evaluation.json").read_text())["monte_carlo"] == data["monte_carlo"]
    md = (out / "evaluation.md").read_text()
    assert "| stable fraction |" in md and "baseline" in md
    assert (out / "monte_carlo.png").stat().st_size > 1000 and (out / "steps.png").exists()


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["--draws", "many"], "--draws must be an integer"),
        (["--draws", "-3"], "--draws must be in"),
        (["--seed", "1.5"], "--seed must be an integer"),
        (["--source", "sonar"], "--source must be one of"),
        (["--plant", "/nonexistent/plant.yaml"], "plant file not found"),
        (["--gains", "/nonexistent/gains.yaml"], "gains file not found"),
        (["--bogus"], "unrecognized arguments"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(argv, fragment, capsys, tmp_path):
    assert exit_code(main, [*argv, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert fragment in err and err.count("\n") == 1


def test_cli_unwritable_output_dir(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["--estimator", "ltr", "--out", str(blocker / "sub"), "--draws", "0"]) == 2
    assert "cannot create output directory" in capsys.readouterr().err
