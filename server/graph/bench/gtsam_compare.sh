#!/usr/bin/env bash
# Compare our pose-graph optimiser with GTSAM's Levenberg-Marquardt on sphere2500, parking-garage, M3500, intel
# and smallGrid3D in the same run, single-threaded on one pinned CPU, and print a table of times and errors
# (see gtsam_compare.py). Usage: server/graph/bench/gtsam_compare.sh [--repeats N] [--graphs NAME...]
#
# Environment: AF_GTSAM_VENV  virtual environment for the PyPI gtsam package (created if missing;
#                             default /var/cache/af-gtsam-venv)
#              AF_DATA        data folder holding posegraph/ (default ../shared/data beside the repository)
#              AF_BENCH_CPU   CPU both solvers are pinned to (default 0)
#              CARGO_TARGET_DIR is honoured.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../../.." && pwd)"
venv="${AF_GTSAM_VENV:-/var/cache/af-gtsam-venv}"
data="${AF_DATA:-$root/../shared/data}"

if ! "$venv/bin/python" -c "import gtsam" 2>/dev/null; then
    echo "creating $venv with the PyPI gtsam package" >&2
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --upgrade pip
    "$venv/bin/pip" install --quiet gtsam
fi

(cd "$root" && cargo build --release --quiet -p af-server)
bin="${CARGO_TARGET_DIR:-$root/target}/release/af-server"

# One thread everywhere: faer runs sequentially with --threads 1; GTSAM's TBB and any BLAS see one CPU.
export RAYON_NUM_THREADS=1 OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 TBB_NUM_THREADS=1
pin=()
if command -v taskset >/dev/null; then
    pin=(taskset -c "${AF_BENCH_CPU:-0}")
fi
exec "${pin[@]}" "$venv/bin/python" "$here/gtsam_compare.py" --bin "$bin" --data "$data/posegraph" "$@"
