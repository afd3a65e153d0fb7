cmake_minimum_required(VERSION 3.20)

# The one version source: include/spotter/version.hpp.
file(STRINGS "${CMAKE_CURRENT_SOURCE_DIR}/include/spotter/version.hpp" _spotter_version_line
     REGEX "#define SPOTTER_VERSION_STRING \"[0-9.]+\"")
string(REGEX MATCH "[0-9]+\\.[0-9]+\\.[0-9]+" _spotter_version "${_spotter_version_line}")
project(spotter VERSION ${_spotter_version} LANGUAGES CXX)

if(CMAKE_CURRENT_SOURCE_DIR STREQUAL CMAKE_SOURCE_DIR)
  set(SPOTTER_IS_TOP_LEVEL ON)
else()
  set(SPOTTER_IS_TOP_LEVEL OFF)
endif()

option(SPOTTER_BUILD_TESTS "Build spotter's tests" ${SPOTTER_IS_TOP_LEVEL})
option(SPOTTER_BUILD_EXAMPLES "Build spotter's examples" ${SPOTTER_IS_TOP_LEVEL})
option(SPOTTER_BUILD_MUJOCO "Build spotter::mujoco, the embedded MuJoCo world (needs MuJoCo and OSMesa)" ${SPOTTER_IS_TOP_LEVEL})
option(SPOTTER_BUILD_TOOLS "Build spotter's command-line tools" ${SPOTTER_IS_TOP_LEVEL})
option(SPOTTER_BUILD_BENCH "Build spotter's benchmarks (needs Google Benchmark)" OFF)
option(SPOTTER_INSTALL "Generate spotter's install rules" ${SPOTTER_IS_TOP_LEVEL})
option(SPOTTER_WARNINGS_AS_ERRORS "Treat warnings in spotter's own targets as errors" OFF)
set(SPOTTER_SANITIZE "" CACHE STRING "Sanitizers for spotter's tests, e.g. address,undefined or thread")

if(SPOTTER_IS_TOP_LEVEL)
  set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
  if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
    set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
  endif()
endif()

list(APPEND CMAKE_MODULE_PATH "${CMAKE_CURRENT_SOURCE_DIR}/cmake")
include(GNUInstallDirs)
find_package(Threads REQUIRED)
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(fmt REQUIRED)
include(SpotterAsio)

find_package(simdjson REQUIRED)

# Warning flags for spotter's own executables (never forced on consumers).
add_library(spotter_warnings INTERFACE)
target_compile_options(spotter_warnings INTERFACE -Wall -Wextra -Wpedantic
  # GCC 12 reports false -Wrestrict overlaps inside std::string at -O3 (GCC bug 105329).
  $<$<AND:$<CXX_COMPILER_ID:GNU>,$<VERSION_LESS:$<CXX_COMPILER_VERSION>,13>>:-Wno-restrict>
  $<$<BOOL:${SPOTTER_WARNINGS_AS_ERRORS}>:-Werror>)

if(SPOTTER_SANITIZE)
  add_library(spotter_sanitizers INTERFACE)
  target_compile_options(spotter_sanitizers INTERFACE -fsanitize=${SPOTTER_SANITIZE} -fno-omit-frame-pointer
    -fno-sanitize-recover=all)
  target_link_options(spotter_sanitizers INTERFACE -fsanitize=${SPOTTER_SANITIZE})
  if(SPOTTER_SANITIZE MATCHES "thread")
    # TSan does not model fences; Asio's handler queues synchronise with mutexes, its fences are redundant.
    target_compile_definitions(spotter_sanitizers INTERFACE ASIO_DISABLE_FENCED_BLOCK)
  endif()
endif()

