#!/usr/bin/env bash
# The fleet replay of docker/fleet.sh, in containers (docker/compose.yml): builds the binaries, the
# registry-free base image (docker/base-image.sh) and the runtime image, generates the scenario if absent,
# then runs the server and one agent container per robot. Ctrl-C stops it.
set -euo pipefail
cd "$(dirname "$0")/.."
target=${CARGO_TARGET_DIR:-$PWD/target}
OUT=${OUT:-$PWD/out}
cargo build --release --workspace --bins
docker/base-image.sh
ctx=$PWD/target/docker-context
rm -rf "$ctx" && mkdir -p "$ctx/bin"
cp docker/Dockerfile "$ctx/"
cp -r configs "$ctx/"
# Debug line tables stay out of the image (they triple its size).
for b in af-server af-agent af-sim af-eval; do strip --strip-debug -o "$ctx/bin/$b" "$target/release/$b"; done
if [ ! -f "$OUT/demo/fleet.toml" ]; then
  "$target/release/af-sim" generate --scenario configs/scenarios/demo.toml --out "$OUT/demo"
fi
DATA="$OUT/demo" docker-compose -f docker/compose.yml up --build
