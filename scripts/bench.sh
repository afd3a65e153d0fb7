#!/usr/bin/env bash
# Builds the benchmarks (Release) and runs them all: each microbenchmark with 10 repetitions (median and
# spread), the schedule benchmark in virtual time. JSON results go to out/bench/.
#   scripts/bench.sh [extra Google Benchmark flags]
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/install-deps.sh"
build="$root/build-bench"
cmake -S "$root" -B "$build" -DCMAKE_BUILD_TYPE=Release -DSPOTTER_BUILD_BENCH=ON -DSPOTTER_BUILD_TESTS=OFF \
  -DSPOTTER_BUILD_EXAMPLES=OFF -DSPOTTER_BUILD_TOOLS=OFF >/dev/null
cmake --build "$build" -j"$(nproc)"
out="$root/out/bench"
mkdir -p "$out"
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(uname -sr)"
for scenario in handoff lead_gate repair_interrupt episode_overhead dispatch; do
  "$build/bench/spotter_bench_$scenario" --benchmark_repetitions=10 --benchmark_report_aggregates_only=true \
    --benchmark_out="$out/$scenario.json" --benchmark_out_format=json "$@" 2>&1 | grep -E "^(-|Benchmark|[a-z]+/.*(median|stddev))"
done
"$build/bench/spotter_schedule_bench" --json "$out/schedule.json"
