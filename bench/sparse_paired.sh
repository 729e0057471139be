#!/usr/bin/env bash
# Whole-process speed of `hsdslam sparse` on the default render with file depth, against ORB-SLAM3
# RGB-D on the same frames and the same depth files when its peer build is there (issue 16).
# Alternating pairs, wall / CPU / peak memory from /usr/bin/time, accuracy from `hsdslam eval`.
#   bench/sparse_paired.sh [PAIRS] [WORK_DIR]        (default 3 pairs, out/bench_paired)
# env: PEER_DIR (ORB-SLAM3 peer build, see ../shared/peers/orbslam3/README.md; optional),
#      DEMO_DIR (an existing `hsdslam synth --preset loop --size 620x188` render; else rendered),
#      SPARSE_ARGS (extra options for hsdslam sparse, e.g. "--ba-lag 10").
set -euo pipefail
cd "$(dirname "$0")/.."
PAIRS=${1:-3}
WORK=${2:-out/bench_paired}
scripts/build.sh hsdslam
HSDSLAM=$(pwd)/${BUILD_DIR:-build}/apps/hsdslam
DEMO=${DEMO_DIR:-$WORK/demo}
mkdir -p "$WORK"
[ -f "$DEMO/poses/00.txt" ] || "$HSDSLAM" synth --preset loop --size 620x188 --out "$DEMO"
# The depth files both systems read: the predicted channel with our ground-plane scale.
[ -f "$WORK/depth/000000.png" ] ||
  "$HSDSLAM" depth "$DEMO" --depth predicted --scale ground --no-preview --out "$WORK/depth"

timed() {  # timed NAME COMMAND...: one line "NAME wall_s cpu_s peak_kb"
  local name=$1; shift
  /usr/bin/time -f "%e %U %S %M" -o "$WORK/$name.time" "$@" > "$WORK/$name.log" 2>&1
  echo "$name $(tail -1 "$WORK/$name.time")" >> "$WORK/runs.txt"
}

: > "$WORK/runs.txt"
for p in $(seq 1 "$PAIRS"); do
  # shellcheck disable=SC2086
  timed "hsdslam_$p" "$HSDSLAM" sparse "$DEMO" --depth file --depth-dir "$WORK/depth" \
    --out "$WORK/hsdslam_$p" ${SPARSE_ARGS:-}
  if [ -n "${PEER_DIR:-}" ] && [ -x "$PEER_DIR/runner/build/rgbd_runner" ]; then
    timed "orbslam3_$p" env PEER_DIR="$PEER_DIR" SHARED="$(cd .. && pwd)/shared" DEMO_DIR="$DEMO" \
      REALTIME=0 TAG="_$p" bash ../shared/peers/orbslam3/run.sh drive_predground
  fi
done
"$HSDSLAM" eval --gt "$DEMO/poses/00.txt" --est "$WORK/hsdslam_1/trajectory.kitti" \
  --json "$WORK/hsdslam_eval.json" > /dev/null
python3 - "$WORK" <<'PY'
import json, statistics, sys
work = sys.argv[1]
runs = {}
for line in open(work + "/runs.txt"):
    name, wall, user, system, kb = line.split()
    runs.setdefault(name.rsplit("_", 1)[0], []).append(
        (float(wall), float(user) + float(system), int(kb)))
for name, r in runs.items():
    print(f"{name}: {len(r)} runs, median wall {statistics.median(x[0] for x in r):.1f} s, "
          f"CPU {statistics.median(x[1] for x in r):.1f} s, peak {max(x[2] for x in r) / 1024:.0f} MB")
e = json.load(open(work + "/hsdslam_eval.json"))
s = json.load(open(work + "/hsdslam_1/summary.json"))
print(f"hsdslam: ATE {e['ate']['rmse']:.3f} m, t_rel {e['kitti']['t_rel']:.3f} %, "
      f"{s['frames']} frames, {s['keyframes']} keyframes")
if "orbslam3" in runs:
    h, o = runs["hsdslam"], runs["orbslam3"]
    print(f"ratio hsdslam / ORB-SLAM3: wall {statistics.median(x[0] for x in h) / statistics.median(x[0] for x in o):.2f}, "
          f"CPU {statistics.median(x[1] for x in h) / statistics.median(x[1] for x in o):.2f}")
PY
