#!/usr/bin/env bash
# Builds the libFuzzer target of the reply parser with clang 14 (ASan+UBSan) and runs it for N seconds.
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
  "$root/tests/fuzz/decision_fuzz.cpp" -lfmt -o "$out/decision_fuzz"
"$out/decision_fuzz" -max_total_time="$seconds" -max_len=4096 -print_final_stats=1 "$out/corpus" 2>&1 | tail -5
