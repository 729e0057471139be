#!/usr/bin/env bash
# Configures (once) and builds the project in build/ (or $BUILD_DIR). Builds are serialised by a
# lock so that parallel sessions on this 2-core machine never run two compilers at once.
#   scripts/build.sh [target ...]
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD_DIR=${BUILD_DIR:-build}
JOBS=${JOBS:-2}
exec 9>/tmp/hsdslam-build.lock
flock 9
if [ ! -f "$BUILD_DIR/CMakeCache.txt" ]; then
  cmake -S . -B "$BUILD_DIR" -G Ninja -DCMAKE_BUILD_TYPE=${BUILD_TYPE:-Release} ${CMAKE_ARGS:-}
elif [ -n "${CMAKE_ARGS:-}" ]; then
  cmake -S . -B "$BUILD_DIR" ${CMAKE_ARGS} >/dev/null
fi
if [ $# -gt 0 ]; then
  targets=()
  for t in "$@"; do targets+=(--target "$t"); done
  cmake --build "$BUILD_DIR" -j "$JOBS" "${targets[@]}"
else
  cmake --build "$BUILD_DIR" -j "$JOBS"
fi
