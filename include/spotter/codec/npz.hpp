#pragma once
// numpy arrays on the wire: `.npy` files (dtype, shape, byte order, C order) and `.npz` archives of them (a zip,
// stored or deflated), as numpy's `savez` / `savez_compressed` write them and `np.load` reads them. The zip side is
// Debian's libzip; compiled in spotter::transport, so libzip stays out of users' headers. Every size is checked from
// the archive's central directory and the `.npy` header before anything is inflated or allocated.
#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "spotter/core/error.hpp"

namespace spotter::npz {

/// The element types the policy protocols use (numpy's bool, uint8, int32, int64, float32, float64).
enum class DType { boolean, u1, i4, i8, f4, f8 };

std::size_t item_size(DType dtype) noexcept;
/// numpy's descr of the little-endian type: "|b1", "|u1", "<i4", "<i8", "<f4", "<f8".
std::string_view descr(DType dtype) noexcept;
/// The type of a descr ("<f8", ">i4", "|u1", "=f4", "u1" ...) and whether its bytes are big-endian; an object,
/// structured, string or other type is an error naming it.
result<DType> parse_descr(std::string_view descr, bool* big_endian = nullptr);

/// Reverses the bytes of each element (big-endian data to the host's little-endian order).
void swap_bytes(std::string& bytes, DType dtype) noexcept;

/// An n-d array in C order, its bytes little-endian (a big-endian input is swapped on reading).
struct Array {
  DType dtype = DType::f8;
  std::vector<std::int64_t> shape;
  std::string bytes;

  std::int64_t elements() const noexcept;

  static Array from_bytes(DType dtype, std::vector<std::int64_t> shape, std::string bytes);
  static Array from_matrix(const Eigen::MatrixXd& m);  // float64, shape {rows, cols}
  static Array from_doubles(const std::vector<double>& v, std::vector<std::int64_t> shape);
  static Array from_text(std::string_view utf8);  // uint8[n]: how the protocols carry JSON metadata

  /// Element i as a double (any numeric dtype; bool as 0/1).
  double number(std::int64_t i) const noexcept;
  std::string_view text() const noexcept { return bytes; }
};

struct NamedArray {
  std::string name;  // without ".npy"
  Array array;
  bool read = true;  // false: listed in the archive but left unread (not among read_npz's `only`)
};

struct NpzLimits {
  std::size_t max_archive_bytes = 16u << 20;       // the compressed body
  std::size_t max_uncompressed_bytes = 64u << 20;  // all entries together, as the central directory declares them
  std::size_t max_entries = 64;
  std::size_t max_header_bytes = 4096;  // one .npy header
  std::size_t max_dims = 8;
};

/// One `.npy` file. Fortran order, object arrays and sizes that disagree with the shape are errors.
result<Array> parse_npy(std::string_view file, const NpzLimits& limits = {});
/// A `.npy` file of format version 1.0, header padded to 64 bytes as numpy pads it.
std::string format_npy(const Array& array);

/// The arrays of an `.npz` archive, in archive order. Names must be unique and end in ".npy". With `only`, the
/// entries not named there are checked against the limits and listed but not inflated (`read` false): a reply's
/// large optional arrays cost no memory when they are not used.
result<std::vector<NamedArray>> read_npz(std::string_view archive, const NpzLimits& limits = {},
                                         const std::vector<std::string_view>* only = nullptr);
/// An `.npz` archive: deflated at zlib level 1 (np.load reads it as it reads savez_compressed's) or stored (savez).
result<std::string> write_npz(const std::vector<NamedArray>& arrays, bool deflate = true);

/// The named array, or nullptr.
const Array* find(const std::vector<NamedArray>& arrays, std::string_view name) noexcept;

}  // namespace spotter::npz
