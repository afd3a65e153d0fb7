#!/usr/bin/env bash
# Installs what is missing, builds, and runs the main demo: the embedded MuJoCo evaluation (96 episodes on
# identical scenes for the policy alone at 1.0x and 1.8x and Spotter at 1.8x). Extra arguments go to the demo,
# e.g. --episodes-per-task 50 for a larger set, --latency paper-qwen for the paper's service times.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/install-deps.sh"
cmake -S "$root" -B "$root/build" -DCMAKE_BUILD_TYPE=Release -DSPOTTER_BUILD_TESTS=OFF >/dev/null
cmake --build "$root/build" --target spotter_tabletop_eval -j"$(nproc)"
mkdir -p "$root/out"
cd "$root/out"
exec "$root/build/examples/spotter_tabletop_eval" "$@"
