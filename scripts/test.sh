#!/usr/bin/env bash
# Set up (pinned test dependencies) and run the whole test suite; exits non-zero on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh requirements-test.txt
. scripts/env.sh
.venv/bin/ruff check altitude_lqg test scripts benchmarks launch
.venv/bin/python -m pytest -q -p no:cacheprovider "$@"
