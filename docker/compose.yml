# Fleet replay of the default scenario in containers: one server, one agent per robot, on a private network.
#   docker/compose.sh          (builds the base image and the binaries, generates the scenario, runs this)
# or by hand, after `cargo build --release --workspace --bins`, docker/stage.sh and generating out/demo:
#   DATA=$PWD/out/demo docker-compose -f docker/compose.yml up --build
# The API and viewer are published on http://127.0.0.1:8080/.
x-agent: &agent
  image: acousticfusion/runtime:latest
  depends_on: [server]
  volumes:
    - ${DATA:?set DATA to the scenario folder, e.g. out/demo}:/data:ro
  networks: [fleet]

services:
  server:
    build:
      context: ../target/docker-context
      dockerfile: Dockerfile
      args:
        BASE: ${BASE:-acousticfusion/base:bookworm}
    image: acousticfusion/runtime:latest
    command: >
      af-server serve --config configs/server.toml --listen tcp/0.0.0.0:7447 --store /var/lib/af/server.sqlite
      --fleet demo --api 0.0.0.0:8080 --fleet-file /data/fleet.toml
    volumes:
      - ${DATA:?set DATA to the scenario folder, e.g. out/demo}:/data:ro
    ports: ["127.0.0.1:8080:8080"]
    networks: [fleet]

  spark1:
    <<: *agent
    command: >
      af-agent run --dataset /data/spark1 --config configs/agent.toml --robot spark1 --fleet demo
      --connect tcp/server:7447 --outbox /tmp/outbox.sqlite --speed ${SPEED:-1}

  spark2:
    <<: *agent
    command: >
      af-agent run --dataset /data/spark2 --config configs/agent.toml --robot spark2 --fleet demo
      --connect tcp/server:7447 --outbox /tmp/outbox.sqlite --speed ${SPEED:-1}

networks:
  fleet: {}
