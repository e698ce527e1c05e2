#!/usr/bin/env bash
# Make the pyroomacoustics scenes of af-ssl's `pra` test (see scenes.py) in a virtual environment this script
# creates when missing. Usage: agent/ssl/tests/pra/make_scenes.sh OUT_DIR
#
# Environment: AF_PRA_VENV  virtual environment with pyroomacoustics, numpy and scipy from PyPI (created if
#                           missing; default /var/cache/af-pra-venv)
#              AF_DATA      data folder holding audio/speech and audio/noise (default ../shared/data beside the
#                           repository)
# Exit status 3: the environment could not be made (no network?); 4: the audio data is missing.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../../../.." && pwd)"
venv="${AF_PRA_VENV:-/var/cache/af-pra-venv}"
data="${AF_DATA:-$root/../shared/data}"
out="${1:?usage: make_scenes.sh OUT_DIR}"

if [ ! -d "$data/audio/speech" ] || [ ! -d "$data/audio/noise" ]; then
    echo "make_scenes: no audio data in $data/audio (set AF_DATA)" >&2
    exit 4
fi
if ! "$venv/bin/python" -c "import pyroomacoustics, numpy, scipy" 2>/dev/null; then
    echo "make_scenes: creating $venv with pyroomacoustics, numpy and scipy from PyPI" >&2
    if ! { python3 -m venv "$venv" && "$venv/bin/pip" install --quiet --upgrade pip &&
        "$venv/bin/pip" install --quiet pyroomacoustics numpy scipy; }; then
        echo "make_scenes: could not create $venv" >&2
        exit 3
    fi
fi
exec "$venv/bin/python" "$here/scenes.py" --data "$data/audio" --device "$root/configs/azure_kinect.toml" --out "$out"
