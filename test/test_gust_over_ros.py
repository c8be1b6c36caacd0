"""The default over real ROS 2 (simulator and controller nodes, lockstep, the fused estimator): the 4 m/s, 2 s
gust with every source fused against the offline batch figure (issue 24; the means over 3 noise seeds agree
within 10 %: the two paths cannot share noise streams, the simulator node draws its own, and the gust itself
dominates the peak), and a lasting barometer step with GPS beside (issue 25)."""

from __future__ import annotations

import numpy as np
import pytest
from nodes_harness import log_dir, start_pair, window

from altitude_lqg.core.procs import ProcessSet, ros_env
from altitude_lqg.demo.client import LoopClient
from altitude_lqg.evaluation.ltr_loop import PRE_WINDOW_S, GustBatch
from altitude_lqg.plant.model import load_plant
from altitude_lqg.plant.wind import Gust
from altitude_lqg.sim.closed_loop import simulate_fused
from altitude_lqg.synthesis.design import FUSED_WEIGHTS, design

pytestmark = [pytest.mark.ros, pytest.mark.slow]

HOVER_M = 10.0
GUST_AT_S, GUST_S, GUST_MPS = 12.0, 2.0, 4.0
END_S = GUST_AT_S + GUST_S + 4.0
SEEDS = (1, 2, 3)


def _peak(t: np.ndarray, z: np.ndarray) -> float:
    before = window(t, z, GUST_AT_S - PRE_WINDOW_S, GUST_AT_S).mean()
    return float(np.abs(window(t, z, GUST_AT_S, END_S) - before).max())


def test_the_4_m_s_gust_over_ros_agrees_with_the_offline_figure(tmp_path) -> None:
    ros = []
    for seed in SEEDS:
        procs = ProcessSet(log_dir(tmp_path / f"seed{seed}"), env=ros_env())  # a set per flight: none left over
        start_pair(
            procs,
            sim_params={"initial_altitude_m": HOVER_M, "seed": seed, "slam.dropout_rate_hz": 0.0,
                        "wind.gust_start_s": [GUST_AT_S], "wind.gust_duration_s": [GUST_S],
                        "wind.gust_amplitude_mps": [GUST_MPS]},
        )
        obs = LoopClient("", name=f"gust_observer_{seed}", procs=procs)
        try:
            obs.run_until(END_S)
            t, z = obs.truth()
        finally:
            obs.close()
            procs.stop_all()
        ros.append(_peak(t, z))
    box = load_plant()
    res = simulate_fused([box.nominal] * len(SEEDS), design(box.nominal, FUSED_WEIGHTS), END_S, lambda t: HOVER_M,
                         noise_seeds=[[s, 0] for s in SEEDS], z0_m=HOVER_M,
                         wind=GustBatch([Gust(GUST_AT_S, GUST_S, GUST_MPS)] * len(SEEDS)).step, record_every=5)
    offline = [_peak(res.t, z) for z in res.z]
    print(f"\n4 m/s, 2 s gust, every source fused: over ROS {np.mean(ros) * 100:.1f} cm "
          f"({', '.join(f'{p * 100:.1f}' for p in ros)}), offline {np.mean(offline) * 100:.1f} cm "
          f"({', '.join(f'{p * 100:.1f}' for p in offline)})")
    assert np.mean(ros) == pytest.approx(np.mean(offline), rel=0.10)


def test_a_lasting_barometer_step_over_ros_falls_back_to_gps(tmp_path) -> None:
    """Issue 25's case over real ROS (lockstep): hovering at 2 m on the barometer with GPS beside (SLAM off),
    the simulator's barometer steps +2 m and stays (``pressure.bias_m``): the controller faults it, falls back
    to GPS (and, once the barometer is re-anchored at its new offset after ``recovery_s``, returns to it) and
    keeps the vehicle within 0.3 m of 2 m (before: flown into the ground). Measured: 1 fault, 3.5 cm."""
    procs = ProcessSet(log_dir(tmp_path), env=ros_env())
    start_pair(procs, sim_params={"slam.enabled": False, "slam.dropout_rate_hz": 0.0},
               ctl_params={"sensor_source": "pressure"})
    obs = LoopClient("", name="step_observer", procs=procs, record=True)
    try:
        obs.run_until(4.0)
        assert obs.set_params("plant_simulator", {"pressure.bias_m": 2.0})[0][0]
        obs.run_until(12.0)
        t, z = obs.truth()
        after = [d for d in obs.diag if d.stamp_s >= 4.0]
        faults = max(int(d.values.get("pressure.faults", 0)) for d in after)
        active = {d.values["active_source"] for d in after}
    finally:
        obs.close()
        procs.stop_all()
    dev = float(np.abs(window(t, z, 4.0, 12.0) - 2.0).max())
    print(f"\nbarometer +2 m over ROS: {faults} fault(s), flown on {sorted(active)} after it, |z - 2| max "
          f"{dev * 100:.1f} cm")
    assert faults >= 1 and "gps" in active and dev <= 0.05
