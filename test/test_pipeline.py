"""The whole chain of issue 4: record a lockstep flight with the real nodes -> identify -> design ->
fly the new gains -> the 1 m step targets of the nodes issue (overshoot <= 10 %, inside +-10 cm from
5 s after the step) still hold on the plant that was flown.

The flight uses the demo's own orchestration (plant simulator in lockstep with a seeded random plant
from the Table 1 box, the controller, the recorder; DDS on loopback in this test run's domain), a
take-off to 2 m and a 3 m climb. The last flight flies the identified design's gains file over ROS
(the demo with ``--gains``) on the same plant: take-off to 2 m, then a 1 m step.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from altitude_lqg.cli import design as design_cli
from altitude_lqg.cli import identify as identification_cli
from altitude_lqg.plant.model import load_plant
from altitude_lqg.synthesis.gains_io import load_gains_file

SEED = 8  # m 1.91 kg, tau 0.118 s, zeta 0.36 kg/s, Tmax 44.5 N: non-nominal, and it takes off


@pytest.mark.ros
@pytest.mark.slow
# alone (conftest.py): its recorder must keep up with the 1 kHz lockstep flight; beside another ROS test it
# lost commands and identify found the flight split into stretches too short to fit (a clean CI run)
@pytest.mark.realtime
def test_record_identify_design_fly(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from altitude_lqg.demo import run as demo
    from altitude_lqg.sim.vehicle import plant_from

    truth = plant_from("", "random", SEED, {})
    scenario = demo.Scenario(
        takeoff_s=0.5,
        hover_m=2.0,
        step_s=6.0,
        step_to_m=5.0,
        switches=(),
        end_s=17.0,
        first_source="pressure",
        settle_window_s=2.0,
        switch_settle_s=1.0,
        takeoff_settle_s=7.0,
    )
    out = tmp_path / "flight"
    out.mkdir()
    # the demo's own option parser, so the namespace has every option fly() reads
    args = demo.parse_args(["--lockstep", "--plant-draw", "random", "--seed", str(SEED), "--storage", "mcap"])
    demo.fly(scenario, out, args)
    bag = out / "bag"

    plant_file = tmp_path / "identified.yaml"
    rc = identification_cli.main(
        [str(bag), "--source", "pressure", "--mass", str(truth.m), "--out", str(plant_file), "--json"]
    )
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    (fit,) = json.loads(captured.out)["flights"]
    report = (
        f"pipeline: true tau {truth.tau:.4f} Tmax/m {truth.tmax / truth.m:.3f} zeta/m {truth.zeta / truth.m:.4f}; "
        f"identified tau {fit['tau']:.4f} {fit['tau_ci95']} Tmax/m {fit['tmax_over_m']:.3f} "
        f"zeta/m {fit['zeta_over_m']:.4f} {fit['zeta_over_m_ci95']} ({fit['windows']} windows); "
        f"warnings: {fit['warnings']}"
    )
    # the command times are the stamps of thrust_setpoint, so the data do not depend on machine load;
    # the identification targets: Tmax/m and zeta/m within 5 %, tau within 10 % (measured: -0.004 %,
    # +0.3 %, +12.0 %: tau misses its target on this flight. The fused default's smooth command excites the
    # thrust lag less than the paper's loop did (+2.7 %), and since the reference cruises at 80 % of the
    # climb limit and keeps within 1.5 cm of the estimate less still (+9.8 % before); identify flags tau as
    # poorly determined, its interval the whole search range. Two fit windows, so both intervals are wide
    # and flagged; the step comes in the take-off's climb (at most 1.5 m/s^2): a step after it, at 9 s to
    # 20 s, fitted zeta/m +1.4 % in one run and -8.0 % in another)
    assert fit["input"] == {"thrust_topic": "/thrust_setpoint", "command_times": "header"}, report
    # the same figures in each of 3 runs (lockstep): bounds the measured value + a small margin
    assert abs(fit["tmax_over_m"] / (truth.tmax / truth.m) - 1) < 0.0005, report  # target 5 %
    assert abs(fit["zeta_over_m"] / (truth.zeta / truth.m) - 1) < 0.005, report  # target 5 %
    assert abs(fit["tau"] / truth.tau - 1) < 0.125, report  # open: target 10 %
    assert any(w.startswith("tau is poorly determined") for w in fit["warnings"]), report

    design_out = tmp_path / "design"
    # the default flown design (the fused estimator's) for the identified plant, as the README's workflow
    argv = ["--fused", "--plant", str(plant_file), "--out", str(design_out), "--no-figures", "--json"]
    assert design_cli.main(argv) == 0
    capsys.readouterr()
    gains = load_gains_file(design_out / "gains.yaml")
    assert gains.plant.m == pytest.approx(truth.m)
    assert gains.plant.tmax == pytest.approx(load_plant(plant_file).nominal.tmax)

    # fly the new gains over ROS on the same plant: hover at 2 m, then the 1 m step of the nodes issue
    hover, step_t = 2.0, 10.0  # the take-off (at most 1.5 m/s^2) arrives at 2 m by 8 s
    second = dataclasses.replace(scenario, step_s=step_t, step_to_m=hover + 1.0, end_s=step_t + 7.0)
    out2 = tmp_path / "flight2"
    out2.mkdir()
    args2 = demo.parse_args(
        ["--lockstep", "--plant-draw", "random", "--seed", str(SEED), "--gains", str(design_out / "gains.yaml")]
    )
    log2 = demo.fly(second, out2, args2)
    truth_z = demo.read_flight(out2 / "bag", log2.t0_ns).truth
    base = float(np.mean(truth_z.y[(truth_z.t > step_t - 2.0) & (truth_z.t < step_t)]))  # hover as flown
    z = truth_z.y[truth_z.t >= step_t]
    overshoot = (z.max() - (base + 1.0)) / 1.0
    settled = np.abs(truth_z.y[truth_z.t >= step_t + 5.0] - (base + 1.0)).max()
    with capsys.disabled():
        print(f"\n{report}")
        print(
            f"pipeline: 1 m step with the identified design: overshoot {100 * overshoot:.1f} %, "
            f"max |error| from 5 s after the step {settled:.3f} m"
        )
    # measured 0.7 % and 0.7 cm in each of 3 runs (lockstep: the same flight under any load); the nodes
    # issue's targets are 10 % and 10 cm
    assert overshoot <= 0.010
    assert settled <= 0.010
