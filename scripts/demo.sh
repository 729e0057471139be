#!/usr/bin/env bash
# The main job on the embedded default, no download: render the default driving sequence (a
# town block driven twice), look at it, run the hybrid system on it (H+L: the sparse RGB-D
# tracker's pose, refined against the surfel map, fusion, sparse loops bending the map) fed by
# the shipped depth network (models/town-depth-96x320.onnx: metric depth from the colour image,
# trained by `hsdslam train-depth` on other rendered drives), and evaluate the trajectory and the
# map against the exact ground truth.
#   scripts/demo.sh [OUT_DIR]        (default out/demo)
# Set DEMO_SIZE (default 620x188) or DEMO_FRAMES to change the rendering.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-out/demo}
SIZE=${DEMO_SIZE:-620x188}
FRAMES=${DEMO_FRAMES:-0}

scripts/build.sh hsdslam
HSDSLAM=${BUILD_DIR:-build}/apps/hsdslam

echo "=== 1/4 render the default sequence (preset loop, $SIZE) into $OUT"
"$HSDSLAM" synth --preset loop --size "$SIZE" --frames "$FRAMES" --out "$OUT"

echo "=== 2/4 what it holds"
"$HSDSLAM" info "$OUT" --json "$OUT/info.json" --contact-sheet "$OUT/contact_sheet.png"

echo "=== 3/4 the hybrid system (H+L) on the town depth network's metric depth"
"$HSDSLAM" run "$OUT" --depth network --model models/town-depth-96x320.onnx --out "$OUT/run"

echo "=== 4/4 trajectory and surface accuracy against the ground truth"
"$HSDSLAM" eval --gt "$OUT/poses/00.txt" --est "$OUT/run/trajectory.kitti" \
  --json "$OUT/run/eval.json" --plot "$OUT/run/eval.png"
"$HSDSLAM" eval-surface --est "$OUT/run/map.ply" --ref "$OUT/sequences/00/surface.ply" \
  --max-dist 1 --json "$OUT/run/surface.json"

echo "done: see $OUT/contact_sheet.png, $OUT/run/eval.png, $OUT/run/render_birdseye.png and" \
  "$OUT/run/summary.json"
