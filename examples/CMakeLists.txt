add_executable(spotter_demo 01_runtime_demo.cpp)
target_link_libraries(spotter_demo PRIVATE spotter::spotter spotter_warnings)
