#!/usr/bin/env bash
# The main job behind `make demo`, until the fleet replay over zenoh lands (issue 9):
#   1. generate the embedded default scenario (configs/scenarios/demo.toml) with af-sim, unless already there;
#   2. run every robot's masked ORB RGB-D odometry (af-agent vo) with masks none, ssl, ssl+peers and oracle;
#   3. score each against the simulator's ground truth with af-eval (SE(3) alignment) and print one ATE table;
#   4. optimise the public sphere2500 pose graph with the fleet optimiser when the shared data is there.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-$PWD/out}
CARGO=${CARGO:-cargo}
bin=${CARGO_TARGET_DIR:-$PWD/target}/release
scenario=configs/scenarios/demo.toml
data="$OUT/demo"
seed=${SEED:-1}

if [ ! -f "$data/fleet.toml" ]; then
  echo "== generating $scenario into $data (seed $seed)"
  rm -rf "$data"
  "$bin/af-sim" generate --scenario "$scenario" --out "$data" --seed "$seed"
else
  echo "== using the existing dataset $data (delete it to regenerate)"
fi

robots=()
for d in "$data"/*/; do [ -f "$d/calibration.toml" ] && robots+=("$(basename "$d")"); done
[ ${#robots[@]} -gt 0 ] || { echo "error: no robot folders in $data" >&2; exit 1; }

masks=(none ssl ssl+peers oracle)
declare -A ate
for r in "${robots[@]}"; do
  for m in "${masks[@]}"; do
    est="$OUT/results/$r/traj_${m/+/_}.txt"
    mkdir -p "$(dirname "$est")"
    echo "== $r: odometry with mask $m"
    if "$bin/af-agent" vo --dataset "$data/$r" --out "$est" --mask "$m"; then
      line=$("$bin/af-eval" ate --gt "$data/$r/groundtruth.txt" --est "$est")
      ate[$r,$m]=$(sed -E 's/.*rmse=([0-9.]+).*/\1/' <<<"$line")
    else
      ate[$r,$m]="failed"
    fi
  done
done

echo
echo "ATE RMSE per robot (metres, SE(3) alignment, af-eval) on $scenario:"
printf '%-12s' robot; for m in "${masks[@]}"; do printf '%12s' "$m"; done; echo
for r in "${robots[@]}"; do
  printf '%-12s' "$r"; for m in "${masks[@]}"; do printf '%12s' "${ate[$r,$m]}"; done; echo
done

if g=$(ls "${AF_DATA:-../shared/data}/posegraph/sphere2500.g2o" 2>/dev/null); then
  echo
  echo "== pose graph: sphere2500 (public benchmark) with af-server graph optimize"
  "$bin/af-server" graph optimize --in "$g" --out "$OUT/sphere2500-optimised.g2o"
fi
