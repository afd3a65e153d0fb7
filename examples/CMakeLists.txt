# Each example is one standalone file; the tests run them, so they keep working.
add_executable(spotter_demo 01_runtime_demo.cpp)
add_executable(spotter_example_own_adapters 02_own_adapters.cpp)
foreach(target spotter_demo spotter_example_own_adapters)
  target_link_libraries(${target} PRIVATE spotter::testing spotter_warnings)
endforeach()
if(SPOTTER_BUILD_TESTS)
  spotter_expect_test(example_demo 0 "largest lead i - j +4 \\(limit 4\\)"
    $<TARGET_FILE:spotter_demo> --episodes 3 --trace ${CMAKE_CURRENT_BINARY_DIR}/demo_trace.jsonl)
  add_test(NAME example_own_adapters COMMAND spotter_example_own_adapters)
endif()

if(TARGET spotter_eval)
  add_executable(spotter_tabletop_eval 03_tabletop_eval.cpp)
  target_link_libraries(spotter_tabletop_eval PRIVATE spotter::eval spotter_warnings)
  if(SPOTTER_BUILD_TESTS)
    add_test(NAME example_tabletop_eval_clean COMMAND ${CMAKE_COMMAND} -E rm -rf ${CMAKE_CURRENT_BINARY_DIR}/tabletop_eval)
    spotter_expect_test(example_tabletop_eval 0 "95% bootstrap interval.*42 \\(episode, arm\\) pairs ran now, 0 were already"
      $<TARGET_FILE:spotter_tabletop_eval> ${CMAKE_CURRENT_BINARY_DIR}/tabletop_eval)
    set_tests_properties(example_tabletop_eval_clean PROPERTIES FIXTURES_SETUP example_eval_clean)
    set_tests_properties(example_tabletop_eval PROPERTIES FIXTURES_REQUIRED example_eval_clean)
  endif()
endif()

if(TARGET spotter_eval)
  add_executable(spotter_vlm_supervision 04_vlm_supervision.cpp)
  target_link_libraries(spotter_vlm_supervision PRIVATE spotter::eval spotter_warnings)
  add_executable(spotter_montage 05_montage.cpp)
  target_link_libraries(spotter_montage PRIVATE spotter::mujoco spotter::vlm spotter_warnings)
  if(SPOTTER_BUILD_TESTS)
    # Without a server configured it must say what is missing (a real server is the user's).
    spotter_expect_test(example_vlm_supervision_usage 2 "SPOTTER_VLM_BASE_URLS and SPOTTER_VLM_MODEL are required"
      ${CMAKE_COMMAND} -E env --unset=SPOTTER_VLM_BASE_URLS --unset=SPOTTER_VLM_MODEL $<TARGET_FILE:spotter_vlm_supervision>)
    spotter_expect_test(example_montage 0
      "montage-vlm.jpg: 2121x1692 px; The image is a grid of camera views: rows top to bottom are the left, right and wrist cameras; columns left to right are control steps 8, 16, 24, 32; each tile is labelled"
      $<TARGET_FILE:spotter_montage> ${CMAKE_CURRENT_BINARY_DIR})
  endif()
endif()

