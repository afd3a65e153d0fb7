find_package(Catch2 2 REQUIRED)
include(Catch)

# Few test executables, each a handful of TUs; Catch2's main comes prebuilt (Catch2WithMain). Every test has a
# label: unit (no process, socket or simulator beyond its own: `scripts/test.sh --quick`), integration (loopback
# servers, Python fixtures, the MuJoCo world, child processes) or slow (surveys and whole shipped configs).
function(spotter_test name label)
  add_executable(${name} ${ARGN})
  spotter_test_target(${name})
  spotter_discover(${name} ${label})
endfunction()
# A test executable compiles its files four at a time as one (a unity build): they share Catch2, Asio and the
# adapters' coroutines, which is most of each file's compile time.
option(SPOTTER_UNITY_TESTS "Compile each test executable's files in batches of four (a unity build)" ON)
function(spotter_test_target name)
  target_link_libraries(${name} PRIVATE spotter::testing Catch2::Catch2WithMain spotter_warnings)
  set_target_properties(${name} PROPERTIES UNITY_BUILD ${SPOTTER_UNITY_TESTS} UNITY_BUILD_BATCH_SIZE 4)
  if(SPOTTER_UNITY_TESTS AND CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
    # In a unity file the tests are included files, so GCC takes a test's lambda in a template for a header's.
    target_compile_options(${name} PRIVATE -Wno-subobject-linkage)
  endif()
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  if(TARGET spotter_sanitizers)
    target_link_libraries(${name} PRIVATE spotter_sanitizers)
  endif()
endfunction()
# --warn NoTests: a name ctest cannot hand to Catch intact (a ";" is a CMake list separator) fails instead of
# matching nothing and passing. SPEC: the cases given this label (default: all). COST: ctest starts costlier tests
# first, so that the longest ones do not start last on a fresh build (which has no timings yet).
function(spotter_discover name label)
  cmake_parse_arguments(PARSE_ARGV 2 arg "" "SPEC;COST" "")
  set(spec)
  if(arg_SPEC)
    set(spec TEST_SPEC ${arg_SPEC})
  endif()
  if(NOT arg_COST)
    set(arg_COST 0)
  endif()
  catch_discover_tests(${name} ${spec} TEST_PREFIX "${name}:" EXTRA_ARGS --warn NoTests
                       PROPERTIES LABELS ${label} COST ${arg_COST})
endfunction()

# Pure code: value types, concepts, rules (no scheduling).
spotter_test(spotter_core_tests unit
  core/headers_test.cpp
  core/concepts_test.cpp
  core/montage_test.cpp
  rules/rules_test.cpp
  primitives/back_projection_test.cpp
  primitives/plan_parse_test.cpp)

# The scheduler: clocks, offload, run_episode.
spotter_test(spotter_runtime_tests unit
  runtime/clock_test.cpp
  runtime/run_episode_test.cpp
  runtime/schedule_property_test.cpp
  runtime/overlap_test.cpp
  runtime/speculative_test.cpp
  runtime/latency_test.cpp
  runtime/heuristic_supervisor_test.cpp
  runtime/cancel_test.cpp
  primitives/executor_test.cpp)

# The embedded MuJoCo world.
if(TARGET spotter_mujoco)
  add_executable(spotter_sim_tests sim/tabletop_world_test.cpp sim/supervised_episode_test.cpp sim/perception_test.cpp)
  spotter_test_target(spotter_sim_tests)
  spotter_discover(spotter_sim_tests integration SPEC "~[repair]~[perception]" COST 5)
  spotter_discover(spotter_sim_tests slow SPEC "[repair],[perception]" COST 60)  # the counted repair and perception surveys
  target_link_libraries(spotter_sim_tests PRIVATE spotter::mujoco)
endif()

# The HTTP transport and VLM clients, against loopback servers.
if(TARGET spotter_vlm)
  spotter_test(spotter_vlm_tests integration vlm/http_test.cpp vlm/retry_test.cpp vlm/chat_test.cpp vlm/judge_test.cpp vlm/replica_test.cpp vlm/responses_test.cpp
    vlm/serving_test.cpp)
  target_link_libraries(spotter_vlm_tests PRIVATE spotter::vlm)
endif()

# The policy-server clients: the NPZ codec against numpy, the HTTP + NPZ client and the openpi client against
# fixture servers in Python (numpy, msgpack, websockets), the WebSocket framing against a raw loopback peer.
if(TARGET spotter_policy)
  spotter_test(spotter_policy_tests integration policy/npz_test.cpp policy/http_npz_test.cpp policy/openpi_test.cpp)
  target_link_libraries(spotter_policy_tests PRIVATE spotter::policy PkgConfig::SPOTTER_LIBZIP)
  target_compile_definitions(spotter_policy_tests PRIVATE SPOTTER_POLICY_FIXTURES="${CMAKE_CURRENT_SOURCE_DIR}/policy/fixtures")
  # The NPZ fixture is as strict as the reference's protocol module: one test per rule, with numpy's own requests.
  add_test(NAME npz_fixture_rules COMMAND /usr/bin/python3 -m unittest -q test_npz_fixture_rules
           WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR}/policy/fixtures)
  set_tests_properties(npz_fixture_rules PROPERTIES LABELS integration)
