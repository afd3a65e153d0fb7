#!/usr/bin/env bash
# Installs what is missing, builds everything, and runs every test; exits non-zero on any failure.
#   scripts/test.sh                       the full suite (warnings are errors)
#   scripts/test.sh --quick               the unit tests (ctest label `unit`: core and runtime) for the edit-test loop
#   scripts/test.sh --sanitize LIST       every component's tests (core, runtime, transport, policy clients, world,
#                                         simulator service, robot example, evaluation) under -fsanitize=LIST; with
#                                         thread, the components where threads meet (all but the core's value types
#                                         and the world's own tests; the world's physics thread runs in the eval's)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/install-deps.sh"
jobs=$(nproc)
if [[ "${1:-}" == "--quick" ]]; then
  build="$root/build"
  cmake -S "$root" -B "$build" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DSPOTTER_WARNINGS_AS_ERRORS=ON \
    -DSPOTTER_BUILD_TESTS=ON -DSPOTTER_BUILD_EXAMPLES=ON -DSPOTTER_BUILD_BENCH=ON >/dev/null
  cmake --build "$build" -j"$jobs" --target spotter_core_tests spotter_runtime_tests
  ctest --test-dir "$build" --output-on-failure -j"$jobs" -L '^unit$'
  exit 0
fi
if [[ "${1:-}" == "--sanitize" ]]; then
  sanitizers=${2:?"--sanitize needs a list, e.g. address,undefined"}
  build="$root/build-${sanitizers//,/-}"
  cmake -S "$root" -B "$build" -DCMAKE_BUILD_TYPE=Debug -DSPOTTER_WARNINGS_AS_ERRORS=ON \
    -DSPOTTER_SANITIZE="$sanitizers" -DSPOTTER_BUILD_EXAMPLES=ON -DSPOTTER_INSTALL=OFF >/dev/null
  # TSan where threads meet: not the core's value types, nor the world's own tests (one thread each; the world's
  # physics thread meets the lanes in the eval tests). ASan covers them.
  threaded=(spotter_runtime_tests spotter_vlm_tests spotter_policy_tests spotter_simservice_tests spotter_robot_tests
    spotter_eval_tests)
  targets=("${threaded[@]}")
  [[ "$sanitizers" == *thread* ]] || targets+=(spotter_core_tests spotter_sim_tests)
  cmake --build "$build" -j"$jobs" --target "${targets[@]}" spotter_cli
  export ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
  export LSAN_OPTIONS="suppressions=$root/tests/sanitizers/lsan.supp:print_suppressions=0"
  export TSAN_OPTIONS="halt_on_error=1:second_deadlock_stack=1:suppressions=$root/tests/sanitizers/tsan.supp"
  export LP_NUM_THREADS=0  # llvmpipe renders on the calling thread: no uninstrumented Mesa threads
  # Every case of the built executables, two at a time: the core, the runtime, the transport and VLM clients, the
  # NPZ codec, WebSocket framing and both policy clients, the world, the simulator-service protocol (served world,
  # Python server, client), the Franka adapter against its bridge's loopback fake, the evaluation (lanes as threads,
  # each its own world, GL context and io_context, and as coroutines against a loopback VLM server; the spotter
  # program killed and interrupted at random points, instrumented too). The cases labelled slow (the counted repair
  # and perception surveys, every shipped config's one-episode run) run in the full suite; the code they run runs
  # here in the other cases.
  selected=$(IFS='|' && echo "${targets[*]}")
  ctest --test-dir "$build" --output-on-failure --no-tests=error -j"$jobs" -L '^(unit|integration)$' \
    -R "^(${selected}):"
  echo "sanitizers ($sanitizers): ${targets[*]} clean"
  exit 0
fi
build="$root/build"
cmake -S "$root" -B "$build" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DSPOTTER_WARNINGS_AS_ERRORS=ON \
  -DSPOTTER_BUILD_TESTS=ON -DSPOTTER_BUILD_EXAMPLES=ON -DSPOTTER_BUILD_BENCH=ON >/dev/null
cmake --build "$build" -j"$jobs"
ctest --test-dir "$build" --output-on-failure -j"$jobs"
