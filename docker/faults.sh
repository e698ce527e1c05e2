#!/usr/bin/env bash
# Fault rehearsal of the compose deployment (docker/compose.sh): the same recording replayed twice by the
# generated compose fleet, once without faults and once with the faults the fleet link is built to survive:
#   1. the server crashes: its process is SIGKILLed from the host at 20 % of the recording, and the restart
#      policy brings it back (store on its named volume);
#   2. one robot loses its network: the first agent's container is disconnected from the fleet network at
#      35 % for DISCONNECT_S seconds (default 20), then reconnected (its outbox queues meanwhile);
#   3. one robot restarts: an agent's container gets `docker restart` at 50 %, by default the one whose network
#      is cut (RESTART=first; RESTART=last picks the last robot instead), so the keyframes it queued while cut
#      off must survive the restart in its outbox volume; it resends them once reconnected and resumes after
#      its last keyframe, in a new epoch.
# Then, from the store (sqlite3 on the server's volume) and the API, it checks:
#   - every keyframe the agents queued (their logs: "epoch E queued N keyframes", "resuming after epoch E
#     seq S") is stored exactly once: per robot and epoch, stored = distinct seqs = seqs 0..N-1, no gap;
#   - the map is merged into one (/api/v1/graph merged_maps), so the fleet has a joint ATE;
#   - the fleet joint ATE (/api/v1/ate) is within RATIO (default 1.2) times the fault-free run's.
# Prints a summary table; exits non-zero when a check fails. Both projects are taken down (volumes
# included) at the end; their JSON answers and logs stay in $OUT/faults/.
#   docker/faults.sh [SCENARIO.toml | DATA_DIR]   (default configs/scenarios/demo.toml)
# CHECK_ONLY=1 repeats the checks on the answers a previous rehearsal left in $OUT/faults/, without running.
# Environment: OUT, SEED, SPEED (default 0.5: the 20 s demo then lasts 40 s, room for the three faults),
# DISCONNECT_S, RESTART, RATIO, API_PORT (default 8090), NO_BUILD, IMAGE, BASE, CARGO_TARGET_DIR.
# Needs on the host: docker, docker-compose, curl, jq, sqlite3 (apt-get install curl jq sqlite3).
set -euo pipefail
cd "$(dirname "$0")/.."
. docker/lib.sh
for t in curl jq sqlite3; do command -v $t >/dev/null || die "$t missing (apt-get install $t)"; done
OUT=${OUT:-$PWD/out}
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
export SPEED=${SPEED:-0.5} API_PORT=${API_PORT:-8090} IMAGE
DISCONNECT_S=${DISCONNECT_S:-20}
RESTART=${RESTART:-first}
RATIO=${RATIO:-1.2}
CHECK_ONLY=${CHECK_ONLY:-0}
[ "$CHECK_ONLY" = 1 ] || build_image
resolve_data "${1:-configs/scenarios/demo.toml}"
fleet=$(fleet_name "$data/fleet.toml")
mapfile -t robots < <(fleet_robots "$data/fleet.toml" | awk '{print $1}')
mapfile -t folders < <(fleet_robots "$data/fleet.toml" | awk '{print $2}')
work=$OUT/faults
if [ "$CHECK_ONLY" != 1 ]; then
  rm -rf "$work"
  mkdir -p "$work"
fi
token=$work/secrets/api-token
api_token "$token"
certs=$work/certs
[ "$CHECK_ONLY" = 1 ] || fleet_certs "$data" "$certs"
api=127.0.0.1:$API_PORT
# Wall time of the recording at this speed, from the first robot's ground truth (or its colour stamps).
stamps=$data/${folders[0]}/groundtruth.txt
[ -f "$stamps" ] || stamps=$data/${folders[0]}/rgb.txt
length=$(awk '!/^#/ && NF { if (first == "") first = $1; last = $1 } END { print last - first }' "$stamps")
wall=$(awk -v l="$length" -v s="$SPEED" 'BEGIN { printf "%.1f", (s > 0 ? l / s : l) }')
echo "== fault rehearsal of fleet $fleet (${robots[*]}): recording $length s, speed $SPEED: $wall s of replay"

project_of() { echo "af-$1-$fleet"; }
dc() { local p=$1; shift; compose_cmd -p "$(project_of "$p")" -f "$work/$p.yml" "$@"; }
container() { dc "$1" ps -q "$2"; }
healthy() { [ "$(docker inspect -f '{{.State.Health.Status}}' "$1" 2>/dev/null)" = healthy ]; }
at() { # at T: sleeps until T seconds after the agents started
  local left
  left=$(awk -v t="$1" -v now="$(date +%s.%N)" -v t0="$t0" 'BEGIN { d = t0 + t - now; print (d > 0 ? d : 0) }')
  sleep "$left"
}
elapsed() { awk -v now="$(date +%s.%N)" -v t0="$t0" 'BEGIN { printf "%5.1f", now - t0 }'; }
log() { echo "   [t=$(elapsed) s] $*"; }

