#!/usr/bin/env bash
# The main job behind `make demo`, as far as the verified crates go today (see README, "What `make demo` shows").
# It scores the public TUM trajectories of the shared data with af-eval (evo's ATE/RPE definitions) and prints one
# table; the fleet replay (simulate -> agents -> server -> per-robot ATE) replaces it as the other crates join
# the workspace.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${CARGO_TARGET_DIR:-$PWD/target}/release
traj="${AF_DATA:-../shared/data}/trajectories"
if [ ! -d "$traj" ]; then
  echo "error: $traj not found; set AF_DATA to the shared data folder (default ../shared/data)" >&2
  exit 1
fi
printf '%-34s %-6s %12s %12s %12s %8s\n' estimate align "ATE rmse" "ATE max" "RPE rmse" pairs
row() { # gt est align
  local a r
  a=$("$bin/af-eval" ate --gt "$traj/$1" --est "$traj/$2" --align "$3")
  r=$("$bin/af-eval" rpe --gt "$traj/$1" --est "$traj/$2" --align "$3")
  printf '%-34s %-6s %12s %12s %12s %8s\n' "$2" "$3" \
    "$(sed -E 's/.*rmse=([0-9.]+).*/\1/' <<<"$a")" "$(sed -E 's/.*max=([0-9.]+).*/\1/' <<<"$a")" \
    "$(sed -E 's/.*rmse=([0-9.]+).*/\1/' <<<"$r")" "$(sed -E 's/.*pairs=([0-9]+).*/\1/' <<<"$a")"
}
row freiburg1_xyz-groundtruth.txt freiburg1_xyz-rgbdslam.txt se3
row freiburg1_xyz-groundtruth.txt freiburg1_xyz-rgbdslam_drift.txt se3
row freiburg1_xyz-groundtruth.txt freiburg1_xyz-ORB_kf_mono.txt sim3
row fr2_desk_groundtruth.txt fr2_desk_ORB.txt se3
row fr2_desk_groundtruth.txt fr2_desk_ORB_kf_mono.txt sim3
echo "(metres; ATE = translation part after alignment, as evo_ape -a / -as; RPE over consecutive poses, as evo_rpe)"
