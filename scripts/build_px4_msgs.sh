#!/usr/bin/env bash
# Build the px4_msgs test subset (test/px4_msgs) into .venv/px4_msgs with plain cmake and the ROS wheels.
#
# px4_msgs is not on PyPI and rclpy needs generated classes plus C type support for every message
# it publishes or subscribes, so the bridge tests build the subset here (docs/px4.md). Idempotent: a
# stamp holding the hash of the definitions and of this script skips the build when nothing changed.
# Needs cmake, g++ and the interpreter's Python headers (installed with apt-get when root and missing)
# and the wheels pinned in requirements-test.txt (installed into .venv when missing).
set -euo pipefail
cd "$(dirname "$0")/.."
venv="$PWD/.venv"
src="$PWD/test/px4_msgs"
prefix="$venv/px4_msgs"
build="$venv/px4_msgs_build"
py="$venv/bin/python"
[ -x "$py" ] || { echo "build_px4_msgs: no .venv; run ./scripts/setup.sh requirements-test.txt first" >&2; exit 2; }

hash="$( { (cd "$src" && find . -type f | LC_ALL=C sort | xargs sha1sum); sha1sum <scripts/build_px4_msgs.sh; } | sha1sum | cut -c1-12)"
stamp="$prefix/.built-$hash"
if [ -f "$stamp" ]; then
  exit 0
fi

# -- system tools ---------------------------------------------------------------------------------
py_include="$("$py" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
missing=()
command -v cmake >/dev/null || missing+=(cmake)
command -v g++ >/dev/null || missing+=(g++)
command -v make >/dev/null || missing+=(make)
[ -f "$py_include/Python.h" ] || missing+=(python3-dev)
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "build_px4_msgs: installing ${missing[*]} with apt-get" >&2
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}") >/dev/null
  else
    echo "build_px4_msgs: missing ${missing[*]} (install them, e.g. apt-get install ${missing[*]})" >&2
    exit 2
  fi
fi
if [ ! -f "$py_include/Python.h" ]; then
  # Debian's python3-dev holds the headers of Debian's interpreter; a venv on another build needs its own
  echo "build_px4_msgs: no Python.h in $py_include (headers of $("$py" -c 'import sys; print(sys.executable)'))" >&2
  exit 2
fi

# -- ROS build wheels (pinned in requirements-test.txt) -----------------------------------------------
if [ ! -d "$venv/share/rosidl_default_generators" ] || [ ! -d "$venv/share/ament_cmake_ros" ] || [ ! -d "$venv/share/ament_cmake_core" ]; then
  mapfile -t wheels < <(grep -E '^(ros-jazzy-(ament-|rosidl-core-generators|rosidl-default-generators|python-cmake-module)|catkin-pkg)' \
    requirements-test.txt)
  "$venv/bin/pip" install -q "${wheels[@]}"
fi

# The wheels were built in a manylinux container: their exported CMake targets name that container's
# Python and numpy include directories; point them at this interpreter's (idempotent).
np_include="$("$py" -c 'import numpy; print(numpy.get_include())')"
{ grep -rlE '/opt/python/cp3' "$venv/share" --include='*Export.cmake' 2>/dev/null || true; } | while read -r f; do
  sed -E -i \
    -e "s#/opt/python/cp3[0-9]+-cp3[0-9]+/lib/python3\.[0-9]+/site-packages/numpy/_core/include#$np_include#g" \
    -e "s#/opt/python/cp3[0-9]+-cp3[0-9]+/include/python3\.[0-9]+#$py_include#g" "$f"
done

# -- build ----------------------------------------------------------------------------------------
rm -rf "$build" "$prefix"
export AMENT_PREFIX_PATH="$venv"
export CMAKE_PREFIX_PATH="$venv"
export PATH="$venv/bin:$PATH"
t0=$(date +%s)
cmake -S "$src" -B "$build" -DCMAKE_INSTALL_PREFIX="$prefix" -DCMAKE_BUILD_TYPE=Release -DBUILD_TESTING=OFF \
  -DPython3_EXECUTABLE="$py" -DPython3_FIND_STRATEGY=LOCATION >"$build.log" 2>&1 \
  || { tail -30 "$build.log" >&2; echo "build_px4_msgs: cmake configure failed (log: $build.log)" >&2; exit 1; }
cmake --build "$build" -j"$(nproc)" >>"$build.log" 2>&1 \
  || { tail -30 "$build.log" >&2; echo "build_px4_msgs: build failed (log: $build.log)" >&2; exit 1; }
cmake --install "$build" >>"$build.log" 2>&1 \
  || { tail -30 "$build.log" >&2; echo "build_px4_msgs: install failed (log: $build.log)" >&2; exit 1; }
touch "$stamp"
echo "build_px4_msgs: built $(find "$src/msg" -name '*.msg' | wc -l) messages into $prefix in $(($(date +%s) - t0)) s" >&2
