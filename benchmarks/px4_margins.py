"""The fused estimator flying PX4's estimate alone (the `px4` source): worst margins over the nominal plant
and Table 1's 16 corners, with the command every 1 ms and held at the bridge's setpoint rates.

    python benchmarks/px4_margins.py [--rates 100 50]

`design --command-rate-hz F` prints the LTR observer's loops (`multirate.px4`) but not this one: the
fused estimator's flown loops there are its source sets (barometer, SLAM, GPS, all), and px4 is flown
alone. docs/px4.md's margin table quotes this script's output for the fused estimator on px4.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse

from altitude_lqg.evaluation.design_search import analyse_flown, flown_margins_at_command_rate
from altitude_lqg.plant.model import load_plant
from altitude_lqg.plant.sensors import DEFAULT_SENSORS
from altitude_lqg.synthesis.design import FUSED_WEIGHTS, design

PX4_ALONE = (("px4 alone", ("px4",), "px4"),)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[100.0, 50.0], help="bridge setpoint rates [Hz]")
    args = ap.parse_args()
    box = load_plant()
    gains = design(box.nominal, FUSED_WEIGHTS)
    spec = DEFAULT_SENSORS["px4"]
    (loop,) = analyse_flown(gains, box, loops=PX4_ALONE)
    print(f"fused estimator, px4 alone ({spec.rate_hz:g} Hz, {100 * spec.noise_std_m:g} cm), nominal + 16 corners:")
    print(
        f"  1 kHz (no hold): PM {loop.phase_margin_deg:.2f} deg, GM +{loop.gain_margin_upper_db:.2f}/"
        f"{loop.gain_margin_lower_db:.2f} dB, {'stable' if loop.stable else 'UNSTABLE'}, command std "
        f"{loop.command_std:.4f}"
    )
    for rate in args.rates:
        (m,) = flown_margins_at_command_rate(gains, box, rate, loops=PX4_ALONE)
        print(
            f"  {rate:g} Hz (held): PM {m['phase_margin_deg']:.2f} deg, GM +{m['gain_margin_upper_db']:.2f}/"
            f"{m['gain_margin_lower_db']:.2f} dB, {'stable' if m['stable'] else 'UNSTABLE'}"
        )


if __name__ == "__main__":
    main()
