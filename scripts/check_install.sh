#!/usr/bin/env bash
# Installs the Release build (build/) into build-install/, builds examples/ against the installed
# package as another project would, and runs the example on a short rendered drive.
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD_DIR=${BUILD_DIR:-build}
rm -rf build-install build-example
cmake --install "$BUILD_DIR" --prefix "$PWD/build-install" > /dev/null
exec 9>/tmp/hsdslam-build.lock
flock 9
cmake -S examples -B build-example -G Ninja -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_PREFIX_PATH="$PWD/build-install" > /dev/null
cmake --build build-example -j "${JOBS:-2}"
flock -u 9
"$BUILD_DIR/apps/hsdslam" synth --preset short --frames 15 --size 320x96 --no-lidar \
  --out build-example/seq > /dev/null 2>&1
build-example/hybrid_on_sequence build-example/seq build-example/out gt
test -s build-example/out/trajectory.tum && test -s build-example/out/summary.json
echo "installed package: example built and ran"
