#include "spotter/runtime/clock.hpp"
#include "support.hpp"
