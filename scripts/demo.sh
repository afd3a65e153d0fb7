#!/usr/bin/env bash
# Installs what is missing, builds, and runs the main demo. Extra arguments go to the demo.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/install-deps.sh"
cmake -S "$root" -B "$root/build" -DCMAKE_BUILD_TYPE=Release -DSPOTTER_BUILD_TESTS=OFF >/dev/null
cmake --build "$root/build" --target spotter_demo -j"$(nproc)"
mkdir -p "$root/out"
cd "$root/out"
exec "$root/build/examples/spotter_demo" "$@"