# Flags of spotter's own compiled components: warnings, and the sanitizers of a sanitizer build (every component
# is instrumented, not only the tests).
function(spotter_component target)
  target_compile_options(${target} PRIVATE -Wall -Wextra -Wpedantic
    $<$<AND:$<CXX_COMPILER_ID:GNU>,$<VERSION_LESS:$<CXX_COMPILER_VERSION>,13>>:-Wno-restrict>
    $<$<BOOL:${SPOTTER_WARNINGS_AS_ERRORS}>:-Werror>)
  if(TARGET spotter_sanitizers)
    target_link_libraries(${target} PUBLIC $<BUILD_INTERFACE:spotter_sanitizers>)
  endif()
  set_target_properties(${target} PROPERTIES POSITION_INDEPENDENT_CODE ON)
endfunction()

# spotter::spotter — the core: value types, concepts, rules, the primitive language and the runtime, in headers;
# compiled once here: the scheduler over type-erased adapters (its internals in src/runtime/, not installed) and
# the JSON reader (simdjson stays out of users' headers). Users' headers need Asio, Eigen and fmt.
add_library(spotter STATIC src/codec/json.cpp src/runtime/clock.cpp src/runtime/episode_config.cpp src/runtime/run_episode.cpp)
add_library(spotter::spotter ALIAS spotter)
target_compile_features(spotter PUBLIC cxx_std_20)
target_include_directories(spotter PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(spotter PUBLIC spotter::asio Eigen3::Eigen fmt::fmt PRIVATE simdjson::simdjson)
if(SPOTTER_ASIO_SEPARATE_COMPILATION)
  target_sources(spotter PRIVATE src/runtime/asio.cpp)
endif()
spotter_component(spotter)

# spotter::testing — test doubles for users' unit tests (scripted environment, policy, screener, judge; a
# kinematic arm). Never linked into spotter::spotter.
add_library(spotter_testing STATIC src/testing/doubles.cpp)
add_library(spotter::testing ALIAS spotter_testing)
target_link_libraries(spotter_testing PUBLIC spotter::spotter)
spotter_component(spotter_testing)
set_target_properties(spotter_testing PROPERTIES EXPORT_NAME testing)

# spotter::mujoco — the embedded tabletop world (compiled: MuJoCo and OSMesa stay out of users' headers).
if(SPOTTER_BUILD_MUJOCO)
  find_package(mujoco REQUIRED)
  # Debian's MuJoCo 2.2.2 target names /usr/include/libqhull_r, which need not exist.
  set_target_properties(mujoco::mujoco PROPERTIES INTERFACE_INCLUDE_DIRECTORIES /usr/include)
  find_package(PkgConfig REQUIRED)
  pkg_check_modules(SPOTTER_OSMESA REQUIRED IMPORTED_TARGET osmesa)
  add_library(spotter_mujoco STATIC src/sim/tabletop_world.cpp)
  add_library(spotter::mujoco ALIAS spotter_mujoco)
  target_link_libraries(spotter_mujoco PUBLIC spotter::spotter PRIVATE mujoco::mujoco PkgConfig::SPOTTER_OSMESA)
  spotter_component(spotter_mujoco)
  set_target_properties(spotter_mujoco PROPERTIES EXPORT_NAME mujoco)
endif()

option(SPOTTER_BUILD_VLM "Build spotter::vlm, the VLM clients (needs spotter::transport)" ${SPOTTER_IS_TOP_LEVEL})
option(SPOTTER_BUILD_POLICY "Build spotter::policy, the policy-server clients (needs spotter::transport, msgpack)"
       ${SPOTTER_IS_TOP_LEVEL})
option(SPOTTER_BUILD_SIMSERVICE "Build spotter::simservice, the simulator-service client (needs spotter::transport)"
       ${SPOTTER_IS_TOP_LEVEL})

# spotter::transport — what the VLM, policy and simulator clients share on the wire: HTTP/1.1 on the io_context
# (libcurl multi driven by Asio) with its retry rules, WebSocket, and the NPZ codec (compiled: libcurl, libzip and
# OpenSSL stay out of users' headers). Built when a client component is.
if(SPOTTER_BUILD_VLM OR SPOTTER_BUILD_POLICY OR SPOTTER_BUILD_SIMSERVICE)
  find_package(CURL REQUIRED)
  find_package(PkgConfig REQUIRED)
  pkg_check_modules(SPOTTER_LIBZIP REQUIRED IMPORTED_TARGET libzip)
  find_package(OpenSSL REQUIRED)  # SHA-1 of the WebSocket handshake
  add_library(spotter_transport STATIC src/transport/http.cpp src/transport/websocket.cpp src/codec/npz.cpp)
  add_library(spotter::transport ALIAS spotter_transport)
  target_link_libraries(spotter_transport PUBLIC spotter::spotter PRIVATE CURL::libcurl PkgConfig::SPOTTER_LIBZIP OpenSSL::Crypto)
  spotter_component(spotter_transport)
  set_target_properties(spotter_transport PROPERTIES EXPORT_NAME transport)
endif()

# spotter::vlm — the VLM clients: chat completions and the Responses API, replicas, the VLM screener and judge.
if(SPOTTER_BUILD_VLM)
  pkg_check_modules(SPOTTER_STB_VLM REQUIRED IMPORTED_TARGET stb)  # image encoding for the VLM requests
  add_library(spotter_vlm STATIC src/vlm/montage_labels.cpp)
  add_library(spotter::vlm ALIAS spotter_vlm)
  target_link_libraries(spotter_vlm PUBLIC spotter::transport PkgConfig::SPOTTER_STB_VLM)
  spotter_component(spotter_vlm)
  set_target_properties(spotter_vlm PROPERTIES EXPORT_NAME vlm)
endif()

# spotter::policy — clients of real policy servers: the HTTP + NPZ servers of Cosmos Policy and π0.5, and openpi's
# WebSocket + msgpack server (compiled: msgpack stays out of users' headers).
if(SPOTTER_BUILD_POLICY)
  find_package(msgpack REQUIRED)
  add_library(spotter_policy STATIC src/policy/layout.cpp src/policy/http_npz.cpp src/policy/openpi.cpp)
  add_library(spotter::policy ALIAS spotter_policy)
  target_link_libraries(spotter_policy PUBLIC spotter::transport PRIVATE msgpackc-cxx)
  target_compile_definitions(spotter_policy PRIVATE MSGPACK_NO_BOOST)
  spotter_component(spotter_policy)
  set_target_properties(spotter_policy PROPERTIES EXPORT_NAME policy)
endif()

# spotter::simservice — the simulator-service protocol and its RemoteEnv client: any simulator behind the
# protocol, without MuJoCo.
if(SPOTTER_BUILD_SIMSERVICE)
  add_library(spotter_simservice STATIC src/simservice/protocol.cpp)
  add_library(spotter::simservice ALIAS spotter_simservice)
  target_link_libraries(spotter_simservice PUBLIC spotter::transport)
  spotter_component(spotter_simservice)
  set_target_properties(spotter_simservice PROPERTIES EXPORT_NAME simservice)
endif()

# spotter::world_service — the embedded world served over the protocol (`spotter serve-world`), on its own
# HTTP/1.1 server on Asio.
if(TARGET spotter_simservice AND TARGET spotter_mujoco)
  add_library(spotter_world_service STATIC src/simservice/world_server.cpp src/simservice/http_server.cpp)
  add_library(spotter::world_service ALIAS spotter_world_service)
  target_link_libraries(spotter_world_service PUBLIC spotter::simservice spotter::mujoco)
  spotter_component(spotter_world_service)
  set_target_properties(spotter_world_service PROPERTIES EXPORT_NAME world_service)
endif()

# spotter::eval — the evaluation as a library: configs (TOML), episode sets, the arms, lanes, durable result lines,
# resume, shards and the paper's paired statistics (compiled: toml++ stays out of users' headers).
option(SPOTTER_BUILD_EVAL "Build spotter::eval and the spotter command (needs every other component, toml++)"
       ${SPOTTER_IS_TOP_LEVEL})
if(SPOTTER_BUILD_EVAL AND TARGET spotter_world_service AND TARGET spotter_vlm AND TARGET spotter_policy)
  find_package(tomlplusplus 3 REQUIRED)
  # Episode videos: H.264 in MP4 through FFmpeg's libraries (Debian's libavcodec has the libx264 encoder).
  pkg_check_modules(SPOTTER_FFMPEG REQUIRED IMPORTED_TARGET libavcodec libavformat libavutil)
  add_library(spotter_eval STATIC src/eval/config.cpp src/eval/results.cpp src/eval/run.cpp src/eval/summary.cpp
    src/eval/eval_info.cpp src/eval/report.cpp src/eval/stats.cpp src/eval/tables.cpp src/eval/trace_file.cpp
    src/eval/video.cpp src/eval/experiments.cpp src/eval/grasp_scorer.cpp src/eval/lessons.cpp src/eval/learning.cpp src/eval/vlm_learning.cpp
    src/eval/examples.cpp
    src/eval/episode.cpp src/eval/preflight.cpp src/eval/backends/policies.cpp src/eval/backends/supervisors.cpp
    src/eval/backends/worlds.cpp)
  add_library(spotter::eval ALIAS spotter_eval)
  target_link_libraries(spotter_eval PUBLIC spotter::mujoco spotter::vlm spotter::policy spotter::simservice
    spotter::world_service PRIVATE tomlplusplus::tomlplusplus PkgConfig::SPOTTER_FFMPEG)
  spotter_component(spotter_eval)
  set_target_properties(spotter_eval PROPERTIES EXPORT_NAME eval)
endif()

# A test of a program: its exit code is EXIT and its output (stdout and stderr) matches REGEX (tools/expect.cmake),
# so a program that prints the right line and then crashes fails. COMMAND may hold generator expressions.
function(spotter_expect_test name exit regex)
  add_test(NAME ${name} COMMAND ${CMAKE_COMMAND} "-DCOMMAND=${ARGN}" -DEXIT=${exit} "-DREGEX=${regex}"
           -P ${PROJECT_SOURCE_DIR}/tools/expect.cmake)
endfunction()
# Gives every test added so far in this directory without a label the label `label`.
function(spotter_label_directory_tests label)
  get_property(tests DIRECTORY PROPERTY TESTS)
  foreach(test IN LISTS tests)
    get_test_property(${test} LABELS labels)
    if(NOT labels)
      set_tests_properties(${test} PROPERTIES LABELS ${label})
    endif()
  endforeach()
endfunction()

if(SPOTTER_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(SPOTTER_BUILD_EXAMPLES)
  add_subdirectory(examples)
endif()
if(SPOTTER_BUILD_TOOLS)
  add_subdirectory(tools)
endif()
if(SPOTTER_BUILD_BENCH)
  add_subdirectory(bench)
endif()

if(SPOTTER_INSTALL)
  include(CMakePackageConfigHelpers)
  install(TARGETS spotter spotter_asio spotter_testing EXPORT spotterTargets ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR})
  install(DIRECTORY include/spotter DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  install(EXPORT spotterTargets NAMESPACE spotter:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/spotter)
  # One export set per component with its own dependencies; the package config finds those it has.
  foreach(component transport vlm policy simservice mujoco world_service eval)
    if(TARGET spotter_${component})
      install(TARGETS spotter_${component} EXPORT spotter_${component}Targets)
      install(EXPORT spotter_${component}Targets NAMESPACE spotter:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/spotter)
    endif()
  endforeach()
  configure_package_config_file(cmake/spotterConfig.cmake.in
    ${CMAKE_CURRENT_BINARY_DIR}/spotterConfig.cmake
    INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/spotter)
  write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/spotterConfigVersion.cmake
    COMPATIBILITY SameMinorVersion ARCH_INDEPENDENT)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/spotterConfig.cmake
                ${CMAKE_CURRENT_BINARY_DIR}/spotterConfigVersion.cmake
          DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/spotter)
endif()
