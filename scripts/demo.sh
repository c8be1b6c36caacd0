#!/usr/bin/env bash
# Set up and run the main job: the closed-loop demo over real ROS 2 (both nodes, a flight, a bag, plots).
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh requirements.txt
. scripts/env.sh
exec .venv/bin/altitude-lqg demo --out "${1:-demo_out}"
