find_package(benchmark REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(SPOTTER_STB REQUIRED IMPORTED_TARGET stb)

# One executable per scenario; the baselines (bench/baselines.hpp) run in each.
foreach(scenario handoff lead_gate repair_interrupt episode_overhead dispatch)
  add_executable(spotter_bench_${scenario} ${scenario}_bench.cpp)
  target_link_libraries(spotter_bench_${scenario} PRIVATE spotter::testing benchmark::benchmark spotter_warnings)
endforeach()
target_link_libraries(spotter_bench_dispatch PRIVATE PkgConfig::SPOTTER_STB)

add_executable(spotter_schedule_bench schedule_bench.cpp)
target_link_libraries(spotter_schedule_bench PRIVATE spotter::testing spotter_warnings)

# Smoke runs (they assert that each benchmark runs, never how fast: timing is for scripts/bench.sh).
if(SPOTTER_BUILD_TESTS)
  foreach(scenario handoff lead_gate repair_interrupt)
    add_test(NAME bench_smoke_${scenario} COMMAND spotter_bench_${scenario} --benchmark_filter=framework)
  endforeach()
  # Exit code and output both (tools/expect.cmake): a benchmark that crashes after printing fails.
  add_test(NAME bench_smoke_schedule COMMAND ${CMAKE_COMMAND} "-DCOMMAND=$<TARGET_FILE:spotter_schedule_bench>;--episodes;2"
           -DEXIT=0 "-DREGEX=sweep over the lead limit K" -P ${PROJECT_SOURCE_DIR}/tools/expect.cmake)
endif()

# One policy-server round trip's client side: encode + decode for both protocols (no network, no server).
if(TARGET spotter_policy)
  add_executable(spotter_bench_policy_codec policy_codec_bench.cpp)
  target_link_libraries(spotter_bench_policy_codec PRIVATE spotter::policy benchmark::benchmark spotter_warnings)
  if(SPOTTER_BUILD_TESTS)
    add_test(NAME bench_smoke_policy_codec COMMAND spotter_bench_policy_codec --benchmark_min_time=0.01)
  endif()
endif()

# The simulator-service protocol: a chunk and an RGB-D observation in-process and through serve-world's server on
# loopback; the codec alone, NPZ against base64 JSON.
if(TARGET spotter_world_service)
  add_executable(spotter_bench_simservice simservice_bench.cpp)
  target_link_libraries(spotter_bench_simservice PRIVATE spotter::world_service benchmark::benchmark spotter_warnings)
  if(SPOTTER_BUILD_TESTS)
    add_test(NAME bench_smoke_simservice COMMAND spotter_bench_simservice --benchmark_min_time=0.01)
  endif()
endif()

# Lanes as coroutines against a loopback VLM server that answers in 1 s (scripts/bench.sh runs it).
if(TARGET spotter_eval)
  add_executable(spotter_eval_lanes_bench eval_lanes_bench.cpp)
  target_link_libraries(spotter_eval_lanes_bench PRIVATE spotter::eval spotter_warnings)
  target_include_directories(spotter_eval_lanes_bench PRIVATE ${PROJECT_SOURCE_DIR}/tests)
  if(SPOTTER_BUILD_TESTS)
    add_test(NAME bench_smoke_eval_lanes COMMAND ${CMAKE_COMMAND}
             "-DCOMMAND=$<TARGET_FILE:spotter_eval_lanes_bench>;--lanes;2;--answer-ms;0" -DEXIT=0
             "-DREGEX=ratio makespan / longest alone" -P ${PROJECT_SOURCE_DIR}/tools/expect.cmake)
  endif()
endif()

if(SPOTTER_BUILD_TESTS)
  spotter_label_directory_tests(integration)
endif()