endif()

# The simulator-service protocol: the served embedded world against the in-process one, and the Python server
# (python/spotter_sim_server.py) with its FakeEnv test double.
if(TARGET spotter_world_service)
  spotter_test(spotter_simservice_tests integration simservice/world_service_test.cpp simservice/python_service_test.cpp simservice/hostile_clients_test.cpp)
  target_link_libraries(spotter_simservice_tests PRIVATE spotter::world_service)
  target_compile_definitions(spotter_simservice_tests PRIVATE
    SPOTTER_POLICY_FIXTURES="${CMAKE_CURRENT_SOURCE_DIR}/policy/fixtures"
    SPOTTER_SIM_SERVER="${PROJECT_SOURCE_DIR}/python/spotter_sim_server.py"
    SPOTTER_FAKE_ROBOSUITE="${CMAKE_CURRENT_SOURCE_DIR}/simservice/fake_robosuite")
endif()

# The Franka example adapter (examples/franka) against its ZeroMQ bridge's loopback fake.
find_package(cppzmq QUIET)
if(cppzmq_FOUND)
  spotter_test(spotter_robot_tests integration robot/franka_test.cpp)
  target_include_directories(spotter_robot_tests PRIVATE ${PROJECT_SOURCE_DIR}/examples)
  target_link_libraries(spotter_robot_tests PRIVATE cppzmq)
endif()

# The evaluation: configs, sets, results, resume, shards, lanes (on the embedded world), and the CLI killed at
# random points.
if(TARGET spotter_eval)
  add_executable(spotter_eval_tests eval/config_test.cpp eval/results_test.cpp eval/run_test.cpp eval/kill_test.cpp
    eval/vlm_run_test.cpp eval/policy_run_test.cpp eval/remote_run_test.cpp eval/configs_test.cpp eval/backends_test.cpp
    eval/tables_test.cpp eval/video_test.cpp eval/experiments_test.cpp eval/lessons_test.cpp)
  spotter_test_target(spotter_eval_tests)
  spotter_discover(spotter_eval_tests integration SPEC "~[configs]" COST 20)
  spotter_discover(spotter_eval_tests slow SPEC "[configs]" COST 80)  # every shipped config's one-episode run
  target_link_libraries(spotter_eval_tests PRIVATE spotter::eval PkgConfig::SPOTTER_FFMPEG)  # videos decoded
  target_compile_definitions(spotter_eval_tests PRIVATE SPOTTER_POLICY_FIXTURES="${CMAKE_CURRENT_SOURCE_DIR}/policy/fixtures"
    SPOTTER_SIM_SERVER="${PROJECT_SOURCE_DIR}/python/spotter_sim_server.py")
  target_compile_definitions(spotter_eval_tests PRIVATE SPOTTER_CLI="$<TARGET_FILE:spotter_cli>"
    SPOTTER_CONFIGS="${PROJECT_SOURCE_DIR}/configs")
  add_dependencies(spotter_eval_tests spotter_cli)
  # The HTML report in Debian's Chromium, headless: its DOM against the run's traces, and a screenshot.
  add_test(NAME report_in_browser COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/eval/report_browser_test.py
           --spotter $<TARGET_FILE:spotter_cli> --configs ${PROJECT_SOURCE_DIR}/configs
           --screenshot ${CMAKE_CURRENT_BINARY_DIR}/report.png)
  set_tests_properties(report_in_browser PROPERTIES LABELS integration)
endif()

