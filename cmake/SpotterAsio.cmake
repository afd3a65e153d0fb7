# Standalone Asio (Debian's libasio-dev) ships no CMake config: wrap it in spotter::asio.
find_path(SPOTTER_ASIO_INCLUDE_DIR asio.hpp)
if(NOT SPOTTER_ASIO_INCLUDE_DIR)
  message(FATAL_ERROR "spotter: standalone Asio not found (on Debian: apt-get install libasio-dev)")
endif()
add_library(spotter_asio INTERFACE)
add_library(spotter::asio ALIAS spotter_asio)
set_target_properties(spotter_asio PROPERTIES EXPORT_NAME asio)
target_include_directories(spotter_asio SYSTEM INTERFACE ${SPOTTER_ASIO_INCLUDE_DIR})
target_compile_definitions(spotter_asio INTERFACE ASIO_STANDALONE ASIO_NO_DEPRECATED
  # clang with libstdc++: Asio does not detect coroutine support by itself.
  $<$<CXX_COMPILER_ID:Clang>:ASIO_HAS_CO_AWAIT=1 ASIO_HAS_STD_COROUTINE=1>)
target_link_libraries(spotter_asio INTERFACE Threads::Threads)

# Asio compiled once (ASIO_SEPARATE_COMPILATION; its implementation is in spotter::spotter) instead of in every
# translation unit: about 1 s and 40 MB less per translation unit that runs coroutines. Off by default when spotter
# is a subproject, because a project that compiles Asio's implementation itself would then have it twice.
option(SPOTTER_ASIO_SEPARATE_COMPILATION "Compile Asio once, in spotter::spotter" ${SPOTTER_IS_TOP_LEVEL})
if(SPOTTER_ASIO_SEPARATE_COMPILATION)
  target_compile_definitions(spotter_asio INTERFACE ASIO_SEPARATE_COMPILATION)
endif()
