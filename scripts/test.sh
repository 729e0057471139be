#!/usr/bin/env bash
# Builds hsdslam (warnings are errors) and runs every test with CTest.
#   scripts/test.sh                 Release build in build/
#   SANITIZE=1 scripts/test.sh      AddressSanitizer + UBSan build in build-asan/
# Tests that need the real data in ../shared skip with a message when it is absent.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${SANITIZE:-0}" = "1" ]; then
  export BUILD_DIR=${BUILD_DIR:-build-asan}
  export CMAKE_ARGS="-DHSDSLAM_WERROR=ON -DHSDSLAM_SANITIZE=ON -DHSDSLAM_BUILD_BENCHMARKS=OFF ${CMAKE_ARGS:-}"
  export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=0:halt_on_error=1}
  export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
else
  export BUILD_DIR=${BUILD_DIR:-build}
  export CMAKE_ARGS="-DHSDSLAM_WERROR=ON ${CMAKE_ARGS:-}"
fi
scripts/build.sh
ctest --test-dir "$BUILD_DIR" --output-on-failure -j "${JOBS:-2}" ${CTEST_ARGS:-}
