#!/usr/bin/env bash
# Installs what is missing, builds everything, and runs every test; exits non-zero on any failure.
#   scripts/test.sh                  every test (label unit, integration, slow) under ASan+UBSan, in
#                                    build-address-undefined/ (Debug, line tables): the sanitizers find what a
#                                    test alone would not; warnings are errors
#   scripts/test.sh --plain          every test without sanitizers, in build/ (RelWithDebInfo)
#   scripts/test.sh --quick          the unit tests (ctest label `unit`: core and runtime) of the default build, for
#                                    the edit-test loop
#   scripts/test.sh --sanitize LIST  the tests of the components where threads meet (runtime, transport and VLM
#                                    clients, policy clients, simulator service, robot example, evaluation) under
#                                    -fsanitize=LIST (CI: thread), in build-LIST/
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/install-deps.sh" --tests
jobs=$(nproc)
generator=()
command -v ninja >/dev/null && generator=(-G Ninja)
if [[ "${1:-}" != "--plain" ]]; then  # every other mode runs instrumented programs
  export ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
  export LSAN_OPTIONS="suppressions=$root/tests/sanitizers/lsan.supp:print_suppressions=0"
  export TSAN_OPTIONS="halt_on_error=1:second_deadlock_stack=1:suppressions=$root/tests/sanitizers/tsan.supp"
  export LP_NUM_THREADS=0  # llvmpipe renders on the calling thread: no uninstrumented Mesa threads
fi

# Objects are kept between runs by ccache (a clean checkout builds in minutes once a run has built the same
# sources), keyed by paths relative to the checkout so that every checkout shares them.
launcher=()
if command -v ccache >/dev/null; then
  export CCACHE_BASEDIR="$root" CCACHE_NOHASHDIR=1 CCACHE_MAXSIZE=${CCACHE_MAXSIZE:-10G}
  launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache -DCMAKE_C_COMPILER_LAUNCHER=ccache)
fi

# configure DIR SANITIZERS BUILD_TYPE: every target, tests on, warnings as errors; Debug with -g1 (line tables)
# keeps sanitizer reports readable at about half the compile time of full debug information.
configure() {
  local dir=$1 sanitizers=$2 type=$3
  local generator_now=("${generator[@]}")
  [[ -f "$dir/CMakeCache.txt" ]] && generator_now=()  # an existing build keeps its generator
  cmake "${generator_now[@]}" "${launcher[@]}" -S "$root" -B "$dir" -DCMAKE_BUILD_TYPE="$type" -DCMAKE_CXX_FLAGS_DEBUG=-g1 \
    -DSPOTTER_WARNINGS_AS_ERRORS=ON \
    -DSPOTTER_SANITIZE="$sanitizers" -DSPOTTER_BUILD_TESTS=ON -DSPOTTER_BUILD_EXAMPLES=ON -DSPOTTER_BUILD_BENCH=ON \
    -DSPOTTER_INSTALL=ON >/dev/null
}

asan="$root/build-address-undefined"
usage="usage: scripts/test.sh [--plain | --quick | --sanitize LIST]"
expected_args=1
[[ "${1:-}" == "--sanitize" ]] && expected_args=2
(($# <= expected_args)) || { echo "$usage" >&2; exit 2; }
case "${1:-}" in
  --quick)
    configure "$asan" address,undefined Debug
    cmake --build "$asan" -j"$jobs" --target spotter_core_tests spotter_runtime_tests
    ctest --test-dir "$asan" --output-on-failure -j"$jobs" -L '^unit$'
    ;;
  --sanitize)
    sanitizers=${2:?"--sanitize needs a list, e.g. thread"}
    build="$root/build-${sanitizers//,/-}"
    configure "$build" "$sanitizers" Debug
    # Where threads meet: not the core's value types, nor the world's own tests (one thread each; the world's
    # physics thread meets the lanes in the eval tests). The default run covers them under ASan+UBSan.
    targets=(spotter_runtime_tests spotter_vlm_tests spotter_policy_tests spotter_simservice_tests spotter_robot_tests
      spotter_eval_tests)
    cmake --build "$build" -j"$jobs" --target "${targets[@]}" spotter_cli
    # Every case of those executables but the slow ones (the code they run runs in the other cases): the runtime,
    # the transport and VLM clients, both policy clients, the simulator-service protocol (served world, Python
    # server, client), the Franka adapter against its bridge's loopback fake, the evaluation (lanes as threads,
    # each its own world, GL context and io_context, and as coroutines against a loopback VLM server; the spotter
    # program killed and interrupted at random points, instrumented too).
    # Not, being one thread or repeating what other cases run (the default run has them under ASan+UBSan): the
    # randomized schedules (40 s under TSan), the experiments (the world stepped on the calling thread; their
    # served case is one client of a served world, as the remote cases are), and the
    # comparison of the served world's lines with the in-process world's over four scenes (130 s; the other remote
    # cases serve the same world to the same client).
    selected=$(IFS='|' && echo "${targets[*]}")
    ctest --test-dir "$build" --output-on-failure --no-tests=error -j"$jobs" -L '^(unit|integration)$' \
      -R "^(${selected}):" \
      -E '^spotter_runtime_tests:randomized schedules|^spotter_eval_tests:(experiments: |an evaluation through the protocol writes)'
    echo "sanitizers ($sanitizers): ${targets[*]} clean"
    ;;
  --plain)
    configure "$root/build" "" RelWithDebInfo
    cmake --build "$root/build" -j"$jobs"
    ctest --test-dir "$root/build" --output-on-failure -j"$jobs"
    ;;
  "")
    configure "$asan" address,undefined Debug
    cmake --build "$asan" -j"$jobs"
    ctest --test-dir "$asan" --output-on-failure -j"$jobs"
    echo "every test passed under ASan+UBSan"
    ;;
  *)
    echo "$usage" >&2
    exit 2
    ;;
esac
