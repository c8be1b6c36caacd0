#!/usr/bin/env python3
"""Run the property tests of test/test_properties.py with many examples (default 10,000 each).

    python scripts/fuzz.py                   # >= 10,000 examples per cheap property, random seeds
    python scripts/fuzz.py --examples 2000 -k estimator
    python scripts/fuzz.py --seed 1234       # reproduce a run

Expensive properties (design, closed-loop flights) run a fixed fraction of the count (their
``profile(scale)`` in the test file). Prints, per property, the examples run and the time, then
the counters the properties keep (ticks, messages, rejections by reason, saturations) and exits 1
on the first falsified property (hypothesis prints the minimal failing example).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--examples", type=int, default=10_000, help="examples per property (scaled for slow ones)")
    ap.add_argument("-k", dest="select", default="", help="only properties whose name contains this")
    ap.add_argument("--seed", type=int, default=None, help="hypothesis seed (default: random)")
    args = ap.parse_args(argv)
    if args.examples < 1:
        print("fuzz: --examples must be >= 1", file=sys.stderr)
        return 2
    # Settings are read when the test module is imported: set them first.
    os.environ["ALTITUDE_LQG_EXAMPLES"] = str(args.examples)
    os.environ["ALTITUDE_LQG_FUZZ_RANDOM"] = "1"
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    spec = importlib.util.spec_from_file_location("test_properties", ROOT / "test" / "test_properties.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    from hypothesis import seed as hyp_seed

    props = [
        (name, fn)
        for name, fn in vars(mod).items()
        if name.startswith("test_") and hasattr(fn, "hypothesis") and args.select in name
    ]
    if not props:
        print(f"fuzz: no property matches '{args.select}'", file=sys.stderr)
        return 2
    run_seed = args.seed if args.seed is not None else int.from_bytes(os.urandom(4), "little")
    print(f"fuzz: {len(props)} properties, base {args.examples} examples each, seed {run_seed}", flush=True)
    total = 0
    t_all = time.perf_counter()
    failed: list[str] = []
    for name, fn in props:
        before = sum(v for k, v in mod.COUNTS.items() if k.endswith("examples") or k.endswith("flights"))
        t0 = time.perf_counter()
        status = "ok"
        try:
            hyp_seed(run_seed)(fn)()
        except Exception as exc:  # the falsifying example is in the exception's notes
            traceback.print_exception(exc, file=sys.stderr)
            status = "FALSIFIED"
            failed.append(f"{name}: {type(exc).__name__}")
        n = sum(v for k, v in mod.COUNTS.items() if k.endswith("examples") or k.endswith("flights")) - before
        total += n
        print(f"  {name:<72} {n:>7} examples {time.perf_counter() - t0:8.1f} s  {status}", flush=True)
    print(f"total: {total} examples passed in {time.perf_counter() - t_all:.1f} s, {len(failed)} properties falsified")
    print("counters:")
    for key in sorted(mod.COUNTS):
        print(f"  {key:<40} {mod.COUNTS[key]}")
    if failed:
        print(f"fuzz: falsified (seed {run_seed}): {'; '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
