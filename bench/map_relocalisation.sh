#!/usr/bin/env bash
# Saved maps and relocalisation on the default `loop` render (620x188, seed 1, 927 frames; the
# first lap ends at frame 461, the frame nearest the start after the car was 107 m away):
#   1. `sparse` on frames 0-460 with --save-map (the lap's loop closes at frame 460);
#   2. `sparse --first 461 --load-map --localize` on the second lap;
#   3. `sparse` on all 927 frames (the single run);
#   4. `run` (hybrid) on frames 0-460 with --save-map, then `hsdslam map --resave` and cmp;
#   5. `run --first 461 --load-map` continuing that map, and with --localize, beside the single
#      927-frame `run`: ATE of frames 461-926 in the map frame and the maps' surface accuracy.
# ATE "in the map frame" is without any alignment: the map's world is frame 0's camera, which is
# the ground truth's origin (poses/00.txt starts at the identity).
#   bench/map_relocalisation.sh [LOOP_RENDER] [WORK_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
SEQ=${1:-/tmp/shared_renders/loop}
WORK=${2:-out/bench_maps}
scripts/build.sh hsdslam
HSDSLAM=${BUILD_DIR:-build}/apps/hsdslam
mkdir -p "$WORK"
if [ ! -f "$SEQ/sequences/00/synth.json" ]; then
  "$HSDSLAM" synth --preset loop --size 620x188 --out "$SEQ"
fi

"$HSDSLAM" sparse "$SEQ" --depth gt --frames 461 --save-map "$WORK/map" --out "$WORK/lap1" \
  > "$WORK/lap1.log" 2>&1
"$HSDSLAM" sparse "$SEQ" --depth gt --first 461 --load-map "$WORK/map" --localize \
  --out "$WORK/lap2" > "$WORK/lap2.log" 2>&1
"$HSDSLAM" sparse "$SEQ" --depth gt --out "$WORK/single" > "$WORK/single.log" 2>&1

ate() {  # TRAJECTORY.tum FIRST_FRAME: unaligned ATE RMSE against poses/00.txt, and the pairs
  python3 - "$SEQ/poses/00.txt" "$SEQ/sequences/00/times.txt" "$1" "$2" <<'PY'
import math, sys
gt_file, times_file, est, first = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
index = {round(float(t), 6): i for i, t in enumerate(open(times_file).read().split())}
gt = [list(map(float, l.split())) for l in open(gt_file) if l.strip()]
se, n = 0.0, 0
for line in open(est):
    v = line.split()
    i = index.get(round(float(v[0]), 6)) if v else None
    if i is None or i < first:
        continue
    g = gt[i]
    se += sum((float(v[1 + k]) - g[3 + 4 * k]) ** 2 for k in range(3))
    n += 1
print(f"{math.sqrt(se / n):.4f} m over {n} frames")
PY
}
echo "lap 1 (map), frames 0-460:         $(ate "$WORK/lap1/trajectory.tum" 0)"
echo "lap 2 localised in the map:        $(ate "$WORK/lap2/trajectory.tum" 461)"
echo "single run, the same frames:       $(ate "$WORK/single/trajectory.tum" 461)"
python3 - "$WORK/lap2" <<'PY'
import csv, json, sys
rows = list(csv.DictReader(open(sys.argv[1] + "/frames.csv")))
first = next(k for k, r in enumerate(rows) if r["status"] == "relocalised")
s = json.load(open(sys.argv[1] + "/summary.json"))
print(f"lap 2: relocalised at its frame {first} (index {rows[first]['frame']}), "
      f"status {s['frame_status']}, keyframes {s['keyframes']}")
PY

"$HSDSLAM" run "$SEQ" --depth gt --frames 461 --no-render --save-map "$WORK/hmap" \
  --out "$WORK/hybrid_lap1" > "$WORK/hybrid_lap1.log" 2>&1
"$HSDSLAM" map "$WORK/hmap" --resave "$WORK/hmap_again"
cmp "$WORK/hmap/surfels.map" "$WORK/hmap_again/surfels.map" && echo "surfels.map: reloaded and saved again byte-identical"

"$HSDSLAM" run "$SEQ" --depth gt --first 461 --no-render --no-viewer --load-map "$WORK/hmap" \
  --out "$WORK/hybrid_lap2" > "$WORK/hybrid_lap2.log" 2>&1
"$HSDSLAM" run "$SEQ" --depth gt --first 461 --no-render --no-viewer --load-map "$WORK/hmap" \
  --localize --out "$WORK/hybrid_lap2_localize" > "$WORK/hybrid_lap2_localize.log" 2>&1
"$HSDSLAM" run "$SEQ" --depth gt --no-render --no-viewer --out "$WORK/hybrid_single" \
  > "$WORK/hybrid_single.log" 2>&1
echo "hybrid lap 2 continuing the map:   $(ate "$WORK/hybrid_lap2/trajectory.tum" 461)"
echo "hybrid lap 2 localised in the map: $(ate "$WORK/hybrid_lap2_localize/trajectory.tum" 461)"
echo "hybrid single run, same frames:    $(ate "$WORK/hybrid_single/trajectory.tum" 461)"
for r in hybrid_lap1 hybrid_lap2 hybrid_single; do
  "$HSDSLAM" eval-surface --est "$WORK/$r/map.ply" --ref "$SEQ/sequences/00/surface.ply" \
    --max-dist 1 --json "$WORK/$r/surface.json" > /dev/null
  python3 -c "import json,sys; f=json.load(open(sys.argv[1])); print(sys.argv[2], 'accuracy mean', round(f['accuracy']['mean'], 3), 'm')" \
    "$WORK/$r/surface.json" "$r"
done
