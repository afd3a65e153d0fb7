#pragma once
// Every adapter operation is a coroutine on an Asio executor.
#include <asio/awaitable.hpp>

#include "spotter/core/error.hpp"

namespace spotter {
template <class T>
using task = asio::awaitable<T>;
}  // namespace spotter
