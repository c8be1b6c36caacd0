#!/usr/bin/env bash
# Create the venv with the pinned dependencies and this package (editable). Idempotent.
#   ./scripts/setup.sh [requirements file]     PYTHON=python3.12 VENV=.venv-3.12 to choose both
set -euo pipefail
cd "$(dirname "$0")/.."
req="${1:-requirements.txt}"
python="${PYTHON:-python3}"
venv="${VENV:-.venv}"
# numpy 2.4 and scipy 1.17 (pinned) need Python >= 3.11; tested: 3.11, 3.12 (Ubuntu 24.04, ROS 2 Jazzy's), 3.13
if ! "$python" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' 2>/dev/null; then
  found="$("$python" -c 'import platform; print(platform.python_version())' 2>/dev/null || echo "no $python")"
  echo "setup: needs Python 3.11 to 3.13 (numpy 2.4 and scipy 1.17 need >= 3.11), found $found; install one (Ubuntu 24.04: apt-get install python3 python3-venv; else pyenv install 3.12) and run PYTHON=/path/to/python3.12 $0" >&2
  exit 2
fi
if ! "$python" -c 'import sys; sys.exit(0 if sys.version_info < (3, 14) else 1)'; then
  echo "setup: warning: Python $("$python" -c 'import platform; print(platform.python_version())') is newer than the tested 3.11 to 3.13; the pinned wheels may not exist for it" >&2
fi
if [ ! -x "$venv/bin/python" ]; then
  "$python" -m venv "$venv"
fi
stamp="$venv/.installed-$(sha1sum "$req" requirements.txt setup.py package.xml | sha1sum | cut -c1-12)"  # package.xml: the version
if [ ! -f "$stamp" ]; then
  "$venv/bin/pip" install -q --upgrade pip
  "$venv/bin/pip" install -q -r "$req"
  "$venv/bin/pip" install -q --no-deps -e .
  touch "$stamp"
fi
