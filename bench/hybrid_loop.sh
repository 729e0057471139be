#!/usr/bin/env bash
# Hybrid-system benchmark: renders the `loop` preset at 620x188 (no LiDAR, no shadows), runs
# `hsdslam run` on the shipped town network's depth (models/town-depth-96x320.onnx, metric), on
# exact and on network-like depth (ground-plane scale) with loops + deformation,
# loops without deformation, and no loops, and prints per run the hybrid and sparse-only ATE
# (SE3), the loops as the dense side handled them, the surface accuracy of map.ply against the
# rendered surface (`hsdslam eval-surface --max-dist 1`) and the median time per stage.
#   bench/hybrid_loop.sh [WORK_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-out/bench_hybrid}
scripts/build.sh hsdslam
HSDSLAM=${BUILD_DIR:-build}/apps/hsdslam

if [ ! -f "$WORK/loop/sequences/00/synth.json" ]; then
  "$HSDSLAM" synth --preset loop --size 620x188 --no-lidar --no-shadows --out "$WORK/loop"
fi

run() {  # NAME ARGS...
  local name=$1
  shift
  "$HSDSLAM" run "$WORK/loop" "$@" --no-render --out "$WORK/run_$name" > "$WORK/run_$name.log" 2>&1
  "$HSDSLAM" eval-surface --est "$WORK/run_$name/map.ply" --ref "$WORK/loop/sequences/00/surface.ply" \
    --max-dist 1.0 --json "$WORK/run_$name/surface.json" > /dev/null
  python3 - "$WORK/run_$name" "$name" <<'PY'
import json, sys
d, name = sys.argv[1], sys.argv[2]
s = json.load(open(d + "/summary.json"))
f = json.load(open(d + "/surface.json"))
loops = "; ".join(f"{l['stage']} at {l['frame']}: {l['outcome']} ({l['constraints']} constraints, "
                  f"{l['nodes']} nodes, {l['mean_error_before_m']:.3f} -> {l['mean_error_after_m']:.3f} m, "
                  f"{l['ms']:.0f} ms)" for l in s["loops"]) or "none"
m = s["median_ms"]
print(f"{name}: ATE hybrid {s['ate_se3_rmse_m']:.3f} m, sparse {s['sparse_ate_se3_rmse_m']:.3f} m; "
      f"surface mean {f['accuracy']['mean']:.3f} m, median {f['accuracy']['median']:.3f} m; "
      f"poses {s['pose_source']}; median ms: sparse {m['sparse']:.1f}, dense {m['dense']:.1f}, "
      f"total {m['total']:.1f}; loops: {loops}")
PY
}

run net --depth network --model models/town-depth-96x320.onnx
run net_noloops --depth network --model models/town-depth-96x320.onnx --no-loops
run gt --depth gt
run gt_nodeform --depth gt --no-deform
run gt_noloops --depth gt --no-loops
run pred --depth predicted --scale ground
run pred_noloops --depth predicted --scale ground --no-loops
