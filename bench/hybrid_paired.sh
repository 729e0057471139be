#!/usr/bin/env bash
# Whole-process speed of `hsdslam run` on the README's main job (H+L, the shipped town network's
# depth, the default loop render) for two binaries in alternating runs: a baseline binary and
# this checkout's build, e.g. before and after a change (issues 12 and 16).
#   bench/hybrid_paired.sh BASE_BINARY [PAIRS] [WORK_DIR]   (default 2 pairs, out/bench_hybrid_paired)
# env: DEMO_DIR (an existing `hsdslam synth --preset loop --size 620x188` render; else rendered),
#      RUN_ARGS (the depth arguments; default the main job's network and model).
# Prints one line per run (wall s, CPU s, peak MB from /usr/bin/time; ATE and latency from
# summary.json; mean dense tracking ms per frame from frames.csv) and whether both binaries wrote
# the same trajectory.tum and map.ply.
set -euo pipefail
cd "$(dirname "$0")/.."
BASE=$(realpath "${1:?usage: bench/hybrid_paired.sh BASE_BINARY [PAIRS] [WORK_DIR]}")
PAIRS=${2:-2}
WORK=${3:-out/bench_hybrid_paired}
scripts/build.sh hsdslam
NEW=$(pwd)/${BUILD_DIR:-build}/apps/hsdslam
DEMO=${DEMO_DIR:-$WORK/demo}
ARGS=${RUN_ARGS:---depth network --model models/town-depth-96x320.onnx}
mkdir -p "$WORK"
[ -f "$DEMO/poses/00.txt" ] || "$NEW" synth --preset loop --size 620x188 --out "$DEMO"

one() {  # one NAME BINARY: a whole run, then its line
  local out=$WORK/$1
  # shellcheck disable=SC2086
  /usr/bin/time -f "%e %U %S %M" -o "$out.time" "$2" run "$DEMO" $ARGS --no-viewer --no-render \
    --out "$out" > "$out.log" 2>&1
  python3 - "$out" "$1" <<'PY'
import csv, json, sys
out, name = sys.argv[1], sys.argv[2]
wall, user, system, peak_kb = open(out + ".time").read().split()[-4:]
s = json.load(open(out + "/summary.json"))
rows = list(csv.DictReader(open(out + "/frames.csv")))
track = sum(float(r["dense_tracking_ms"] or 0) for r in rows) / max(1, len(rows))
lat = s["latency"]
print(f"{name}: wall {float(wall):.1f} s, CPU {float(user) + float(system):.1f} s, "
      f"peak {int(peak_kb) // 1024} MB, ATE {s['ate_se3_rmse_m']:.4f} m, latency median / p99 / "
      f"slowest {lat['median_ms']:.1f} / {lat['p99_ms']:.0f} / {lat['max_ms']:.0f} ms, "
      f"dense tracking {track:.1f} ms per frame")
PY
}

for p in $(seq 1 "$PAIRS"); do
  one "base-$p" "$BASE"
  one "new-$p" "$NEW"
done
for f in trajectory.tum map.ply; do
  if cmp -s "$WORK/base-1/$f" "$WORK/new-1/$f"; then echo "$f: identical"; else echo "$f: differs"; fi
done
