// .npy and .npz over Debian's libzip. Reading checks every declared size against the limits before inflating, and
// reads at most the declared size plus one byte, so an archive that lies about its sizes cannot inflate past them.
#include "spotter/codec/npz.hpp"

#include <fmt/format.h>
#include <zip.h>

#include <algorithm>
#include <bit>
#include <charconv>
#include <cstring>
#include <limits>
#include <memory>

namespace spotter::npz {

std::size_t item_size(DType dtype) noexcept {
  switch (dtype) {
    case DType::boolean:
    case DType::u1:
      return 1;
    case DType::i4:
    case DType::f4:
      return 4;
    case DType::i8:
    case DType::f8:
      return 8;
  }
  return 1;
}

std::string_view descr(DType dtype) noexcept {
  switch (dtype) {
    case DType::boolean:
      return "|b1";
    case DType::u1:
      return "|u1";
    case DType::i4:
      return "<i4";
    case DType::i8:
      return "<i8";
    case DType::f4:
      return "<f4";
    case DType::f8:
      return "<f8";
  }
  return "|u1";
}

result<DType> parse_descr(std::string_view text, bool* big_endian) {
  std::string_view type = text;
  bool big = false;
  if (!type.empty() && (type[0] == '<' || type[0] == '>' || type[0] == '|' || type[0] == '=')) {
    big = type[0] == '>';
    type.remove_prefix(1);
  }
  static_assert(std::endian::native == std::endian::little, "spotter's array codec assumes a little-endian host");
  DType dtype{};
  if (type == "b1" || type == "?")
    dtype = DType::boolean;
  else if (type == "u1")
    dtype = DType::u1;
  else if (type == "i4")
    dtype = DType::i4;
  else if (type == "i8")
    dtype = DType::i8;
  else if (type == "f4")
    dtype = DType::f4;
  else if (type == "f8")
    dtype = DType::f8;
  else if (type == "O" || type.starts_with("O"))
    return fail(errc::invalid_input, "object arrays are refused (they would need pickle)");
  else
    return fail(errc::invalid_input, fmt::format("unsupported dtype '{}' (bool, u1, i4, i8, f4 and f8 are)",
                                                 std::string(text.substr(0, 32))));
  if (big_endian != nullptr) *big_endian = big && item_size(dtype) > 1;
  return dtype;
}

void swap_bytes(std::string& bytes, DType dtype) noexcept {
  const std::size_t item = item_size(dtype);
  for (std::size_t i = 0; i + item <= bytes.size(); i += item)
    std::reverse(bytes.begin() + static_cast<std::ptrdiff_t>(i), bytes.begin() + static_cast<std::ptrdiff_t>(i + item));
}

std::int64_t Array::elements() const noexcept {
  std::int64_t n = 1;
  for (const std::int64_t d : shape) n *= d;
  return n;
}

Array Array::from_bytes(DType dtype, std::vector<std::int64_t> shape, std::string bytes) {
  Array a;
  a.dtype = dtype;
  a.shape = std::move(shape);
  a.bytes = std::move(bytes);
  return a;
}

Array Array::from_matrix(const Eigen::MatrixXd& m) {
  std::vector<double> row_major(static_cast<std::size_t>(m.size()));
  for (Eigen::Index r = 0; r < m.rows(); ++r)
    for (Eigen::Index c = 0; c < m.cols(); ++c) row_major[static_cast<std::size_t>(r * m.cols() + c)] = m(r, c);
  return from_doubles(row_major, {m.rows(), m.cols()});
}

Array Array::from_doubles(const std::vector<double>& v, std::vector<std::int64_t> shape) {
  std::string bytes(v.size() * sizeof(double), '\0');
  if (!v.empty()) std::memcpy(bytes.data(), v.data(), bytes.size());
  return from_bytes(DType::f8, std::move(shape), std::move(bytes));
}

Array Array::from_text(std::string_view utf8) {
  return from_bytes(DType::u1, {static_cast<std::int64_t>(utf8.size())}, std::string(utf8));
}

double Array::number(std::int64_t i) const noexcept {
  const char* p = bytes.data() + static_cast<std::size_t>(i) * item_size(dtype);
  switch (dtype) {
    case DType::boolean:
      return *p != 0 ? 1.0 : 0.0;
    case DType::u1:
      return static_cast<double>(static_cast<std::uint8_t>(*p));
    case DType::i4: {
      std::int32_t v = 0;
      std::memcpy(&v, p, sizeof v);
      return static_cast<double>(v);
    }
    case DType::i8: {
      std::int64_t v = 0;
      std::memcpy(&v, p, sizeof v);
      return static_cast<double>(v);
    }
    case DType::f4: {
      float v = 0;
      std::memcpy(&v, p, sizeof v);
      return static_cast<double>(v);
    }
    case DType::f8: {
      double v = 0;
      std::memcpy(&v, p, sizeof v);
      return v;
    }
  }
  return 0;
}

// ---- .npy -------------------------------------------------------------------------------------------------

namespace {

constexpr std::string_view npy_magic = "\x93NUMPY";

/// The header's Python dict literal: {'descr': '<f8', 'fortran_order': False, 'shape': (3, 4), }
struct HeaderParser {
  std::string_view text;
  std::size_t at = 0;