faults() {
  local p=$1 server agent0 agentn pid
  # Looked up before the clock matters (docker-compose takes a second or two per call).
  server=$(container "$p" server)
  agent0=$(container "$p" "agent-${robots[0]}")
  restarted=${robots[0]}
  [ "$RESTART" = first ] || restarted=${robots[-1]}
  agentn=$(container "$p" "agent-$restarted")
  at "$(awk -v w="$wall" 'BEGIN { print 0.20 * w }')"
  pid=$(docker inspect -f '{{.State.Pid}}' "$server")
  log "server crash: SIGKILL to its process (host pid $pid)"
  kill -KILL "$pid"
  local down=$SECONDS
  until [ "$(docker inspect -f '{{.RestartCount}}' "$server")" -ge 1 ] && healthy "$server"; do
    [ $((SECONDS - down)) -lt 120 ] || { log "the server did not come back healthy within 120 s"; break; }
    sleep 0.5
  done
  log "server restarted by its policy and healthy again after $((SECONDS - down)) s"
  at "$(awk -v w="$wall" 'BEGIN { print 0.35 * w }')"
  log "network cut: agent-${robots[0]} disconnected for $DISCONNECT_S s"
  docker network disconnect "$(project_of "$p")_fleet" "$agent0"
  (
    sleep "$DISCONNECT_S"
    docker network connect "$(project_of "$p")_fleet" "$agent0"
    log "network back: agent-${robots[0]} reconnected"
  ) &
  local reconnect=$!
  at "$(awk -v w="$wall" 'BEGIN { print 0.50 * w }')"
  log "robot restart: docker restart agent-$restarted"
  docker restart -t 5 "$agentn" >/dev/null
  log "agent-$restarted running again"
  wait $reconnect
}

# run LABEL WITH_FAULTS: one replay of the dataset; leaves its answers in $work/LABEL-*.
run() {
  local p=$1 with_faults=$2 project
  project=$(project_of "$p")
  generate_compose "$data" "$token" "$certs" > "$work/$p.yml"
  dc "$p" down -v --remove-orphans >/dev/null 2>&1 || true
  echo "== $p run: compose project $project, API on http://$api/"
  dc "$p" up -d 2>&1 | sed 's/^/   /'
  [ "${PIPESTATUS[0]}" = 0 ] || { dc "$p" logs --tail 30 >&2; dc "$p" down -v >/dev/null 2>&1; die "$p: the deployment did not start"; }
  t0=$(date +%s.%N)
  [ "$with_faults" = 1 ] && faults "$p"
  local ok=0
  wait_agents "$project" "$work/$p.yml" 1800 || ok=1
  report "$project" > "$work/$p-report.txt" 2>&1 || ok=1
  sed 's/^/   /' "$work/$p-report.txt"
  curl -fsS "http://$api/api/v1/robots" > "$work/$p-robots.json"
  curl -fsS "http://$api/api/v1/graph" > "$work/$p-graph.json"
  curl -fsS "http://$api/api/v1/ate" > "$work/$p-ate.json"
  local r
  for r in "${robots[@]}"; do docker logs "$(container "$p" "agent-$r")" > "$work/$p-agent-$r.log" 2>&1; done
  docker logs "$(container "$p" server)" > "$work/$p-server.log" 2>&1
  # The store as the server left it: stopped first, so its last transaction is checkpointed.
  dc "$p" stop -t 20 server >/dev/null 2>&1
  local volume
  volume=$(docker volume inspect -f '{{.Mountpoint}}' "${project}_server-store")
  cp "$volume/server.sqlite" "$work/$p-store.sqlite"
  for ext in -wal -shm; do [ -f "$volume/server.sqlite$ext" ] && cp "$volume/server.sqlite$ext" "$work/$p-store.sqlite$ext"; done
  dc "$p" down -v >/dev/null 2>&1
  return $ok
}

# expected LABEL ROBOT: "EPOCH N" per epoch the agent queued keyframes in, from its log.
expected() {
  sed -n -E -e 's/.*: epoch ([0-9]+) queued ([0-9]+) keyframes.*/\1 \2/p' \
    -e 's/.*: resuming after epoch ([0-9]+) seq ([0-9]+) .*/\1 R\2/p' "$work/$1-agent-$2.log" |
    awk '{ n = ($2 ~ /^R/) ? substr($2, 2) + 1 : $2; if (n > max[$1]) max[$1] = n } END { for (e in max) print e, max[e] }' |
    sort -n
}

