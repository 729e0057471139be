#!/usr/bin/env bash
# End-to-end benchmark of the sparse tracker at KITTI size: renders a `street` drive at 1241x376
# (no LiDAR), then runs `hsdslam sparse` with 2000 features on exact and on network-like depth
# (ground-plane scale), and prints accuracy and the tracking rate from summary.json.
#   bench/sparse_end_to_end.sh [FRAMES] [WORK_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
FRAMES=${1:-150}
WORK=${2:-out/bench_sparse}
scripts/build.sh hsdslam
HSDSLAM=${BUILD_DIR:-build}/apps/hsdslam

"$HSDSLAM" synth --preset street --frames "$FRAMES" --size 1241x376 --no-lidar --out "$WORK/seq"
for mode in "gt" "predicted --scale ground"; do
  name=${mode%% *}
  # shellcheck disable=SC2086
  "$HSDSLAM" sparse "$WORK/seq" --depth $mode --features 2000 --out "$WORK/$name"
  "$HSDSLAM" eval --gt "$WORK/seq/poses/00.txt" --est "$WORK/$name/trajectory.kitti" \
    --json "$WORK/$name/eval.json" > "$WORK/$name/eval.txt"
  python3 - "$WORK/$name" "$mode" <<'PY'
import json, sys
d = sys.argv[1]
s = json.load(open(d + "/summary.json"))
e = json.load(open(d + "/eval.json"))
fps = s.get("tracking_fps", s.get("fps"))
t_rel = e["kitti"]["t_rel"]
print(f"depth {sys.argv[2]}: tracking {fps:.1f} frames/s, ATE {e['ate']['rmse']:.3f} m, "
      f"t_rel {t_rel if t_rel is None else round(t_rel, 3)} %")
PY
done