if(TARGET spotter_mujoco AND TARGET spotter_policy)
  add_executable(spotter_policy_server 06_policy_server.cpp)
  target_link_libraries(spotter_policy_server PRIVATE spotter::mujoco spotter::policy spotter_warnings)
  if(SPOTTER_BUILD_TESTS)
    # Against the fixture servers of tests/policy (numpy's HTTP + NPZ server, an openpi server from websockets).
    set(_fixtures ${PROJECT_SOURCE_DIR}/tests/policy/fixtures)
    # Each checks the exit code and the output (tools/expect.cmake): a program that crashes after printing fails.
    set(_example ${_fixtures}/with_server.sh)
    add_test(NAME example_policy_server_npz COMMAND ${CMAKE_COMMAND}
      "-DCOMMAND=${_example};npz_policy_server.py;--;$<TARGET_FILE:spotter_policy_server>;--npz;http://127.0.0.1:@PORT@/timed;--queries;2;--no-pace;--trace;${CMAKE_CURRENT_BINARY_DIR}/policy_npz_trace.jsonl"
      -DEXIT=0 "-DREGEX=policy server: [0-9]+ inferences, round trip [0-9.]+ ms, server [0-9.]+ ms.*trace: .* [1-9][0-9]* http attempts"
      -P ${PROJECT_SOURCE_DIR}/tools/expect.cmake)
    # A server that refuses every request: the episode ends in policy_failure and the program says so by its exit.
    add_test(NAME example_policy_server_npz_refused COMMAND ${CMAKE_COMMAND}
      "-DCOMMAND=${_example};npz_policy_server.py;--;$<TARGET_FILE:spotter_policy_server>;--npz;http://127.0.0.1:@PORT@/bad_request;--no-pace;--trace;${CMAKE_CURRENT_BINARY_DIR}/policy_npz_refused_trace.jsonl"
      -DEXIT=3 "-DREGEX=policy_failure.*trace: .* [1-9][0-9]* http attempts"
      -P ${PROJECT_SOURCE_DIR}/tools/expect.cmake)
    add_test(NAME example_policy_server_openpi COMMAND ${CMAKE_COMMAND}
      "-DCOMMAND=${_example};openpi_server.py;--;$<TARGET_FILE:spotter_policy_server>;--openpi;ws://127.0.0.1:@PORT@/libero/timed;--cameras;left,wrist;--no-pace;--trace;${CMAKE_CURRENT_BINARY_DIR}/policy_openpi_trace.jsonl"
      -DEXIT=0 "-DREGEX=openpi server metadata: .*spotter openpi fixture.*policy server: [0-9]+ inferences, round trip [0-9.]+ ms, server [0-9.]+ ms.*trace: .* [1-9][0-9]* http attempts"
      -P ${PROJECT_SOURCE_DIR}/tools/expect.cmake)
  endif()
endif()

# An emergency stop: the embedded world's episode raced with `||` against SIGINT and a watchdog timer.
if(TARGET spotter_mujoco)
  add_executable(spotter_estop 08_estop.cpp)
  target_link_libraries(spotter_estop PRIVATE spotter::mujoco spotter_warnings)
  if(SPOTTER_BUILD_TESTS)
    # Each checks the exit code and the output (tools/expect.cmake): the watchdog cancels the episode, the arm holds.
    add_test(NAME example_estop_watchdog COMMAND ${CMAKE_COMMAND}
      "-DCOMMAND=$<TARGET_FILE:spotter_estop>;--watchdog-s;3;--trace;${CMAKE_CURRENT_BINARY_DIR}/estop_trace.jsonl"
      -DEXIT=0 "-DREGEX=stopped by the watchdog after 3\\.[0-9]+ s.*episode: cancelled \\(terminal cancellation.*hold: the environment holds \\(hold\\(\\) called once\\).*the last episode_end"
      -P ${PROJECT_SOURCE_DIR}/tools/expect.cmake)
    # A real SIGINT (coreutils' timeout sends it after 3 s): the same stop, and the exit status says so.
    find_program(SPOTTER_TIMEOUT timeout)
    if(SPOTTER_TIMEOUT)
      add_test(NAME example_estop_sigint COMMAND ${CMAKE_COMMAND}
        "-DCOMMAND=${SPOTTER_TIMEOUT};--preserve-status;-s;INT;3;$<TARGET_FILE:spotter_estop>;--watchdog-s;60;--trace;${CMAKE_CURRENT_BINARY_DIR}/estop_sigint_trace.jsonl"
        -DEXIT=130 "-DREGEX=stopped by SIGINT.*episode: cancelled.*hold: the environment holds \\(hold\\(\\) called once\\)"
        -P ${PROJECT_SOURCE_DIR}/tools/expect.cmake)
    endif()
  endif()
endif()

# A Franka Research 3 over a ZeroMQ bridge (examples/franka), tested against the bridge's loopback fake.
find_package(cppzmq QUIET)
if(cppzmq_FOUND)
  add_executable(spotter_franka 07_franka_robot.cpp)
  target_include_directories(spotter_franka PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_link_libraries(spotter_franka PRIVATE spotter::spotter cppzmq spotter_warnings)
  if(SPOTTER_BUILD_TESTS)
    spotter_expect_test(example_franka_fake 0
      "budget_spent .*40 steps in [0-9.]+ s.*safety: 0 steps speed-capped, 0 clamped to the workspace, emergency stop: no"
      $<TARGET_FILE:spotter_franka> --fake --chunks 2)
  endif()
endif()

if(SPOTTER_BUILD_TESTS)
  spotter_label_directory_tests(integration)
endif()