# stored LABEL ROBOT: "EPOCH ROWS DISTINCT_SEQS MAX_SEQ+1" per epoch in the store.
stored() {
  sqlite3 -separator ' ' "file:$work/$1-store.sqlite?mode=ro" \
    "SELECT epoch, count(*), count(DISTINCT seq), max(seq) + 1 FROM keyframes WHERE robot = '$2' GROUP BY epoch ORDER BY epoch"
}

status=0
if [ "$CHECK_ONLY" != 1 ]; then
  run baseline 0 || { echo "warning: the fault-free run had a failing agent or report" >&2; status=1; }
  run faults 1 || { echo "warning: the faults run had a failing agent or report" >&2; status=1; }
fi

echo
echo "== keyframes: queued by the agents vs stored (faults run)"
printf '   %-10s %7s %8s %7s %6s %10s %10s %11s\n' robot epochs queued stored lost duplicated "resent dup" "baseline kf"
fail() { echo "   FAIL: $*"; status=1; }
total_lost=0 total_dup=0
for r in "${robots[@]}"; do
  declare -A want=() have=()
  while read -r e n; do [ -n "$e" ] && want[$e]=$n; done < <(expected faults "$r")
  q=0 s=0 lost=0 dup=0
  for e in "${!want[@]}"; do q=$((q + want[$e])); done
  while read -r e rows distinct next; do
    [ -n "$e" ] || continue
    s=$((s + rows))
    dup=$((dup + rows - distinct))
    w=${want[$e]:-0}
    # Stored beyond what the agent queued (a seq it never sent) counts as duplicated; missing seqs as lost.
    [ "$next" -le "$w" ] || dup=$((dup + next - w))
    [ "$distinct" -ge "$w" ] || lost=$((lost + w - distinct))
    have[$e]=1
  done < <(stored faults "$r")
  for e in "${!want[@]}"; do [ -n "${have[$e]:-}" ] || lost=$((lost + want[$e])); done
  resent=$(jq -r --arg r "$r" '.robots[] | select(.id == $r) | .link.duplicate' "$work/faults-robots.json")
  base=$(sqlite3 "file:$work/baseline-store.sqlite?mode=ro" "SELECT count(*) FROM keyframes WHERE robot = '$r'")
  printf '   %-10s %7s %8s %7s %6s %10s %10s %11s\n' "$r" "${#want[@]}" "$q" "$s" "$lost" "$dup" "$resent" "$base"
  [ "$q" -gt 0 ] || fail "$r: no keyframe count in its agent log"
  total_lost=$((total_lost + lost)) total_dup=$((total_dup + dup))
  unset want have
done
gaps=$(sqlite3 "file:$work/faults-store.sqlite?mode=ro" "SELECT count(*) FROM gaps")
[ "$total_lost" = 0 ] || fail "$total_lost keyframes lost"
[ "$total_dup" = 0 ] || fail "$total_dup keyframes duplicated"
[ "$gaps" = 0 ] || fail "the store recorded $gaps gaps"

echo
echo "== map and ATE: fault-free vs faults"
printf '   %-10s %12s %14s %16s\n' run "merged maps" "joint ATE (m)" "per-robot ATE (m)"
declare -A joint
for p in baseline faults; do
  maps=$(jq '.merged_maps | length' "$work/$p-graph.json")
  joint[$p]=$(jq -r '.fleet.stats.rmse // "none" | if type == "number" then (. * 10000 | round / 10000) else . end' "$work/$p-ate.json")
  per=$(jq -r '[.rows[] | "\(.robot)=\(.stats.rmse // "none" | if type == "number" then (. * 10000 | round / 10000) else . end)"] | join(" ")' "$work/$p-ate.json")
  printf '   %-10s %12s %14s   %s\n' "$p" "$maps" "${joint[$p]}" "$per"
  [ "$maps" = 1 ] || fail "$p: $maps merged maps, not one"
done
if [ "${joint[faults]}" = none ] || [ "${joint[baseline]}" = none ]; then
  fail "no fleet joint ATE (the map is not merged into one)"
else
  ratio=$(awk -v a="${joint[faults]}" -v b="${joint[baseline]}" 'BEGIN { printf "%.2f", a / b }')
  echo "   joint ATE faults / fault-free = $ratio (limit $RATIO)"
  awk -v r="$ratio" -v l="$RATIO" 'BEGIN { exit !(r <= l) }' || fail "joint ATE ratio $ratio above $RATIO"
fi
echo
if [ $status = 0 ]; then echo "== fault rehearsal passed"; else echo "== fault rehearsal FAILED (answers and logs in $work)"; fi
exit $status
