"""The fused estimator in the controller node over real ROS 2 (lockstep, Fast DDS): issue 9's failure case.

Heavy/slow and light/fast Table 1 corners, barometer, GPS and SLAM all present: take off on the barometer
as the height reference, hover at 2 m, switch the reference to GPS with a parameter call, 20 s; and GPS
alone (its fix and its Doppler velocity) from the ground.
"""

from __future__ import annotations

import numpy as np
import pytest
from nodes_harness import start_pair, window

from altitude_lqg.demo.client import LoopClient

pytestmark = [pytest.mark.ros, pytest.mark.slow]

HEAVY = {"m": 2.45, "tau": 0.1192, "zeta": 0.6176, "tmax": 41.9049}
LIGHT = {"m": 1.65, "tau": 0.01, "zeta": 0.2395, "tmax": 45.1786}


@pytest.mark.parametrize("plant", [HEAVY, LIGHT], ids=["heavy", "light"])
def test_take_off_on_pressure_then_gps_holds_the_corner_plants(procs, plant):
    obs = LoopClient(name="test_observer", procs=procs)
    try:
        start_pair(
            procs,
            sim_params={"initial_altitude_m": 0.0, "slam.dropout_rate_hz": 0.0, **plant},
            ctl_params={"estimator": "fused", "sensor_source": "pressure"},
        )
        obs.run_until(1.0)
        obs.publish_setpoint(2.0)
        t_switch, end = 16.0, 36.0
        obs.run_until(t_switch)
        assert obs.set_params("altitude_controller", {"sensor_source": "gps"}) == [(True, "")]
        obs.run_until(end)
        t, z = obs.truth()
        after = window(t, z, t_switch, end)
        err = after - 2.0
        print(
            f"\n{plant}: after the switch to GPS |z - 2| max {np.abs(err).max():.3f} m, RMS "
            f"{np.sqrt(np.mean(err**2)):.3f} m; before {window(t, z, t_switch - 4.0, t_switch).mean():.3f} m; "
            f"{obs.diag[-1].values['model_resets']} model resets"
        )
        # issue 9's targets over ROS: 0.3 m and 0.1 m RMS; measured (lockstep, seed 1): heavy 0.012 / 0.007 m,
        # light 0.008 / 0.003 m (the LTR estimator lands the heavy corner and flies the light one away here)
        assert np.abs(err).max() <= 0.015
        assert np.sqrt(np.mean(err**2)) <= 0.008
        last = obs.diag[-1].values
        assert last["estimator"] == "fused" and last["active_source"] == "gps" and last["phase"] == "flight"
        _ts, st = obs.states()
        assert st.shape[1] == 9 and st[-1, 8] == 2.0  # controller_state ends with the phase (2 = flight)
    finally:
        obs.close()


@pytest.mark.parametrize("plant", [HEAVY, LIGHT], ids=["heavy", "light"])
def test_gps_alone_takes_off_and_hovers_the_corner_plants(procs, plant):
    """The simulator's barometer and SLAM off: GPS's fix and its Doppler velocity (``sensors/gps/velocity``)
    are all the controller has. Take off to 2 m, then 25 s of hover (issue 9: within 1 m plus the frame
    zero's uncertainty, 0.3 m RMS about its own mean)."""
    obs = LoopClient(name="test_observer", procs=procs)
    try:
        start_pair(
            procs,
            sim_params={"initial_altitude_m": 0.0, "pressure.enabled": False, "slam.enabled": False, **plant},
            ctl_params={"sensor_source": "gps", "source_priority": ["gps"]},
        )
        obs.run_until(1.0)
        obs.publish_setpoint(2.0)
        t0, end = 20.0, 45.0
        obs.run_until(end)
        t, z = obs.truth()
        hover = window(t, z, t0, end)
        last = obs.diag[-1].values
        print(
            f"\nGPS alone, {plant}: hover {hover.mean():.3f} m, |z - 2| max {np.abs(hover - 2.0).max():.3f} m, RMS "
            f"about its mean {hover.std():.3f} m, frame std {float(last['frame_std_m']):.2f} m; "
            f"{last['gps.velocity_applied']} velocity samples fused"
        )
        assert last["active_source"] == "gps" and last["phase"] == "flight" and int(last["gps.velocity_applied"]) > 150
        # targets 1 m (plus the frame zero's 0.24 m: the take-off waits for takeoff_frame_std_m) and 0.3 m;
        # measured (lockstep, seed 1): heavy 0.308 / 0.081 m, light 0.294 / 0.087 m (0.546 / 0.089 and 0.506 /
        # 0.104 m with the 0.32 m home of the first fixes)
        assert np.abs(hover - 2.0).max() <= 0.4 and hover.std() <= 0.11
    finally:
        obs.close()


def test_px4_source_alone_on_the_heavy_corner(procs):
    """The px4 source (PX4's estimate as px4_bridge publishes it: PoseWithCovarianceStamped with epv^2)
    as the only source, simulated: the fused estimator takes each sample's variance from the message.
    The heavy corner from the ground: before the gate cross-check it hovered 0.76 m low with the estimate
    at 2 m (the reference re-anchored on a gate streak). test_px4_bridge.py flies px4 through the bridge
    and the fake PX4, with the controller's default (fused) estimator too."""
    estimator, plant = "fused", HEAVY
    obs = LoopClient(name="test_observer", procs=procs)
    try:
        off = {f"{s}.enabled": False for s in ("pressure", "gps", "slam")}
        start_pair(
            procs,
            sim_params={"initial_altitude_m": 0.0, "px4.enabled": True, **off, **plant},
            ctl_params={"estimator": estimator, "sensor_source": "px4", "source_priority": ["px4"]},
        )
        obs.run_until(1.0)
        obs.publish_setpoint(2.0)
        step_t, end = 12.0, 20.0
        obs.run_until(step_t)
        obs.publish_setpoint(3.0)
        obs.run_until(end)
        t, z = obs.truth()
        hover = window(t, z, step_t - 3.0, step_t)
        overshoot = (window(t, z, step_t, end).max() - 3.0) / 1.0
        late = np.abs(window(t, z, step_t + 5.0, end) - 3.0).max()
        print(
            f"\npx4 alone, {estimator}, {plant or 'nominal'}: hover max |z - 2| {np.abs(hover - 2.0).max():.3f} m; "
            f"1 m step overshoot {100 * overshoot:.1f} %, max |e| from 5 s after {late:.3f} m"
        )
        last = obs.diag[-1].values
        assert last["active_source"] == "px4" and last["px4.accepted"] != "0", last
        # measured (lockstep): 0.7 cm (1.3 cm at a 3 m/s^2 take-off, 7.5 cm before the gain scheduling and the
        # leash, 2.7 cm before d learnt a manoeuvre's drag error), 0.3 % (0.0 %, 4.5 %, 1.0 %), 0.3 cm (0.5 cm,
        # 3.6 cm, 1.0 cm)
        assert np.abs(hover - 2.0).max() <= 0.02
        assert overshoot <= 0.01
        assert late <= 0.01
    finally:
        obs.close()
