"""The fused Monte Carlo's metrics on hand-made flights (``fused_evaluation``): the long hover's criteria
(issue 9's GPS-alone target) and the scenario with a step down (issue 10's 5 m steps)."""

import json
import math

import numpy as np
import pytest

from altitude_lqg.evaluation.fused_loop import (
    LOST_ALTITUDE_M,
    STEPS_5M,
    FusedScenario,
    hover_metrics,
    hover_scenario,
    summarise_hover,
)
from altitude_lqg.sim.closed_loop import SimResult


def _hover_run(z: np.ndarray, t: np.ndarray, arrive_s: np.ndarray, frame_std: float) -> SimResult:
    """A batch whose trajectories reach 2 m at ``arrive_s`` (one per vehicle) and whose altitude is ``z``."""
    r_traj = np.where(t[None, :] >= arrive_s[:, None], 2.0, 1.0)
    zeros = np.zeros_like(z)
    return SimResult(
        t=t,
        r=np.full(t.size, 2.0),
        z=z,
        v=zeros,
        thrust_n=zeros,
        u=zeros,
        z_hat=z,
        wind_mps=zeros,
        extra={"r_traj": r_traj, "phase": zeros, "d_hat": zeros, "frame_std_m": np.full(z.shape[0], frame_std)},
    )


def test_hover_metrics_measure_the_window_after_the_take_off() -> None:
    sc = hover_scenario(60.0)
    t = np.arange(1, round(sc.duration_s / 0.01) + 1) * 0.01
    arrive = np.array([4.0, 4.0, 4.0, 30.0])  # the last one's window does not fit in the run
    z = np.full((4, t.size), 2.0)
    w = (t >= 9.0) & (t < 69.0)  # the first three's window: 5 s after arriving, 60 s
    z[0, w] += 0.3 + 0.1 * np.sin(2 * np.pi * t[w])  # frame error 0.3, RMS about its mean 0.1 / sqrt(2)
    z[1, w] += np.linspace(0.0, 0.5, w.sum())  # a drift of 0.5 m over the minute
    z[2, w] += np.where(t[w] > 40.0, LOST_ALTITUDE_M + 0.5, 0.0)  # lost the altitude
    m = hover_metrics(_hover_run(z, t, arrive, 0.2), sc)
    assert m["own_rms_m"][0] == pytest.approx(0.1 / math.sqrt(2), rel=1e-3)
    assert m["frame_error_m"][0] == pytest.approx(0.3, abs=1e-4)
    assert m["error_abs_max_m"][0] == pytest.approx(0.4, abs=1e-4)
    assert m["drift_m"][1] == pytest.approx(0.5 * 50 / 60, abs=0.01)  # last 10 s mean minus first 10 s mean
    assert m["stable"].tolist() == [True, True, False, False]  # lost; incomplete (NaN is not < 3 m)
    assert np.isnan(m["own_rms_m"][3]) and np.all(np.isfinite(m["own_rms_m"][:3]))
    assert m["takeoff_s"].tolist() == pytest.approx([3.0, 3.0, 3.0, 29.0])
    s = summarise_hover(m)
    assert s["draws"] == 4 and s["incomplete"] == 1 and s["stable_fraction"] == 0.5
    # |error| <= 1 m + 0.2 m: the first two (0.4 m, 0.5 m); the frame error within 2 x 0.2 m: 0.3 m yes,
    # the drifting one's 0.25 m yes, the lost one's 1.2 m no
    assert s["within_error_bound_fraction"] == 0.5
    assert s["frame_within_2sigma_fraction"] == 0.5
    assert s["frame_std_m_max"] == 0.2


def test_a_step_down_holds_the_step_up_until_it() -> None:
    sc = STEPS_5M
    assert sc.setpoint(0.5) == 0.0 and sc.setpoint(10.0) == 2.0
    assert sc.setpoint(sc.step_s) == 7.0 and sc.setpoint(sc.step_down_s - 1e-6) == 7.0
    assert sc.setpoint(sc.step_down_s) == 2.0 and sc.setpoint(sc.land_s) == 0.0
    assert sc.step_end_s == sc.step_down_s
    assert FusedScenario().step_end_s == FusedScenario().land_s  # no step down: the step up holds until landing


def test_cli_hover_of_gps_alone_writes_its_criteria(tmp_path, capsys) -> None:
    """``evaluate --estimator fused --source gps --sources gps --hover-s S``: the long hover's summary."""
    from altitude_lqg.cli.evaluate import main

    out = tmp_path / "ev"
    argv = ["--estimator", "fused", "--source", "gps", "--sources", "gps", "--hover-s", "10", "--draws", "0"]
    assert main([*argv, "--out", str(out), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    s = data["summary"]
    assert s["draws"] == 16 and s["stable_fraction"] == 1.0 and s["incomplete"] == 0
    assert 0.2 < s["frame_std_m_max"] < 0.6  # about 1 m / sqrt(the fixes averaged on the ground)
    assert data["scenario"]["hover_window_s"] == 10.0
    assert json.loads((out / "fused_evaluation.json").read_text())["summary"] == s


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["--estimator", "fused", "--hover-s", "soon"], "--hover-s must be a number"),
        (["--estimator", "fused", "--hover-s", "5"], "--hover-s must be in [10, 3600]"),
        (["--estimator", "fused", "--hover-s", "nan"], "--hover-s must be in"),
        (["--estimator", "ltr", "--hover-s", "60"], "--hover-s needs --estimator fused"),
        (["--estimator", "fused", "--sources", "sonar"], "--sources must name sources"),
    ],
)
def test_cli_bad_hover_input_is_one_line_and_exit_2(argv, fragment, capsys, tmp_path) -> None:
    from altitude_lqg.cli.evaluate import main

    assert main([*argv, "--draws", "0", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert fragment in err and err.count("\n") == 1
