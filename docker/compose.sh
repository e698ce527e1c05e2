#!/usr/bin/env bash
# Fleet replay in containers, generated from the dataset's fleet file: one af-server container and one af-agent
# container per robot of fleet.toml, on a private network, with named volumes for the store and every outbox.
#   docker/compose.sh [SCENARIO.toml | DATA_DIR]   (default configs/scenarios/demo.toml)
#     1. builds af-server, af-agent and af-sim (release; NO_BUILD=1 uses the binaries already built), the
#        registry-free base image (docker/base-image.sh) and the runtime image (docker/Dockerfile);
#     2. generates the scenario into $OUT/<name> with af-sim unless it is there (a DATA_DIR is used as is);
#     3. writes $OUT/compose/<fleet>.yml from DATA_DIR/fleet.toml and starts it as compose project
#        af-<fleet> from empty volumes (a replay starts from scratch); the API token is a compose secret
#        ($OUT/compose/secrets/api-token, created once, never in an image); the link is mutual TLS with the
#        server's access control, the certificates made on the first run into $OUT/compose/certs/<fleet>;
#     4. waits for every agent to finish its recording, then prints the fleet and ATE tables from the API;
#     5. KEEP=1 (default) leaves the deployment up (API and viewer on http://127.0.0.1:$API_PORT/);
#        KEEP=0 takes it down, volumes included.
#   docker/compose.sh generate DATA_DIR [TOKEN_FILE [CERT_DIR]]   only prints the compose file of DATA_DIR's fleet.
# Environment: OUT (default ./out), SEED, SPEED (replay speed, default 1), API_PORT (default 8080), PROJECT
# (compose project name, default af-<fleet>), KEEP, NO_BUILD, IMAGE, BASE, CARGO_TARGET_DIR, TIMEOUT (s).
set -euo pipefail
cd "$(dirname "$0")/.."
. docker/lib.sh
OUT=${OUT:-$PWD/out}
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)

if [ "${1:-}" = generate ]; then
  [ $# -ge 2 ] || die "usage: docker/compose.sh generate DATA_DIR [TOKEN_FILE [CERT_DIR]]"
  data=$(cd "$2" && pwd)
  generate_compose "$data" "$(realpath -m "${3:-$OUT/compose/secrets/api-token}")" \
    "$(realpath -m "${4:-$OUT/compose/certs/$(fleet_name "$data/fleet.toml")}")"
  exit 0
fi

export SPEED=${SPEED:-1} API_PORT=${API_PORT:-8080} IMAGE
KEEP=${KEEP:-1}
build_image
resolve_data "${1:-configs/scenarios/demo.toml}"
fleet=$(fleet_name "$data/fleet.toml")
project=${PROJECT:-af-$fleet}
file=$OUT/compose/$fleet.yml
token=$OUT/compose/secrets/api-token
api_token "$token"
certs=$OUT/compose/certs/$fleet
echo "== fleet certificates in $certs"
fleet_certs "$data" "$certs"
generate_compose "$data" "$token" "$certs" > "$file"
robots=$(fleet_robots "$data/fleet.toml" | awk '{print $1}' | xargs)
dc() { compose_cmd -p "$project" -f "$file" "$@"; }

echo "== compose project $project ($file): server + agents $robots, speed $SPEED"
dc down -v --remove-orphans >/dev/null 2>&1 || true
dc up -d || { dc logs --tail 30 >&2; dc down -v >/dev/null 2>&1; die "the deployment did not start (logs above)"; }
echo "== waiting for the agents to replay their recordings (docker-compose -p $project -f $file logs -f)"
agents_ok=0
wait_agents "$project" "$file" "${TIMEOUT:-1800}" || agents_ok=1
[ $agents_ok = 0 ] || { echo "warning: an agent failed; its log:" >&2; dc logs --tail 20 >&2; }
echo "== waiting for the map to settle, then the tables from the API"
report_ok=0
report "$project" || report_ok=1
if [ "$KEEP" = 1 ]; then
  echo
  echo "The deployment stays up: API and viewer on http://127.0.0.1:$API_PORT/ (robots: /api/v1/robots)."
  echo "Stop it: docker-compose -p $project -f $file down      (add -v to delete the store and outboxes)"
else
  dc down -v >/dev/null 2>&1
  echo "== project $project taken down (containers, network and volumes removed)"
fi
exit $((agents_ok | report_ok))
