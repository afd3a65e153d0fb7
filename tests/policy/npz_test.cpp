// The NPZ codec against numpy itself (both ways), and every malformed input it must refuse before inflating.
#include <zip.h>
#include <catch2/catch.hpp>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "policy/python_server.hpp"
#include "spotter/codec/json.hpp"
#include "spotter/codec/npz.hpp"
#include "spotter/io/read_file.hpp"

using namespace spotter;
using namespace spotter::npz;

namespace {

std::string temp_dir(const std::string& name) {
  const auto dir = std::filesystem::temp_directory_path() / ("spotter-npz-" + name + "-" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  return dir.string();
}

std::string read_bytes(const std::string& path) {
  auto text = io::read_text(path, 64u << 20);
  REQUIRE(text.has_value());
  return *text;
}

std::vector<double> numbers(const Array& a) {
  std::vector<double> out;
  for (std::int64_t i = 0; i < a.elements(); ++i) out.push_back(a.number(i));
  return out;
}

/// A zip written by libzip with the given entries (name -> bytes), stored.
std::string zip_of(const std::vector<std::pair<std::string, std::string>>& entries) {
  zip_error_t error;
  zip_error_init(&error);
  zip_source_t* target = zip_source_buffer_create(nullptr, 0, 0, &error);
  zip_t* z = zip_open_from_source(target, ZIP_TRUNCATE, &error);
  zip_source_keep(target);
  for (const auto& [name, bytes] : entries) {
    zip_source_t* s = zip_source_buffer(z, bytes.data(), bytes.size(), 0);
    const auto index = zip_file_add(z, name.c_str(), s, 0);
    zip_set_file_compression(z, static_cast<zip_uint64_t>(index), ZIP_CM_STORE, 0);
  }
  zip_close(z);
  zip_stat_t st;
  zip_source_stat(target, &st);
  std::string out(static_cast<std::size_t>(st.size), '\0');
  zip_source_open(target);
  zip_source_read(target, out.data(), out.size());
  zip_source_close(target);
  zip_source_free(target);
  return out;
}

std::string npy_with_header(const std::string& header_dict, const std::string& data) {
  std::string header = header_dict;
  while ((10 + header.size() + 1) % 64 != 0) header += ' ';
  header += '\n';
  std::string file = "\x93NUMPY\x01";
  file += '\0';
  file += static_cast<char>(header.size() & 0xff);
  file += static_cast<char>(header.size() >> 8);
  return file + header + data;
}

}  // namespace

TEST_CASE("archives numpy wrote (savez and savez_compressed) read with every dtype, shape and byte order",
          "[policy][npz]") {
  const std::string dir = temp_dir("from-numpy");
  test::run_python("npz_tool.py", {"write", dir});
  for (const char* file : {"numpy_compressed.npz", "numpy_stored.npz"}) {
    CAPTURE(file);
    auto arrays = read_npz(read_bytes(dir + "/" + file));
    REQUIRE(arrays.has_value());
    REQUIRE(arrays->size() == 9);
    const Array* flags = find(*arrays, "flags");
    REQUIRE(flags != nullptr);
    CHECK(flags->dtype == DType::boolean);
    CHECK(flags->shape == std::vector<std::int64_t>{2, 3});
    CHECK(numbers(*flags) == std::vector<double>{1, 0, 1, 0, 0, 1});
    CHECK(numbers(*find(*arrays, "bytes")) == std::vector<double>{0, 1, 127, 255});
    CHECK(find(*arrays, "int32")->dtype == DType::i4);
    CHECK(numbers(*find(*arrays, "int32")) == std::vector<double>{-5, 7, 2147483647.0, -2147483648.0});
    CHECK(numbers(*find(*arrays, "int64")) == std::vector<double>{1099511627776.0, -3, 0});
    CHECK(find(*arrays, "float32")->dtype == DType::f4);
    CHECK(numbers(*find(*arrays, "float32")) == std::vector<double>{0.5, -1.25, static_cast<double>(3.0e-3f), 1.0e6});
    const Array* f8 = find(*arrays, "float64");
    CHECK(f8->shape == std::vector<std::int64_t>{2, 3, 4});
    CHECK(f8->number(23) == 11.5);
    CHECK(numbers(*find(*arrays, "big_endian")) == std::vector<double>{1.5, -2.0, 1e-300});  // swapped on reading
    CHECK(find(*arrays, "scalar")->shape.empty());
    CHECK(find(*arrays, "scalar")->number(0) == 3.25);
    CHECK(find(*arrays, "empty")->shape == std::vector<std::int64_t>{0, 3});
    CHECK(find(*arrays, "empty")->elements() == 0);
  }
  std::filesystem::remove_all(dir);
}

TEST_CASE("archives the codec writes load in numpy with the same dtypes, shapes and values", "[policy][npz]") {
  const std::string dir = temp_dir("to-numpy");
  std::vector<NamedArray> arrays;
  arrays.push_back({"flags", Array::from_bytes(DType::boolean, {3}, std::string("\1\0\1", 3))});
  arrays.push_back(
      {"image", Array::from_bytes(DType::u1, {2, 2, 3}, std::string("\0\1\2\3\4\5\6\7\x08\x09\x0a\xff", 12))});
  std::int32_t i4[] = {-7, 1 << 30};
  arrays.push_back({"int32", Array::from_bytes(DType::i4, {2}, std::string(reinterpret_cast<char*>(i4), sizeof i4))});
  std::int64_t i8[] = {-(1LL << 50), 9};
  arrays.push_back(
      {"int64", Array::from_bytes(DType::i8, {1, 2}, std::string(reinterpret_cast<char*>(i8), sizeof i8))});
  float f4[] = {0.25f, -8.5f, 1e-7f};
  arrays.push_back({"float32", Array::from_bytes(DType::f4, {3}, std::string(reinterpret_cast<char*>(f4), sizeof f4))});
  Eigen::MatrixXd m(2, 3);
  m << 1, 2, 3, 4, 5, 6.5;
  arrays.push_back({"matrix", Array::from_matrix(m)});  // row-major on the wire
  arrays.push_back({"scalar", Array::from_doubles({-0.125}, {})});
  arrays.push_back({"__metadata__", Array::from_text(R"({"protocol_version":2})")});
  for (const bool deflate : {true, false}) {
    CAPTURE(deflate);
    auto archive = write_npz(arrays, deflate);
    REQUIRE(archive.has_value());
    const std::string path = dir + (deflate ? "/deflated.npz" : "/stored.npz");
    std::ofstream(path, std::ios::binary) << *archive;
    auto dumped = json::parse(test::run_python("npz_tool.py", {"dump", path}));
    REQUIRE(dumped.has_value());
    const auto expect = [&](const char* name, const char* dtype, std::vector<double> shape,
                            std::vector<double> values) {
      CAPTURE(name);
      const json::Value* a = dumped->find(name);
      REQUIRE(a != nullptr);
      CHECK(a->find("dtype")->string() == dtype);
      std::vector<double> got_shape, got_values;
      for (const auto& v : a->find("shape")->array()) got_shape.push_back(v.number());
      for (const auto& v : a->find("values")->array()) got_values.push_back(v.number());
      CHECK(got_shape == shape);
      CHECK(got_values == values);
    };
    expect("flags", "|b1", {3}, {1, 0, 1});
    expect("image", "|u1", {2, 2, 3}, {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 255});
    expect("int32", "<i4", {2}, {-7, 1 << 30});
    expect("int64", "<i8", {1, 2}, {-static_cast<double>(1LL << 50), 9});
    expect("float32", "<f4", {3}, {0.25, -8.5, static_cast<double>(1e-7f)});
    expect("matrix", "<f8", {2, 3}, {1, 2, 3, 4, 5, 6.5});
    expect("scalar", "<f8", {}, {-0.125});
    // And back through the codec itself.
    auto again = read_npz(*archive);
    REQUIRE(again.has_value());
    CHECK(find(*again, "__metadata__")->text() == R"({"protocol_version":2})");
    CHECK(numbers(*find(*again, "matrix")) == std::vector<double>{1, 2, 3, 4, 5, 6.5});
  }
  std::filesystem::remove_all(dir);
}

TEST_CASE("malformed archives and .npy files are refused with errors that say what is wrong", "[policy][npz]") {
  const auto refused = [](const std::string& archive, const std::string& words, NpzLimits limits = {}) {
    INFO("expected: " << words);
    auto arrays = read_npz(archive, limits);
    REQUIRE_FALSE(arrays.has_value());
    CAPTURE(arrays.error().message);
    CHECK(arrays.error().code == errc::invalid_input);
    CHECK_THAT(arrays.error().message, Catch::Contains(words));
  };
  const std::string good_npy = format_npy(Array::from_doubles({1, 2, 3}, {3}));
  auto good = write_npz({{"a", Array::from_doubles({1, 2, 3}, {3})}}, true);
  REQUIRE(good.has_value());

  refused("", "empty");
  refused("PK\3\4 not really a zip", "not a readable zip archive");
  refused(good->substr(0, good->size() / 2), "not a readable zip archive");  // truncated: no central directory
  refused(*good, "the limit is 10", NpzLimits{.max_archive_bytes = 10});
  refused(zip_of({{"a.npy", good_npy}, {"b.npy", good_npy}, {"c.npy", good_npy}}), "3 entries (the limit is 2)",
          NpzLimits{.max_entries = 2});
  // Two entries of one name (libzip will not write that: rename the second in the bytes, local and central header).
  std::string twice = zip_of({{"a.npy", good_npy}, {"b.npy", good_npy}});
  for (auto at = twice.find("b.npy"); at != std::string::npos; at = twice.find("b.npy")) twice[at] = 'a';
  refused(twice, "File already exists");  // libzip's own check (read_npz checks names too)
  refused(zip_of({{"a.txt", "hello"}}), "is not a .npy file");
  refused(zip_of({{"a.npy", std::string("\x93NUMPY\x02\0\0\0", 10)}}), "truncated .npy header");
  refused(zip_of({{"a.npy",
                   npy_with_header("{'descr': '|O', 'fortran_order': False, 'shape': (2,), }", "xxxxxxxxxxxxxxxx")}}),
          "object arrays are refused");
  refused(zip_of({{"a.npy", npy_with_header("{'descr': '<f8', 'fortran_order': True, 'shape': (2, 2), }",
                                            std::string(32, '\0'))}}),
          "Fortran-order arrays are refused");
  refused(zip_of({{"a.npy", npy_with_header("{'descr': [('x', '<f8')], 'fortran_order': False, 'shape': (1,), }",
                                            std::string(8, '\0'))}}),
          "structured dtypes are refused");
  refused(zip_of({{"a.npy", npy_with_header("{'descr': '<c16', 'fortran_order': False, 'shape': (1,), }",
                                            std::string(16, '\0'))}}),
          "unsupported dtype '<c16'");
  refused(zip_of({{"a.npy", npy_with_header("{'descr': '<f8', 'fortran_order': False, 'shape': (3,), }",
                                            std::string(16, '\0'))}}),
          "the .npy data is 16 bytes; its shape and dtype need 24");
  refused(zip_of({{"a.npy", npy_with_header("{'descr': '<f8', 'fortran_order': False, 'shape': (4294967296, "
                                            "4294967296, 4294967296), }",
                                            "")}}),
          "overflows");
  refused(zip_of({{"a.npy", npy_with_header("{'descr': '<f8', 'shape': (1,), }", std::string(8, '\0'))}}),
          "lacks descr, fortran_order or shape");
  refused(zip_of({{"a.npy", std::string("\x93NUMPY\x01\0\xff\xff", 10) + std::string(70000, ' ')}}),
          "header is 65535 bytes");

  // A zip bomb: 80 MB of zeros deflated to about 80 KB; refused from its directory entry, before inflating.
  const std::string zeros(80u << 20, '\0');
  std::vector<NamedArray> big{
      {"zeros", Array::from_bytes(DType::u1, {static_cast<std::int64_t>(zeros.size())}, zeros)}};
  auto bomb = write_npz(big, true);
  REQUIRE(bomb.has_value());
  CHECK(bomb->size() < (1u << 20));
  refused(*bomb, "inflates to more than 67108864 bytes");
  // A corrupted byte of deflated data (after the 30-byte local header and the name "a.npy"): inflate or the CRC
  // check fails, and the error names the entry.
  std::string corrupt = *good;
  corrupt[38] = static_cast<char>(corrupt[38] ^ 0x55);
  refused(corrupt, "'a' is corrupt or truncated");
}
