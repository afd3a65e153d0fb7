// Asio's implementation, compiled once for every user of spotter (SPOTTER_ASIO_SEPARATE_COMPILATION).
#include <asio/impl/src.hpp>
