"""Benchmark (not a test): issue 9's ROS 2 runs in real time (no lockstep), the fused estimator in the node.

The heaviest/slowest and the lightest/fastest Table 1 corners, the controller and simulator nodes at
1 kHz over Fast DDS:

* every source present: take off on the barometer as the height reference, hover at 2 m, switch the
  reference to GPS (``ros2 param set`` as a service call), 20 s: max |z - 2| and RMS (targets 0.3 m, 0.1 m);
* GPS alone (the simulator's barometer and SLAM off): take off, then 25 s of hover: max |z - 2| and the
  RMS about its own mean (targets 1 m plus the frame-zero uncertainty, 0.3 m).

``test/test_fused_nodes.py`` asserts both cases in lockstep (GPS alone: its fix and its Doppler velocity).

    python benchmarks/bench_fused_realtime.py [--domain 27]

Asserts nothing: real time on a shared machine varies with its load.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))

from nodes_harness import start_pair, window

from altitude_lqg.core.procs import ProcessSet, ros_env
from altitude_lqg.demo.client import LoopClient

CORNERS = {
    "heavy": {"m": 2.45, "tau": 0.1192, "zeta": 0.6176, "tmax": 41.9049},
    "light": {"m": 1.65, "tau": 0.01, "zeta": 0.2395, "tmax": 45.1786},
}


def fly(log_dir: Path, plant: dict, gps_alone: bool) -> str:
    procs = ProcessSet(log_dir, env=ros_env())
    obs = LoopClient(name="bench_observer", procs=procs, lockstep=False)
    try:
        sim = {"initial_altitude_m": 0.0, "slam.dropout_rate_hz": 0.0, **plant}
        ctl: dict[str, object] = {"estimator": "fused", "sensor_source": "gps" if gps_alone else "pressure"}
        if gps_alone:
            sim.update({"pressure.enabled": False, "slam.enabled": False})
            ctl["source_priority"] = ["gps"]
        start_pair(procs, sim_params=sim, ctl_params=ctl, lockstep=False)
        # real time: the ground truth is stamped with the wall clock; times below are from its first stamp
        obs.wait_until(lambda: obs.truth_s > 0, "no ground truth", 60.0)
        t0 = obs.truth_s
        obs.run_until(t0 + 1.0)
        obs.publish_setpoint(2.0)
        if gps_alone:
            start, end = 15.0, 40.0
            obs.run_until(t0 + end)
            t, z = obs.truth()
            hover = window(t - t0, z, start, end)
            return (f"GPS alone, {start:g}-{end:g} s: max |z - 2| {np.abs(hover - 2.0).max():.3f} m, "
                    f"RMS about its own mean {hover.std():.3f} m")
        t_switch, end = 16.0, 36.0
        obs.run_until(t0 + t_switch)
        ok = obs.set_params("altitude_controller", {"sensor_source": "gps"})
        obs.run_until(t0 + end)
        t, z = obs.truth()
        err = window(t - t0, z, t_switch, end) - 2.0
        return (f"switch to GPS at {t_switch:g} s (accepted: {ok[0][0]}), next 20 s: max |z - 2| "
                f"{np.abs(err).max():.3f} m, RMS {np.sqrt(np.mean(err**2)):.3f} m")
    except Exception as exc:  # a run that cannot finish is a figure too
        return f"did not finish: {exc}"
    finally:
        obs.close()
        procs.stop_all(grace_s=5.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--domain", type=int, default=27, help="ROS_DOMAIN_ID of the run")
    args = ap.parse_args(argv)
    os.environ["ROS_DOMAIN_ID"] = str(args.domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    for name, plant in CORNERS.items():
        for gps_alone in (False, True):
            with tempfile.TemporaryDirectory() as tmp:
                line = fly(Path(tmp), plant, gps_alone)
            print(f"{name} corner ({os.getloadavg()[0]:.1f} load): {line}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