  void skip_space() {
    while (at < text.size() && (text[at] == ' ' || text[at] == '\t' || text[at] == '\n')) ++at;
  }
  bool eat(char c) {
    skip_space();
    if (at < text.size() && text[at] == c) {
      ++at;
      return true;
    }
    return false;
  }
  std::optional<std::string_view> quoted() {
    skip_space();
    if (at >= text.size() || (text[at] != '\'' && text[at] != '"')) return std::nullopt;
    const char quote = text[at++];
    const std::size_t start = at;
    while (at < text.size() && text[at] != quote) ++at;
    if (at >= text.size()) return std::nullopt;
    return text.substr(start, at++ - start);
  }
  std::optional<std::string_view> word() {
    skip_space();
    const std::size_t start = at;
    while (at < text.size() && std::isalpha(static_cast<unsigned char>(text[at]))) ++at;
    if (at == start) return std::nullopt;
    return text.substr(start, at - start);
  }
  std::optional<std::int64_t> integer() {
    skip_space();
    std::int64_t v = 0;
    const auto [end, ec] = std::from_chars(text.data() + at, text.data() + text.size(), v);
    if (ec != std::errc{} || v < 0) return std::nullopt;
    at = static_cast<std::size_t>(end - text.data());
    if (at < text.size() && text[at] == 'L') ++at;  // Python 2 longs
    return v;
  }
};

/// The array the header describes (no data yet); `big_endian` tells whether its data must be swapped.
result<Array> parse_header(std::string_view header, const NpzLimits& limits, bool& big_endian) {
  HeaderParser p{header};
  std::optional<std::string_view> descr_text;
  std::optional<bool> fortran;
  std::optional<std::vector<std::int64_t>> shape;
  if (!p.eat('{')) return fail(errc::invalid_input, "the .npy header is not a dict");
  while (!p.eat('}')) {
    const auto key = p.quoted();
    if (!key || !p.eat(':')) return fail(errc::invalid_input, "the .npy header has a malformed key");
    if (*key == "descr") {
      descr_text = p.quoted();
      if (!descr_text) return fail(errc::invalid_input, "structured dtypes are refused (descr is not a string)");
    } else if (*key == "fortran_order") {
      const auto w = p.word();
      if (!w || (*w != "True" && *w != "False"))
        return fail(errc::invalid_input, "the .npy header's fortran_order is not True or False");
      fortran = *w == "True";
    } else if (*key == "shape") {
      if (!p.eat('(')) return fail(errc::invalid_input, "the .npy header's shape is not a tuple");
      std::vector<std::int64_t> dims;
      while (!p.eat(')')) {
        const auto d = p.integer();
        if (!d) return fail(errc::invalid_input, "the .npy header's shape holds something other than a size");
        dims.push_back(*d);
        if (dims.size() > limits.max_dims)
          return fail(errc::invalid_input, fmt::format("the array has more than {} dimensions", limits.max_dims));
        if (!p.eat(',') && (p.skip_space(), p.at >= p.text.size() || p.text[p.at] != ')'))
          return fail(errc::invalid_input, "the .npy header's shape is malformed");
      }
      shape = std::move(dims);
    } else {
      return fail(errc::invalid_input, fmt::format("the .npy header has an unknown key '{}'", *key));
    }
    if (!p.eat(',') && (p.skip_space(), p.at >= p.text.size() || p.text[p.at] != '}'))
      return fail(errc::invalid_input, "the .npy header is malformed");
  }
  if (!descr_text || !fortran || !shape)
    return fail(errc::invalid_input, "the .npy header lacks descr, fortran_order or shape");
  if (*fortran) return fail(errc::invalid_input, "Fortran-order arrays are refused (write them C-contiguous)");
  auto dtype = parse_descr(*descr_text, &big_endian);
  if (!dtype) return unexpected{dtype.error()};
  Array a;
  a.dtype = *dtype;
  a.shape = std::move(*shape);
  return a;
}

/// parse_npy, taking the data from `owned` (the file's own buffer) instead of copying it when it is given.
result<Array> parse_npy_from(std::string_view file, const NpzLimits& limits, std::string* owned);

}  // namespace

result<Array> parse_npy(std::string_view file, const NpzLimits& limits) {
  return parse_npy_from(file, limits, nullptr);
}

namespace {
result<Array> parse_npy_from(std::string_view file, const NpzLimits& limits, std::string* owned) {
  if (file.size() < 10 || file.substr(0, 6) != npy_magic)
    return fail(errc::invalid_input, "not a .npy file (no magic)");
  const auto major = static_cast<unsigned char>(file[6]);
  std::size_t header_len = 0, offset = 0;
  if (major == 1) {
    header_len = static_cast<unsigned char>(file[8]) | static_cast<std::size_t>(static_cast<unsigned char>(file[9]))
                                                           << 8;
    offset = 10;
  } else if (major == 2 || major == 3) {
    if (file.size() < 12) return fail(errc::invalid_input, "truncated .npy header");
    for (int i = 3; i >= 0; --i) header_len = header_len << 8 | static_cast<unsigned char>(file[8 + i]);
    offset = 12;
  } else {
    return fail(errc::invalid_input, fmt::format("unsupported .npy format version {}", major));
  }
  if (header_len > limits.max_header_bytes)
    return fail(errc::invalid_input,
                fmt::format("the .npy header is {} bytes (the limit is {})", header_len, limits.max_header_bytes));
  if (file.size() < offset + header_len) return fail(errc::invalid_input, "truncated .npy header");
  bool big = false;
  auto array = parse_header(file.substr(offset, header_len), limits, big);
  if (!array) return array;
  // The size the shape implies, without overflow.
  std::uint64_t count = 1;
  for (const std::int64_t d : array->shape) {
    if (d != 0 && count > std::numeric_limits<std::uint64_t>::max() / static_cast<std::uint64_t>(d))
      return fail(errc::invalid_input, "the array's shape overflows");
    count *= static_cast<std::uint64_t>(d);
  }
  const std::uint64_t item = item_size(array->dtype);
  if (count > std::numeric_limits<std::uint64_t>::max() / item)
    return fail(errc::invalid_input, "the array's shape overflows");
  const std::string_view data = file.substr(offset + header_len);
  if (data.size() != count * item)
    return fail(errc::invalid_input,
                fmt::format("the .npy data is {} bytes; its shape and dtype need {}", data.size(), count * item));
  if (owned != nullptr) {  // the header moves out of the buffer in place: a large array is never held twice
    owned->erase(0, offset + header_len);
    array->bytes = std::move(*owned);
  } else {
    array->bytes.assign(data);
  }
  if (big) swap_bytes(array->bytes, array->dtype);
  return array;
}
}  // namespace

std::string format_npy(const Array& array) {
  std::string shape;
  for (const std::int64_t d : array.shape) shape += fmt::format("{}, ", d);
  if (array.shape.size() > 1) shape.resize(shape.size() - 2);  // (3,) keeps its comma; (3, 4) does not
  if (array.shape.size() == 1) shape.pop_back();
  std::string header =
      fmt::format("{{'descr': '{}', 'fortran_order': False, 'shape': ({}), }}", descr(array.dtype), shape);
  const std::size_t unpadded = npy_magic.size() + 4 + header.size() + 1;
  header.append((64 - unpadded % 64) % 64, ' ');
  header += '\n';
  std::string file(npy_magic);
  file += '\x01';
  file += '\x00';
  file += static_cast<char>(header.size() & 0xff);
  file += static_cast<char>(header.size() >> 8);
  file += header;
  file += array.bytes;
  return file;
}

// ---- .npz -------------------------------------------------------------------------------------------------

namespace {

struct ArchiveCloser {
  void operator()(zip_t* z) const noexcept { zip_discard(z); }
};
struct FileCloser {
  void operator()(zip_file_t* f) const noexcept { zip_fclose(f); }
};

std::string zip_message(zip_error_t* e) {
  std::string s = zip_error_strerror(e);
  zip_error_fini(e);
  return s;
}

}  // namespace

result<std::vector<NamedArray>> read_npz(std::string_view archive, const NpzLimits& limits,
                                         const std::vector<std::string_view>* only) {
  if (archive.size() > limits.max_archive_bytes)
    return fail(errc::invalid_input,
                fmt::format("the archive is {} bytes (the limit is {})", archive.size(), limits.max_archive_bytes));
  if (archive.empty()) return fail(errc::invalid_input, "the archive is empty");
  zip_error_t error;
  zip_error_init(&error);
  zip_source_t* source = zip_source_buffer_create(archive.data(), archive.size(), 0, &error);
  if (source == nullptr) return fail(errc::invalid_input, "cannot read the archive: " + zip_message(&error));
  std::unique_ptr<zip_t, ArchiveCloser> zip(zip_open_from_source(source, ZIP_RDONLY | ZIP_CHECKCONS, &error));
  if (!zip) {
    zip_source_free(source);
    return fail(errc::invalid_input, "not a readable zip archive: " + zip_message(&error));
  }
  zip_error_fini(&error);
  const zip_int64_t entries = zip_get_num_entries(zip.get(), 0);
  if (entries < 0 || static_cast<std::uint64_t>(entries) > limits.max_entries)
    return fail(errc::invalid_input,
                fmt::format("the archive has {} entries (the limit is {})", entries, limits.max_entries));
  // Every declared size first: nothing is inflated before the whole archive is known to fit the limits.
  std::vector<zip_stat_t> stats(static_cast<std::size_t>(entries));
  std::uint64_t total = 0;
  for (zip_int64_t i = 0; i < entries; ++i) {
    zip_stat_t& st = stats[static_cast<std::size_t>(i)];
    if (zip_stat_index(zip.get(), static_cast<zip_uint64_t>(i), 0, &st) != 0 || (st.valid & ZIP_STAT_SIZE) == 0 ||
        (st.valid & ZIP_STAT_NAME) == 0)
      return fail(errc::invalid_input, fmt::format("entry {} of the archive is unreadable", i));
    total += st.size;
    if (st.size > limits.max_uncompressed_bytes || total > limits.max_uncompressed_bytes)
      return fail(errc::invalid_input,
                  fmt::format("the archive inflates to more than {} bytes (entry '{}' declares {})",
                              limits.max_uncompressed_bytes, st.name, st.size));
  }
  std::vector<NamedArray> arrays;
  for (zip_int64_t i = 0; i < entries; ++i) {
    const zip_stat_t& st = stats[static_cast<std::size_t>(i)];
    std::string_view name = st.name;
    if (!name.ends_with(".npy"))
      return fail(errc::invalid_input, fmt::format("entry '{}' is not a .npy file", std::string(name.substr(0, 128))));
    name.remove_suffix(4);
    if (find(arrays, name) != nullptr)
      return fail(errc::invalid_input, fmt::format("the archive holds '{}' twice", std::string(name)));
    if (only != nullptr && std::find(only->begin(), only->end(), name) == only->end()) {
      arrays.push_back(NamedArray{std::string(name), Array{}, false});  // named, counted, not inflated
      continue;
    }
    std::unique_ptr<zip_file_t, FileCloser> file(zip_fopen_index(zip.get(), static_cast<zip_uint64_t>(i), 0));
    if (!file)
      return fail(errc::invalid_input, fmt::format("cannot open '{}': {}", std::string(name), zip_strerror(zip.get())));
    std::string bytes(static_cast<std::size_t>(st.size) + 1, '\0');  // one more: a lie about the size shows
    std::size_t got = 0;
    while (got < bytes.size()) {
      const zip_int64_t n = zip_fread(file.get(), bytes.data() + got, bytes.size() - got);
      if (n < 0)
        return fail(errc::invalid_input,
                    fmt::format("'{}' is corrupt or truncated: {}", std::string(name), zip_file_strerror(file.get())));
      if (n == 0) break;
      got += static_cast<std::size_t>(n);
    }
    if (got != st.size)
      return fail(errc::invalid_input, fmt::format("'{}' holds {} bytes, not the {} its directory entry declares",
                                                   std::string(name), got, st.size));
    bytes.resize(got);
    const std::string_view file_view = bytes;
    auto array = parse_npy_from(file_view, limits, &bytes);
    if (!array) return fail(errc::invalid_input, fmt::format("'{}': {}", std::string(name), array.error().message));
    arrays.push_back(NamedArray{std::string(name), std::move(*array)});
  }
  return arrays;
}

result<std::string> write_npz(const std::vector<NamedArray>& arrays, bool deflate) {
  zip_error_t error;
  zip_error_init(&error);
  zip_source_t* target = zip_source_buffer_create(nullptr, 0, 0, &error);
  if (target == nullptr) return fail(errc::adapter_failure, "cannot make an archive: " + zip_message(&error));
  zip_t* zip = zip_open_from_source(target, ZIP_TRUNCATE, &error);
  if (zip == nullptr) {
    zip_source_free(target);
    return fail(errc::adapter_failure, "cannot make an archive: " + zip_message(&error));
  }
  zip_error_fini(&error);
  zip_source_keep(target);         // read it back after zip_close
  std::vector<std::string> files;  // alive until zip_close, which reads them
  files.reserve(arrays.size());
  for (const NamedArray& named : arrays) {
    files.push_back(format_npy(named.array));
    zip_source_t* entry = zip_source_buffer(zip, files.back().data(), files.back().size(), 0);
    const std::string name = named.name + ".npy";
    const zip_int64_t index = entry == nullptr ? -1 : zip_file_add(zip, name.c_str(), entry, ZIP_FL_ENC_UTF_8);
    // Level 1: libzip's default level took 16 ms to level 1's 11 for three camera images here, and was no smaller.
    if (index < 0 || zip_set_file_compression(zip, static_cast<zip_uint64_t>(index),
                                              deflate ? ZIP_CM_DEFLATE : ZIP_CM_STORE, 1) != 0) {
      std::string message = zip_strerror(zip);
      if (entry != nullptr && index < 0) zip_source_free(entry);
      zip_discard(zip);
      zip_source_free(target);
      return fail(errc::adapter_failure, fmt::format("cannot add '{}' to the archive: {}", name, message));
    }
  }
  if (zip_close(zip) != 0) {
    std::string message = zip_strerror(zip);
    zip_discard(zip);
    zip_source_free(target);
    return fail(errc::adapter_failure, "cannot write the archive: " + message);
  }
  std::string out;
  zip_stat_t st;
  if (zip_source_stat(target, &st) == 0 && zip_source_open(target) == 0) {
    out.resize(static_cast<std::size_t>(st.size));
    const zip_int64_t n = zip_source_read(target, out.data(), out.size());
    zip_source_close(target);
    if (n != static_cast<zip_int64_t>(out.size())) out.clear();
  }
  zip_source_free(target);
  if (out.empty() && !arrays.empty()) return fail(errc::adapter_failure, "cannot read the written archive back");
  return out;
}

const Array* find(const std::vector<NamedArray>& arrays, std::string_view name) noexcept {
  for (const auto& a : arrays)
    if (a.name == name) return &a.array;
  return nullptr;
}

}  // namespace spotter::npz
