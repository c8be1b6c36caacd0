"""Benchmark (not a test): the two-host flight of test_two_hosts.py repeated, with the spread.

Controller and simulator in two network namespaces joined by a veth pair (needs root, ``ip`` and
``iptables``), real time at 1 kHz: hover at 2 m, a 1 m step per phase, clean link, then 10 %, 30 %
and 50 % random loss both ways (test/two_hosts_flight.py). Prints per phase the overshoot, the error
5-10 s after the step, failsafe entries and fallbacks, and the clean-link latency from a barometer
sample's stamp to the publication of the thrust command that used it (target p99 <= 3 ms), per run
and as min / median / max over the runs.

    python benchmarks/bench_two_hosts.py [--runs 3]

Asserts nothing: the machine is shared, so the figures vary with its load.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))

from netns import NetnsPair, loss_unavailable, why_unavailable
from two_hosts_flight import PHASES, clean_latency_ms, fly, frame_offset_m, non_log_lines, phase_figures


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args(argv)
    reason = why_unavailable() or loss_unavailable()
    if reason:
        print(f"bench_two_hosts: cannot run here: {reason}", file=sys.stderr)
        return 2
    rows: list[dict[str, dict[str, float]]] = []
    for run in range(args.runs):
        with NetnsPair.create() as link, tempfile.TemporaryDirectory() as tmp:
            rec = fly(link, Path(tmp))
        if "error" in rec:
            print(f"run {run + 1}: {rec['error']}")
            continue
        frame = frame_offset_m(rec)
        figs = {name: phase_figures(rec, name, frame) for name, *_ in PHASES[1:]}
        figs["frame_offset"] = {"m": round(frame, 3)}
        figs["latency_ms"] = clean_latency_ms(rec)
        rows.append(figs)
        print(f"run {run + 1} (load {os.getloadavg()[0]:.1f}), dropped packets {rec['dropped_packets']}:")
        for name, f in figs.items():
            print(f"  {name:<10} {f}")
        dirty = {side: non_log_lines(rec["stderr"][side])[:40] for side in ("ctl", "sim")}
        print(f"  exit codes {rec['exit_codes']}, non-log stderr lines {dirty}")
    if not rows:
        return 1
    print(f"\nspread over {len(rows)} runs (min / median / max):")
    for name in rows[0]:
        for key in rows[0][name]:
            vals = np.array([r[name][key] for r in rows], dtype=float)
            print(f"  {name:<10} {key:<42} {vals.min():9.3f} {np.median(vals):9.3f} {vals.max():9.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
