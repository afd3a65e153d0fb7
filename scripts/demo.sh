#!/usr/bin/env bash
# Installs what is missing, builds the spotter command, and runs the main demo: the embedded MuJoCo evaluation
# (configs/tabletop.toml: 112 episodes on identical scenes for the policy alone at 1.0x and 1.8x and Spotter at
# 1.8x) into out/tabletop, prints the paper's tables and writes the HTML report out/tabletop/report.html. A rerun
# resumes (nothing is run twice); extra arguments go to `spotter run`, e.g. --arms alone,spotter,sync or
# --config configs/tabletop-paper-time.toml.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/install-deps.sh"
cmake -S "$root" -B "$root/build" -DCMAKE_BUILD_TYPE=Release -DSPOTTER_BUILD_TESTS=OFF >/dev/null
cmake --build "$root/build" --target spotter_cli -j"$(nproc)"
cd "$root"
exec "$root/build/tools/spotter" run --config configs/tabletop.toml --report "$@"
