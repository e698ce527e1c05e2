# Shell functions shared by docker/compose.sh and docker/faults.sh (sourced, not run).
# Every function works from the repository root.

IMAGE=${IMAGE:-acousticfusion/runtime:latest}
BASE=${BASE:-acousticfusion/base:bookworm}

die() { echo "error: $*" >&2; exit 1; }

# `docker-compose` (v1) or `docker compose` (v2), whichever is installed.
compose_cmd() {
  if command -v docker-compose >/dev/null; then docker-compose "$@"; else docker compose "$@"; fi
}

# fleet_robots FLEET_TOML: one line "ID FOLDER" per [[robot]] of the fleet file (FOLDER "-" when absent).
# Keys of the robot's sub-tables ([robot.footprint], [robot.start]) are not the robot's own.
fleet_robots() {
  awk '
    function value(line) { sub(/^[^=]*=[ \t]*["\x27]/, "", line); sub(/["\x27].*$/, "", line); return line }
    function flush() { if (id != "") print id, (folder == "" ? "-" : folder); id = ""; folder = "" }
    /^[ \t]*\[\[robot\]\]/ { flush(); robot = 1; sub_table = 0; next }
    /^[ \t]*\[robot\./     { sub_table = 1; next }
    /^[ \t]*\[/            { flush(); robot = 0; next }
    robot && !sub_table && /^[ \t]*id[ \t]*=/     { id = value($0) }
    robot && !sub_table && /^[ \t]*folder[ \t]*=/ { folder = value($0) }
    END { flush() }
  ' "$1"
}

# fleet_name FLEET_TOML: the top-level `name` (the fleet name every key starts with).
fleet_name() {
  awk '/^[ \t]*\[/ { exit } /^[ \t]*name[ \t]*=/ { sub(/^[^=]*=[ \t]*["\x27]/, ""); sub(/["\x27].*$/, ""); print; exit }' "$1"
}

# Builds the release binaries (unless NO_BUILD=1), the registry-free base image and the runtime image
# $IMAGE from stripped copies of af-server and af-agent. Sets $bin to the binaries' folder.
build_image() {
  local target=${CARGO_TARGET_DIR:-$PWD/target}
  bin=$target/release
  if [ "${NO_BUILD:-0}" != 1 ]; then
    cargo build --release -p af-server -p af-agent -p af-sim --bins
  fi
  for b in af-server af-agent; do [ -x "$bin/$b" ] || die "$bin/$b missing (build it, or unset NO_BUILD)"; done
  # The debootstrapped base is built here; an official one (BASE=debian:bookworm-slim) comes from a registry.
  case "$BASE" in acousticfusion/base:*) docker/base-image.sh "$BASE" ;; esac
  local ctx
  ctx=$(mktemp -d /var/tmp/af-docker-context.XXXXXX)
  mkdir -p "$ctx/bin"
  cp docker/Dockerfile "$ctx/"
  cp -r configs "$ctx/"
  rm -rf "$ctx/configs/scenarios"
  # Symbols and debug line tables stay out of the image (they are most of the binaries' size).
  for b in af-server af-agent; do strip --strip-all -o "$ctx/bin/$b" "$bin/$b"; done
  docker build -q -t "$IMAGE" --build-arg BASE="$BASE" "$ctx" >/dev/null
  rm -rf "$ctx"
  echo "== runtime image $IMAGE: $(docker image ls --format '{{.Size}}' "$IMAGE") (base $BASE: $(docker image ls --format '{{.Size}}' "$BASE"))"
}

# resolve_data SCENARIO.toml|DIR: sets $data to the dataset folder, generating a scenario with the host's
# af-sim into $OUT/<name> unless it is already there.
resolve_data() {
  local arg=$1
  if [ -d "$arg" ]; then
    data=$(cd "$arg" && pwd)
  elif [ -f "$arg" ]; then
    local name
    name=$(basename "$arg" .toml)
    data=$OUT/$name
    if [ ! -f "$data/fleet.toml" ]; then
      echo "== generating $arg into $data (seed ${SEED:-1})"
      rm -rf "$data"
      "${bin:-${CARGO_TARGET_DIR:-$PWD/target}/release}/af-sim" generate --scenario "$arg" --out "$data" --seed "${SEED:-1}"
    else
      echo "== using the existing dataset $data (delete it to regenerate)"
    fi
    data=$(cd "$data" && pwd)
  else
    die "$arg is neither a scenario file nor a dataset folder"
  fi
  [ -f "$data/fleet.toml" ] || die "$data has no fleet.toml"
}

# api_token FILE: creates a random API token in FILE unless it exists (its folder private to the owner;
# the file itself world-readable, because compose bind-mounts it as is into containers that run as an
# unprivileged user).
api_token() {
  local file=$1
  mkdir -p "$(dirname "$file")"
  chmod 700 "$(dirname "$file")"
  if [ ! -s "$file" ]; then
    (umask 022; head -c 24 /dev/urandom | od -An -tx1 | tr -d ' \n' > "$file")
  fi
}

# fleet_certs DATA DIR: the fleet's certificates for DATA/fleet.toml in DIR (af-server fleet certs on the host:
# the first run makes the CA and every certificate, later ones only what is missing), the server's also naming
# `server`, its compose service. Each container gets its own key only, bind-mounted, so the keys (0600) are
# handed to the containers' user, uid 65534: as root, or through sudo.
fleet_certs() {
  local data=$1 dir=$2
  "$bin/af-server" fleet certs --fleet-file "$data/fleet.toml" --out "$dir" --san server | sed 's/^/   /'
  local keys=("$dir"/server.key "$dir"/robot-*.key)
  if [ "$(id -u)" = 0 ]; then
    chown 65534:65534 "${keys[@]}"
  elif command -v sudo >/dev/null; then
    sudo chown 65534:65534 "${keys[@]}"
  else
    die "cannot give the keys in $dir to the containers' uid 65534: run as root, or chown them yourself"
  fi
}

# generate_compose DATA TOKEN_FILE CERT_DIR: the compose file of the dataset's fleet on stdout: one server, one
# agent per robot of DATA/fleet.toml, named volumes for the store and each outbox, the token as a secret, the
# link over mutual TLS with each container's certificate and key from CERT_DIR (fleet_certs; the CA's key
# stays on the host).
generate_compose() {
  local data=$1 token=$2 certs=$3 fleet robots
  fleet=$(fleet_name "$data/fleet.toml")
  [ -n "$fleet" ] || die "$data/fleet.toml has no name"
  robots=$(fleet_robots "$data/fleet.toml")
  [ -n "$robots" ] || die "$data/fleet.toml has no [[robot]]"
  cat <<EOF
# Generated by docker/compose.sh from $data/fleet.toml (fleet "$fleet"): edit the fleet file and regenerate
# rather than editing this file. Run it with docker/compose.sh, or by hand:
#   docker-compose -p PROJECT -f THIS_FILE up -d
# Variables: SPEED (replay speed, default 1), API_PORT (loopback port of the API and viewer, default 8080),
# IMAGE (default acousticfusion/runtime:latest).
x-runtime: &runtime
  image: \${IMAGE:-acousticfusion/runtime:latest}
  networks: [fleet]
  init: true

services:
  server:
    <<: *runtime
    command: >
      af-server serve --config configs/server.toml --listen tls/0.0.0.0:7447 --tls-dir /certs
      --store /var/lib/af/server.sqlite --fleet $fleet --api 0.0.0.0:8080 --fleet-file /data/fleet.toml
      --api-token-file /run/secrets/af_api_token
    volumes:
      - "$data:/data:ro"
      - server-store:/var/lib/af
      - "$certs/ca.crt:/certs/ca.crt:ro"
      - "$certs/server.crt:/certs/server.crt:ro"
      - "$certs/server.key:/certs/server.key:ro"
    secrets: [af_api_token]
    # The API and viewer on this machine's loopback only; agents reach zenoh on the private network.
    ports: ["127.0.0.1:\${API_PORT:-8080}:8080"]
    # Healthy = the store answers and ingest runs and commits (GET /healthz through the server's own client).
    healthcheck:
      test: ["CMD", "af-server", "health", "--api", "127.0.0.1:8080"]
      interval: 5s
      timeout: 5s
      retries: 3
      start_period: 60s
    restart: unless-stopped
    stop_grace_period: 20s
EOF
  local id folder
  while read -r id folder; do
    [ "$folder" != - ] || die "robot $id of $data/fleet.toml has no folder (replay needs its dataset)"
    case "$folder" in /* | *..*) die "robot $id: folder $folder must be relative, inside $data" ;; esac
    cat <<EOF

  agent-$id:
    <<: *runtime
    # --resume: restarted after a crash or a docker restart, the agent resends what its outbox holds and
    # carries on after its last keyframe (in a new epoch) instead of replaying from the start.
    command: >
      af-agent run --dataset /data/$folder --config configs/agent.toml --robot $id --fleet $fleet
      --connect tls/server:7447 --tls-dir /certs --outbox /var/lib/af-agent/outbox.sqlite
      --out /var/lib/af-agent/odom.txt --speed \${SPEED:-1} --drain-timeout 120 --resume
    volumes:
      - "$data:/data:ro"
      - outbox-$id:/var/lib/af-agent
      - "$certs/ca.crt:/certs/ca.crt:ro"
      - "$certs/robot-$id.crt:/certs/robot-$id.crt:ro"
      - "$certs/robot-$id.key:/certs/robot-$id.key:ro"
    depends_on:
      server: { condition: service_healthy }
    # A replay ends (exit 0) when its recording does; a crash is restarted, a few times at most.
    restart: on-failure:5
EOF
  done <<< "$robots"
  echo
  echo "volumes:"
  echo "  server-store: {}"
  while read -r id folder; do echo "  outbox-$id: {}"; done <<< "$robots"
  cat <<EOF

secrets:
  af_api_token:
    file: "$token"

networks:
  fleet: {}
EOF
}

# agent_containers PROJECT FILE: the agent containers' ids.
agent_containers() {
  local s
  for s in $(compose_cmd -p "$1" -f "$2" config --services | grep '^agent-'); do
    compose_cmd -p "$1" -f "$2" ps -q "$s"
  done
}

# wait_agents PROJECT FILE TIMEOUT_S: waits until every agent container has exited for good (not
# restarting); prints each one's exit code; returns 1 when one failed or the time ran out.
wait_agents() {
  local project=$1 file=$2 timeout=$3 start=$SECONDS ids c state failed=0
  ids=$(agent_containers "$project" "$file")
  while :; do
    local running=0
    for c in $ids; do
      state=$(docker inspect -f '{{.State.Status}}' "$c")
      [ "$state" = exited ] || running=1
    done
    [ $running = 0 ] && break
    if [ $((SECONDS - start)) -gt "$timeout" ]; then
      echo "warning: agents still running after $timeout s" >&2
      return 1
    fi
    sleep 2
  done
  for c in $ids; do
    local name code restarts
    name=$(docker inspect -f '{{.Name}}' "$c")
    code=$(docker inspect -f '{{.State.ExitCode}}' "$c")
    restarts=$(docker inspect -f '{{.RestartCount}}' "$c")
    echo "   ${name#/}: exit $code, restarted $restarts times by its policy"
    [ "$code" = 0 ] || failed=1
  done
  return $failed
}

# report PROJECT: the fleet and ATE tables from the server's API, by af-server report in a container on
# the fleet's network (the host needs no binaries).
report() {
  docker run --rm --network "$1_fleet" "$IMAGE" af-server report --api server:8080 --settle "${SETTLE:-5}" --timeout 180
}
