#!/usr/bin/env bash
# Depth accuracy of the shipped town network beside the rendered `predicted` channel and the two
# indoor models of ../shared/models, on one sequence with depth ground truth (a render, or KITTI
# raw with --gt). Each source writes its depth with `hsdslam depth`, then `hsdslam eval-depth
# --cap 80` scores it as written (metric) and with per-image median scaling; prints a Markdown table.
#   bench/depth_networks.sh SEQ [WORK_DIR] [--gt GT_DIR]
# MODEL (env) overrides the town network (default models/town-depth-96x320.onnx); INDOOR (env, a
# folder) holds fastdepth-nyu.onnx and pydnetpp-matterport.onnx (default ../shared/models; "none"
# leaves them out).
set -euo pipefail
cd "$(dirname "$0")/.."
SEQ=${1:?usage: bench/depth_networks.sh SEQ [WORK_DIR] [--gt GT_DIR]}
WORK=${2:-out/bench_depth}
shift $(($# < 2 ? $# : 2))
GT=""
while [ $# -gt 0 ]; do
  case $1 in
    --gt) GT=$2; shift 2 ;;
    *) echo "unknown option $1" >&2; exit 2 ;;
  esac
done
MODEL=${MODEL:-models/town-depth-96x320.onnx}
INDOOR=${INDOOR:-../shared/models}
HSDSLAM=${HSDSLAM:-${BUILD_DIR:-build}/apps/hsdslam}
[ -n "$GT" ] || GT=$SEQ/depth
[ -d "$GT" ] || GT=$SEQ/sequences/00/depth
[ -d "$GT" ] || { echo "no ground-truth depth folder for $SEQ (give --gt)" >&2; exit 2; }
mkdir -p "$WORK"

row() {  # NAME SCALE_LABEL DEPTH_ARGS...
  local name=$1 label=$2
  shift 2
  local dir="$WORK/$name"
  if [ ! -f "$dir/.done" ]; then
    rm -rf "$dir"
    "$HSDSLAM" depth "$SEQ" "$@" --no-preview --out "$dir" > "$WORK/$name.log" 2>&1
    touch "$dir/.done"
  fi
  for median in "" --median-scaling; do
    if ! "$HSDSLAM" eval-depth --pred "$dir" --gt "$GT" --cap 80 $median \
      --json "$dir/eval$median.json" > "$dir/eval$median.log" 2>&1; then
      echo "| $name | $label${median:+, median-scaled} | $(tail -n1 "$dir/eval$median.log") | | | | | | |"
      continue
    fi
    python3 - "$dir/eval$median.json" "$name" "$label${median:+, median-scaled}" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))
print(f"| {sys.argv[2]} | {sys.argv[3]} | {m['abs_rel']:.4f} | {m['sq_rel']:.3f} | {m['rmse']:.3f} | "
      f"{m['rmse_log']:.4f} | {m['a1']:.4f} | {m['a2']:.4f} | {m['images']} |")
PY
  done
}

echo "| source | scale | AbsRel | SqRel | RMSE m | RMSE log | a1 | a2 | images |"
echo "|---|---|---|---|---|---|---|---|---|"
row town-none "own metric output" --depth network --model "$MODEL" --scale none
row town-ground "ground plane" --depth network --model "$MODEL" --scale ground
if [ -d "$SEQ/sequences/00/predicted_depth" ] || [ -d "$SEQ/predicted_depth" ]; then
  row predicted-none "as rendered" --depth predicted --scale none
  row predicted-ground "ground plane" --depth predicted --scale ground
fi
[ "$INDOOR" = none ] && exit 0
for net in fastdepth-nyu pydnetpp-matterport; do
  [ -f "$INDOOR/$net.onnx" ] || { echo "| $net | missing: $INDOOR/$net.onnx | | | | | | | |"; continue; }
  row "$net-ground" "ground plane" --depth network --model "$INDOOR/$net.onnx" --scale ground
done
