#!/usr/bin/env bash
# Accuracy of `hsdslam sparse` over several renders of the loop (issue 16): one run of one render
# does not rank two schedules (docs/BENCHMARKS.md, "Fewer keyframes, smaller windows"), so a
# variant is judged by the spread over seeds. Each seed is rendered once (620x188, no LiDAR) with
# its file depth (`predicted --scale ground`), then every variant runs on every seed.
#   bench/sparse_seeds.sh WORK_DIR SEEDS VARIANT...
#     SEEDS: e.g. "1 2 3 4"; VARIANT: NAME=ARGS (split on spaces), e.g. default= or
#     win20=--config win20.json with win20.json = {"sparse":{"mapping":{"ba":{"max_keyframes":20}}}}
# Prints one line per variant and seed, then per variant the median and mean of ATE and t_rel.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -lt 3 ]; then
  sed -n 2,8p "$0"
  exit 2
fi
WORK=$1
SEEDS=$2
shift 2
scripts/build.sh hsdslam
HSDSLAM=$(pwd)/${BUILD_DIR:-build}/apps/hsdslam
mkdir -p "$WORK"
for seed in $SEEDS; do
  render=$WORK/loop$seed
  [ -f "$render/poses/00.txt" ] ||
    "$HSDSLAM" synth --preset loop --seed "$seed" --size 620x188 --no-lidar --out "$render"
  [ -f "$WORK/depth$seed/000000.png" ] ||
    "$HSDSLAM" depth "$render" --depth predicted --scale ground --no-preview --out "$WORK/depth$seed"
done

: > "$WORK/results.txt"
for variant in "$@"; do
  name=${variant%%=*}
  args=${variant#*=}
  for seed in $SEEDS; do
    out=$WORK/$name/seed$seed
    mkdir -p "$WORK/$name"
    # shellcheck disable=SC2086
    "$HSDSLAM" sparse "$WORK/loop$seed" --depth file --depth-dir "$WORK/depth$seed" --out "$out" \
      --no-viewer $args > "$out.log" 2>&1 || { echo "$name seed $seed failed: $out.log"; exit 1; }
    python3 - "$out/summary.json" "$name" "$seed" >> "$WORK/results.txt" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
lm = s["local_mapping"]
print(sys.argv[2], sys.argv[3], s["ate_se3_rmse_m"], s["t_rel_percent"], s["keyframes"],
      lm["ba_ms"] / 1e3, s["loop_closing"]["loops"])
PY
    tail -1 "$WORK/results.txt"
  done
done
python3 - "$WORK/results.txt" <<'PY'
import statistics, sys
rows = {}
for line in open(sys.argv[1]):
    name, seed, ate, trel, kf, ba, loops = line.split()
    rows.setdefault(name, []).append((float(ate), float(trel), float(ba)))
for name, r in rows.items():
    ate, trel, ba = zip(*r)
    print(f"{name}: {len(r)} seeds, ATE median {statistics.median(ate):.3f} m, mean "
          f"{statistics.mean(ate):.3f} m; t_rel median {statistics.median(trel):.3f} %, mean "
          f"{statistics.mean(trel):.3f} %; local BA {statistics.mean(ba):.1f} s per run")
PY
