#!/usr/bin/env bash
# The main job behind `make demo`: a fleet replay on the embedded default scenario, through separate processes
# on loopback, as a real fleet runs:
#   1. generate the scenario (configs/scenarios/demo.toml) with af-sim unless it is already there;
#   2. start af-server (zenoh router, store, mapping, HTTP API and viewer);
#   3. start one af-agent per robot, replaying its folder in real time (SPEED=2 for twice as fast, 0 for as
#      fast as the odometry runs), with the default masks (auto: SSL bodies, motion, peers), keyframes and poses over zenoh;
#   4. when the agents are done and the map has settled, print the per-robot ATE table from the server's API;
#   5. leave the server (API and viewer) up until interrupted (KEEP_SERVER=0 stops it instead).
# The link is mutual TLS with the server's access control from the fleet's roster: the certificates are made on
# the first run into $OUT/certs/<scenario> (af-server fleet certs; later runs reuse them). INSECURE=1 runs plain
# TCP instead (no encryption, no identity, no access control; both binaries warn).
# Environment: OUT (results, default ./out), SCENARIO, SEED, SPEED, API (host:port), ZENOH (endpoint), INSECURE,
# CARGO_TARGET_DIR.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-$PWD/out}
bin=${CARGO_TARGET_DIR:-$PWD/target}/release
scenario=${SCENARIO:-configs/scenarios/demo.toml}
name=$(basename "$scenario" .toml)
data="$OUT/$name"
seed=${SEED:-1}
SPEED=${SPEED:-1}
API=${API:-127.0.0.1:8080}
INSECURE=${INSECURE:-0}
if [ "$INSECURE" = 1 ]; then
  ZENOH=${ZENOH:-tcp/127.0.0.1:7447}
  link=(--insecure)
else
  ZENOH=${ZENOH:-tls/127.0.0.1:7447}
  link=()
fi
KEEP_SERVER=${KEEP_SERVER:-1}

if [ ! -f "$data/fleet.toml" ]; then
  echo "== generating $scenario into $data (seed $seed)"
  rm -rf "$data"
  "$bin/af-sim" generate --scenario "$scenario" --out "$data" --seed "$seed"
else
  echo "== using the existing dataset $data (delete it to regenerate)"
fi
fleet=$(sed -n -E 's/^name *= *"([^"]+)".*/\1/p' "$data/fleet.toml" | head -1)
robots=()
for d in "$data"/*/; do [ -f "$d/calibration.toml" ] && robots+=("$(basename "$d")"); done
[ ${#robots[@]} -gt 0 ] || { echo "error: no robot folders in $data" >&2; exit 1; }

if [ "$INSECURE" != 1 ]; then
  certs="$OUT/certs/$name"
  echo "== fleet certificates in $certs"
  "$bin/af-server" fleet certs --fleet-file "$data/fleet.toml" --out "$certs"
  link=(--tls-dir "$certs")
fi

run="$OUT/run"
rm -rf "$run"
mkdir -p "$run"
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; }
trap cleanup EXIT INT TERM

echo "== starting af-server (fleet $fleet, zenoh $ZENOH, API http://$API/)"
"$bin/af-server" serve --config configs/server.toml --listen "$ZENOH" --store "$run/server.sqlite" --fleet "$fleet" \
  --api "$API" --fleet-file "$data/fleet.toml" "${link[@]}" > "$run/server.log" 2>&1 &
server=$!
pids+=("$server")
for _ in $(seq 1 100); do
  grep -q "af-server ready" "$run/server.log" 2>/dev/null && break
  kill -0 "$server" 2>/dev/null || { cat "$run/server.log" >&2; echo "error: af-server exited" >&2; exit 1; }
  sleep 0.2
done
grep -q "af-server ready" "$run/server.log" || { cat "$run/server.log" >&2; echo "error: af-server did not start" >&2; exit 1; }

echo "== starting ${#robots[@]} agents: ${robots[*]} (speed $SPEED)"
agents=()
for r in "${robots[@]}"; do
  "$bin/af-agent" run --dataset "$data/$r" --config configs/agent.toml --robot "$r" --fleet "$fleet" \
    --connect "$ZENOH" "${link[@]}" --outbox "$run/outbox-$r.sqlite" --speed "$SPEED" --out "$run/$r-odom.txt" \
    > >(sed -u "s/^/[$r] /") 2> >(sed -u "s/^/[$r] /" >&2) &
  agents+=("$!")
  pids+=("$!")
done
failed=0
for p in "${agents[@]}"; do wait "$p" || failed=1; done
[ "$failed" = 0 ] || echo "warning: an agent failed (see its lines above)" >&2

echo "== waiting for the map to settle, then the ATE table from http://$API/api/v1/ate"
"$bin/af-server" report --api "$API" --settle 5 --timeout 120

if [ "$KEEP_SERVER" = 1 ]; then
  echo
  echo "API and viewer: http://$API/ (robots: /api/v1/robots, map: /api/v1/map?format=ply). Ctrl-C to stop."
  wait "$server"
fi
