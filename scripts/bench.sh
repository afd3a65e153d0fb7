#!/usr/bin/env bash
# Builds the benchmarks (Release) and runs them all: each scheduling benchmark beside its baselines in the same
# executable, with repetitions interleaved at random (so that a noisy neighbour slows both alike), medians, p50 and
# p99, and the framework / bare-channel ratio; the per-chunk overhead; the dispatch costs; the schedule benchmark in
# virtual time; and what including spotter costs the compiler. JSON results go to out/bench/.
#   scripts/bench.sh [--instructions] [extra Google Benchmark flags]
# --instructions also counts, under callgrind, the instructions of each hand-off and of one bare channel hand-off:
# a figure that repeats exactly on the same binary, whatever the machine is doing.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
instructions=0
if [[ "${1:-}" == "--instructions" ]]; then
  instructions=1
  shift
fi
"$root/scripts/install-deps.sh"
build="$root/build-bench"
cmake -S "$root" -B "$build" -DCMAKE_BUILD_TYPE=Release -DSPOTTER_BUILD_BENCH=ON -DSPOTTER_BUILD_TESTS=OFF \
  -DSPOTTER_BUILD_EXAMPLES=OFF -DSPOTTER_BUILD_TOOLS=OFF >/dev/null
cmake --build "$build" -j"$(nproc)"
out="$root/out/bench"
mkdir -p "$out"
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(uname -sr)"
for scenario in handoff lead_gate repair_interrupt episode_overhead dispatch; do
  "$build/bench/spotter_bench_$scenario" --benchmark_repetitions=15 --benchmark_enable_random_interleaving=true \
    --benchmark_report_aggregates_only=true --benchmark_out="$out/$scenario.json" --benchmark_out_format=json "$@" \
    2>&1 | grep -E "^(-|Benchmark|[a-z]+/.*(median|stddev))"
done
# The ratios the README reports: framework median / bare Asio channel median (capacity 1), in the same run.
/usr/bin/python3 "$root/scripts/bench_ratios.py" "$out"
"$build/bench/spotter_schedule_bench" --json "$out/schedule.json"
echo
# 64 VLM-supervised episodes as coroutine lanes against a loopback server answering in 1 s (about a minute).
if [[ -x "$build/bench/spotter_eval_lanes_bench" ]]; then "$build/bench/spotter_eval_lanes_bench" --lanes 64; echo; fi
if [[ -f "$root/build/compile_commands.json" ]]; then bash "$root/scripts/compile_times.sh"; fi

if ((instructions)); then
  command -v valgrind >/dev/null || DEBIAN_FRONTEND=noninteractive apt-get install -y -qq valgrind
  echo -e "\ninstructions per hand-off (callgrind; the probes switch collection on and off):"
  flags=(-std=c++20 -O2 -DNDEBUG -DSPOTTER_CALLGRIND_PROBE -DASIO_STANDALONE -DASIO_NO_DEPRECATED
         -DASIO_SEPARATE_COMPILATION -I"$root/include" -I"$root/bench" -isystem /usr/include/eigen3)
  for scenario in handoff lead_gate repair_interrupt; do
    g++ "${flags[@]}" "$root/bench/${scenario}_bench.cpp" "$build/libspotter.a" -lbenchmark -lsimdjson -lfmt \
      -lpthread -o "$build/${scenario}_callgrind"
    for which in framework "asio_channel_handoff/capacity:1"; do
      log=$(valgrind --tool=callgrind --collect-atstart=no --callgrind-out-file=/dev/null \
        "$build/${scenario}_callgrind" --benchmark_filter="$which" 2>&1)
      ir=$(sed -n 's/.*Collected : *//p' <<<"$log" | tr -d ',')
      if [[ "$which" == framework ]]; then
        n=$(sed -n 's/.*collected intervals: framework \([0-9]*\).*/\1/p' <<<"$log")
        printf '  %-18s framework %7d instructions\n' "$scenario" $((ir / n))
      else
        n=$(sed -n 's/.*channel round trips \([0-9]*\).*/\1/p' <<<"$log")
        printf '  %-18s channel   %7d instructions (one way: half a round trip)\n' "$scenario" $((ir / n / 2))
      fi
    done
  done
fi
