#!/usr/bin/env bash
# Builds hsdslam (warnings are errors) and runs every test with CTest.
#   scripts/test.sh                 Release build in build/
#   SANITIZE=1 scripts/test.sh      AddressSanitizer + UBSan build in build-asan/
#   SANITIZE=thread scripts/test.sh ThreadSanitizer build in build-tsan/ of the test programs that
#                                   start threads only, running only their threaded tests
# Tests that need the real data in ../shared skip with a message when it is absent.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${SANITIZE:-0}" = "1" ]; then
  export BUILD_DIR=${BUILD_DIR:-build-asan}
  export CMAKE_ARGS="-DHSDSLAM_WERROR=ON -DHSDSLAM_SANITIZE=ON -DHSDSLAM_BUILD_BENCHMARKS=OFF ${CMAKE_ARGS:-}"
  export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=0:halt_on_error=1}
  export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
elif [ "${SANITIZE:-0}" = "thread" ]; then
  export BUILD_DIR=${BUILD_DIR:-build-tsan}
  export CMAKE_ARGS="-DHSDSLAM_WERROR=ON -DHSDSLAM_TSAN=ON -DHSDSLAM_BUILD_BENCHMARKS=OFF ${CMAKE_ARGS:-}"
  # TBB is not built with TSan, so the joins of its worker threads are invisible to it and every
  # parallel_for would be reported. On one CPU, TBB (so Embree and OpenCV) starts no workers;
  # our own threads (local mapping, loop closing) still interleave, which is what TSan checks.
  # scripts/tsan.supp names what the other uninstrumented libraries report.
  LAUNCH="taskset -c 0"
  export OMP_NUM_THREADS=1  # likewise for OpenMP (libgomp) inside CHOLMOD, under Ceres
  export TSAN_OPTIONS=${TSAN_OPTIONS:-halt_on_error=1:second_deadlock_stack=1:history_size=4:suppressions=$PWD/scripts/tsan.supp}
  TARGETS=${TARGETS:-sparse_tests pipeline_tests}
  # Local mapping and loop closing run on their own threads in these suites.
  CTEST_ARGS=${CTEST_ARGS:--R ^(SparseSlam|LoopClosing|HybridSlam|SequenceRunner)\\.}
else
  export BUILD_DIR=${BUILD_DIR:-build}
  export CMAKE_ARGS="-DHSDSLAM_WERROR=ON ${CMAKE_ARGS:-}"
fi
# shellcheck disable=SC2086
scripts/build.sh ${TARGETS:-}
# shellcheck disable=SC2086
${LAUNCH:-} ctest --test-dir "$BUILD_DIR" --output-on-failure -j "${JOBS:-2}" ${CTEST_ARGS:-}
