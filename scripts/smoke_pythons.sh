#!/usr/bin/env bash
# Smoke run on other interpreters: set-up (pinned requirements), `design`, a short lockstep demo,
# on each of Python 3.12 (Ubuntu 24.04's, ROS 2 Jazzy's) and 3.13. scripts/test.sh runs it with SMOKE_STRICT=1.
#   ./scripts/smoke_pythons.sh [3.12 3.13]     SMOKE_STRICT=1: a missing interpreter fails the run
# Each interpreter gets a venv of its own (.venv-smoke-3.12, ...); pip's cache keeps re-runs fast.
set -uo pipefail
cd "$(dirname "$0")/.."
. scripts/env.sh
versions=("$@")
[ ${#versions[@]} -gt 0 ] || versions=(3.12 3.13)
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT

find_python() {  # $1 = 3.12: python3.12 on PATH, else the newest pyenv build of it
  local v="$1" p
  if p="$(command -v "python$v")" && "$p" -c 'import sys' 2>/dev/null; then echo "$p"; return 0; fi
  for p in $(ls -d "${PYENV_ROOT:-$HOME/.pyenv}/versions/$v".* 2>/dev/null | sort -V -r); do
    if [ -x "$p/bin/python" ]; then echo "$p/bin/python"; return 0; fi
  done
  return 1
}

missing=0
smoke_one() {  # $1 = version, $2 = interpreter: set-up, design, demo; one line per step on stdout
  local v="$1" py="$2" venv=".venv-smoke-$1"
  step() {  # $1 = name, then the command
    local name="$1" start=$SECONDS; shift
    if "$@" >"$out/$v-$name.log" 2>&1; then
      echo "smoke: Python $v: $name ok ($((SECONDS - start)) s)"
    else
      echo "smoke: Python $v: $name FAILED; last lines:"
      tail -n 15 "$out/$v-$name.log"
      return 1
    fi
  }
  echo "smoke: Python $v: $("$py" -c 'import platform; print(platform.python_version())') at $py"
  step setup env PYTHON="$py" VENV="$venv" ./scripts/setup.sh requirements.txt \
    && step design "$venv/bin/altitude-lqg" design --no-figures --out "$out/design-$v" \
    && step demo "$venv/bin/altitude-lqg" demo --short --lockstep --out "$out/demo-$v"
}
# the interpreters side by side (each its own venv, ROS domain and output), their lines printed in order
pids=()
ran=()
for i in "${!versions[@]}"; do
  v="${versions[$i]}"
  if ! py="$(find_python "$v")"; then
    echo "smoke: ########## Python $v NOT FOUND: not tested (install it, e.g. 'pyenv install $v') ##########" >&2
    missing=1
    continue
  fi
  ROS_DOMAIN_ID=$(( (ROS_DOMAIN_ID + 50 + i) % 100 )) smoke_one "$v" "$py" >"$out/$v.out" 2>&1 &
  pids+=($!)
  ran+=("$v")
done
failed=0
for i in "${!pids[@]}"; do
  wait "${pids[$i]}" || failed=1
  cat "$out/${ran[$i]}.out"
done
if [ "$failed" = 1 ]; then
  echo "smoke: FAILED on at least one interpreter" >&2
  exit 1
fi
if [ "$missing" = 1 ] && [ "${SMOKE_STRICT:-0}" = 1 ]; then
  exit 1
fi
echo "smoke: done (${versions[*]})"
