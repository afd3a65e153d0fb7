#pragma once
// The one version source: CMake reads SPOTTER_VERSION_STRING from this file.
#define SPOTTER_VERSION_MAJOR 0
#define SPOTTER_VERSION_MINOR 3
#define SPOTTER_VERSION_PATCH 0
#define SPOTTER_VERSION_STRING "0.4.0"

namespace spotter {
inline constexpr const char* version_string = SPOTTER_VERSION_STRING;
}  // namespace spotter
