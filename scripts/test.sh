#!/usr/bin/env bash
# Set up (pinned test dependencies) and run the whole test suite; exits non-zero on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh requirements-test.txt
# the two-host loss tests drop packets with iptables inside their own network namespaces
if [ "$(id -u)" = 0 ] && ! command -v iptables >/dev/null && command -v apt-get >/dev/null; then
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq iptables) >/dev/null 2>&1 \
    || echo "note: could not install iptables; the packet-loss tests will say so and skip"
fi
# px4_msgs test subset for the px4_bridge tests (apt-get cmake/g++/python3-dev as root if missing; ~30-50 s once)
./scripts/build_px4_msgs.sh
. scripts/env.sh
.venv/bin/ruff check altitude_lqg test scripts benchmarks launch
# set-up, design and a short lockstep demo on the other supported interpreters (3.12, 3.13); before the
# suite, so that pytest's summary line is the last line of the run
SMOKE_STRICT=1 ./scripts/smoke_pythons.sh  # a missing interpreter fails the run (a warning is not a test)
# the 15 slowest tests are listed before the summary line (where the suite's time goes); two workers on the
# 2 cores, a test file to each in turn (a module's fixtures are built once); a test marked realtime runs while
# the other worker waits (test/conftest.py: it once ticked at 525 Hz beside another flight)
.venv/bin/python -m pytest -q -p no:cacheprovider -n 2 --dist loadfile --durations=15 "$@"
