#!/usr/bin/env bash
# Loop-closing benchmark: renders the `loop`, `figure8` and `street` presets at 620x188 (no LiDAR,
# no shadows), runs `hsdslam sparse` on exact depth with and without loop closing (and `loop` on
# network-like depth with ground-plane scale), and prints per run: the accepted loops (frame,
# matched frame, correction, detection / correction / global-BA time) and ATE (SE3 and Sim3
# alignment) and t_rel from `hsdslam eval`.
#   bench/loop_closing.sh [WORK_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-out/bench_loops}
scripts/build.sh hsdslam
HSDSLAM=${BUILD_DIR:-build}/apps/hsdslam

for preset in loop figure8 street; do
  if [ ! -f "$WORK/$preset/sequences/00/synth.json" ]; then
    "$HSDSLAM" synth --preset "$preset" --size 620x188 --no-lidar --no-shadows --out "$WORK/$preset"
  fi
done

run() {  # NAME SEQUENCE ARGS...
  local name=$1 seq=$2
  shift 2
  "$HSDSLAM" sparse "$WORK/$seq" "$@" --out "$WORK/run_$name" > "$WORK/run_$name.log" 2>&1
  for align in se3 sim3; do
    "$HSDSLAM" eval --gt "$WORK/$seq/poses/00.txt" --est "$WORK/run_$name/trajectory.kitti" \
      --align "$align" --json "$WORK/run_$name/eval_$align.json" > /dev/null
  done
  python3 - "$WORK/run_$name" "$name" <<'PY'
import json, sys
d, name = sys.argv[1], sys.argv[2]
s = json.load(open(d + "/summary.json"))
se3 = json.load(open(d + "/eval_se3.json"))
sim3 = json.load(open(d + "/eval_sim3.json"))
lc = s["loop_closing"]
t_rel = se3["kitti"]["t_rel"]
print(f"{name}: ATE se3 {se3['ate']['rmse']:.3f} m, sim3 {sim3['ate']['rmse']:.3f} m "
      f"(scale {sim3['align']['scale']:.4f}), t_rel {t_rel if t_rel is None else round(t_rel, 3)} %, "
      f"{lc['loops']} loops, detection {lc['detect_ms_mean']:.1f} ms/keyframe, "
      f"{lc['rejected_implausible']} implausible")
for l in lc["accepted"]:
    print(f"  loop at frame {l['frame']} -> frame {l['matched_frame']}: {l['correction_m']:.3f} m "
          f"{l['correction_deg']:.2f} deg, {l['matches']} matches, detect {l['detect_ms']:.1f} ms, "
          f"correct {l['correct_ms']:.1f} ms, global BA {l['global_ba_ms']:.0f} ms "
          f"(merged {l['global_ba_merged']})")
PY
}

run loop loop --depth gt
run loop_no_loops loop --depth gt --no-loops
run loop_predicted loop --depth predicted --scale ground
run figure8 figure8 --depth gt
run figure8_no_loops figure8 --depth gt --no-loops
run street street --depth gt