# The package as a user gets it: find_package from an installed tree, and add_subdirectory.
if(SPOTTER_INSTALL)
  add_test(NAME consumer_find_package
    COMMAND ${CMAKE_COMMAND} -DSPOTTER_SOURCE=${PROJECT_SOURCE_DIR} -DSPOTTER_BUILD=${PROJECT_BINARY_DIR}
            -DWORK=${CMAKE_CURRENT_BINARY_DIR}/consumer -DMODE=find_package
            "-DSANITIZE=${SPOTTER_SANITIZE}" -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/run.cmake)
  add_test(NAME consumer_add_subdirectory
    COMMAND ${CMAKE_COMMAND} -DSPOTTER_SOURCE=${PROJECT_SOURCE_DIR} -DSPOTTER_BUILD=${PROJECT_BINARY_DIR}
            -DWORK=${CMAKE_CURRENT_BINARY_DIR}/consumer -DMODE=add_subdirectory -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/run.cmake)
  set_tests_properties(consumer_find_package consumer_add_subdirectory PROPERTIES LABELS slow COST 40)
endif()

# Every public header compiles on its own (each TU includes exactly one header, first).
file(GLOB_RECURSE spotter_public_headers RELATIVE ${PROJECT_SOURCE_DIR}/include CONFIGURE_DEPENDS
     ${PROJECT_SOURCE_DIR}/include/spotter/*.hpp)
list(FILTER spotter_public_headers EXCLUDE REGEX "^spotter/backends/")  # components with their own dependencies
set(spotter_header_tus "")
foreach(header IN LISTS spotter_public_headers)
  string(MAKE_C_IDENTIFIER "${header}" stem)
  set(tu ${CMAKE_CURRENT_BINARY_DIR}/self_contained/${stem}.cpp)
  file(CONFIGURE OUTPUT ${tu} CONTENT "#include \"${header}\"\n")
  list(APPEND spotter_header_tus ${tu})
endforeach()
add_library(spotter_header_check OBJECT ${spotter_header_tus})
target_link_libraries(spotter_header_check PRIVATE spotter::spotter spotter_warnings)
# Only whether each header compiles alone: no optimisation, debug information or instrumentation.
target_compile_options(spotter_header_check PRIVATE -O0 -g0 -fno-sanitize=all)

# A wrong adapter gets a readable message, not a wall of template errors: one case per concept.
get_target_property(_eigen_includes Eigen3::Eigen INTERFACE_INCLUDE_DIRECTORIES)
foreach(case
    "ENVIRONMENT|your environment does not model spotter::Environment: did you implement `spotter::task<spotter::result<spotter::ChunkRecord>> execute"
    "POLICY|your policy does not model spotter::Policy: did you implement"
    "SCREENER|your screener does not model spotter::Screener: did you implement"
    "JUDGE|your judge does not model spotter::Judge: did you implement `spotter::task<spotter::result<spotter::Review>> review"
    "OMNISCIENT_JUDGE|a judge must not hold the success predicate"
    "REPAIR_EXECUTOR|your repair executor does not model spotter::RepairExecutor"
    "CLOCK|your clock does not model spotter::Clock: did you implement `asio::io_context& context")
  string(REPLACE "|" ";" parts "${case}")
  list(GET parts 0 name)
  list(GET parts 1 message)
  string(TOLOWER "${name}" lower)
  if(name STREQUAL "OMNISCIENT_JUDGE")
    set(define OMNISCIENT_JUDGE)
  else()
    set(define WRONG_${name})
  endif()
  string(REPLACE "`" "." pattern "${message}")
  string(REPLACE "<" "." pattern "${pattern}")
  string(REPLACE ">" "." pattern "${pattern}")
  string(REPLACE "&" "." pattern "${pattern}")
  # The compiler must fail (exit 1) and say why in the words of the concept's diagnostic.
  spotter_expect_test(diagnostic_${lower} 1 "${pattern}"
    ${CMAKE_CXX_COMPILER} -std=c++20 -fsyntax-only -DASIO_STANDALONE -D${define} -I${PROJECT_SOURCE_DIR}/include
    -I${SPOTTER_ASIO_INCLUDE_DIR} -I${_eigen_includes} ${CMAKE_CURRENT_SOURCE_DIR}/compile_fail/wrong_adapter.cpp)
endforeach()
add_test(NAME diagnostic_control_compiles
  COMMAND ${CMAKE_CXX_COMPILER} -std=c++20 -fsyntax-only -DASIO_STANDALONE -I${PROJECT_SOURCE_DIR}/include
          -I${SPOTTER_ASIO_INCLUDE_DIR} -I${_eigen_includes} ${CMAKE_CURRENT_SOURCE_DIR}/compile_fail/wrong_adapter.cpp)
# Every measured figure in the README and docs/ is a copy of its command's output in docs/figures/.
add_test(NAME docs_figures COMMAND bash ${PROJECT_SOURCE_DIR}/scripts/figures.sh --check)
set_tests_properties(docs_figures PROPERTIES LABELS unit)
spotter_label_directory_tests(integration)  # diagnostics, the NPZ fixture rules
add_subdirectory(slurm)
