#!/usr/bin/env bash
# Builds the libFuzzer target of the reply parser (the simdjson reader and the plan validator) with clang 14
# (ASan+UBSan) and runs it for N seconds; fails on a crash or if fewer than 100,000 inputs ran.
#   scripts/fuzz.sh [SECONDS]
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
seconds=${1:-30}
command -v clang++-14 >/dev/null || DEBIAN_FRONTEND=noninteractive apt-get install -y -qq clang-14 libclang-rt-14-dev
out="$root/build-fuzz"
mkdir -p "$out/corpus"
cp "$root"/tests/data/reply_*.txt "$out/corpus/" 2>/dev/null || true
clang++-14 -std=c++20 -O1 -g -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all \
  -DASIO_STANDALONE -I"$root/include" -I/usr/include/eigen3 \
  "$root/tests/fuzz/decision_fuzz.cpp" "$root/src/codec/json.cpp" -lsimdjson -lfmt -o "$out/decision_fuzz"
"$out/decision_fuzz" -max_total_time="$seconds" -max_len=4096 -print_final_stats=1 "$out/corpus" >"$out/log" 2>&1 ||
  { tail -40 "$out/log"; echo "fuzz: the reply parser crashed (the input is in $out)"; exit 1; }
runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$out/log")
tail -5 "$out/log"
if [[ -z "$runs" || "$runs" -lt 100000 ]]; then
  echo "fuzz: only ${runs:-0} inputs ran in ${seconds} s (at least 100000 expected)"
  exit 1
fi
echo "fuzz: $runs inputs, 0 crashes"
