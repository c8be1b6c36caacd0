#!/usr/bin/env bash
# Set up (pinned test dependencies) and run the whole test suite; exits non-zero on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."
# the whole command's time: test/conftest.py prints it before pytest's summary line (which stays the last line)
ALQ_TEST_T0="$(date +%s.%N)"
export ALQ_TEST_T0
# set-up, design and a short lockstep demo on the other supported interpreters (3.12, 3.13), each in a venv of
# its own from the registry: beside this venv's set-up, the px4_msgs build and ruff (lockstep: no timing to
# disturb), waited for before the suite, so that its lines come first and no real-time test runs beside it
smoke_log="$(mktemp)"
SMOKE_STRICT=1 ./scripts/smoke_pythons.sh >"$smoke_log" 2>&1 &  # a missing interpreter fails the run
smoke_pid=$!
trap 'kill "$smoke_pid" 2>/dev/null || true; rm -f "$smoke_log"' EXIT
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
smoke_rc=0
wait "$smoke_pid" || smoke_rc=$?
cat "$smoke_log"
[ "$smoke_rc" = 0 ] || exit "$smoke_rc"
ALQ_TEST_SETUP_S="$(python3 -c "import sys, time; print(f'{time.time() - float(sys.argv[1]):.0f}')" "$ALQ_TEST_T0")"
export ALQ_TEST_SETUP_S
echo "test.sh: set-up, px4_msgs, ruff and the smoke runs took ${ALQ_TEST_SETUP_S} s"
# the 15 slowest tests are listed before the summary line (where the suite's time goes); two workers on the
# 2 cores, a test file to each in turn (a module's fixtures are built once), the slowest files first
# (test/conftest.py); a test marked realtime runs while the other worker waits (it once ticked at 525 Hz
# beside another flight)
.venv/bin/python -m pytest -q -p no:cacheprovider -n 2 --dist loadfile --no-loadscope-reorder --durations=15 "$@"
