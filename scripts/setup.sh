#!/usr/bin/env bash
# Create .venv with the pinned dependencies and this package (editable). Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
req="${1:-requirements.txt}"
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
stamp=".venv/.installed-$(sha1sum "$req" requirements.txt setup.py | sha1sum | cut -c1-12)"
if [ ! -f "$stamp" ]; then
  .venv/bin/pip install -q --upgrade pip
  .venv/bin/pip install -q -r "$req"
  .venv/bin/pip install -q --no-deps -e .
  touch "$stamp"
fi
