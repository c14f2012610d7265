#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <fstream>

#include "lewam/exporter/safetensors.h"
#include "tiny_checkpoint.h"

namespace lewam::exporter {
namespace {

std::string write_raw(const std::string& dir, const std::string& bytes) {
  const std::string p = dir + "/x.safetensors";
  std::ofstream(p, std::ios::binary) << bytes;
  return p;
}

std::string with_header(const std::string& json, const std::string& data) {
  std::string s(8, '\0');
  for (int i = 0; i < 8; ++i) s[i] = static_cast<char>(uint64_t(json.size()) >> (8 * i));
  return s + json + data;
}

TEST(Safetensors, ReadsF32Bf16F16AndIgnoresMetadata) {
  const std::string dir = test::temp_dir("st");
  const std::vector<float> v = {1.0f, -2.5f, 0.1f, 65504.0f / 4, 3.14159f, -0.0f};
  ASSERT_TRUE(test::write_safetensors(dir + "/a.safetensors", {{"a", "F32", {2, 3}, v},
                                                                {"b", "BF16", {6}, v},
                                                                {"c", "F16", {3, 2}, v}}));
  auto f = SafetensorsFile::open(dir + "/a.safetensors");
  ASSERT_TRUE(f.is_ok()) << f.message();
  EXPECT_EQ((*f)->tensors().size(), 3u);  // __metadata__ is not a tensor
  for (const char* n : {"a", "b", "c"}) {
    const StTensor* t = (*f)->find(n);
    ASSERT_NE(t, nullptr);
    EXPECT_TRUE(t->convertible);
    std::vector<float> out(t->elements);
    SafetensorsFile::to_f32(*t, out.data());
    for (size_t i = 0; i < v.size(); ++i) EXPECT_EQ(out[i], test::round_to(t->dtype, v[i])) << n << i;
  }
  EXPECT_EQ((*f)->find("a")->shape, (std::vector<uint64_t>{2, 3}));
  test::remove_tree(dir);
}

TEST(Safetensors, HalfPrecisionSpecialValues) {
  EXPECT_EQ(f16_to_f32(0x3c00), 1.0f);
  EXPECT_EQ(f16_to_f32(0xc000), -2.0f);
  EXPECT_EQ(f16_to_f32(0x0001), std::ldexp(1.0f, -24));  // smallest subnormal
  EXPECT_EQ(f16_to_f32(0x03ff), std::ldexp(1023.0f, -24));
  EXPECT_EQ(f16_to_f32(0x7bff), 65504.0f);
  EXPECT_TRUE(std::isinf(f16_to_f32(0x7c00)));
  EXPECT_TRUE(std::isnan(f16_to_f32(0x7e00)));
  EXPECT_TRUE(std::signbit(f16_to_f32(0x8000)));
}

TEST(Safetensors, MalformedFilesAreNamedErrors) {
  const std::string dir = test::temp_dir("stbad");
  struct Case {
    std::string bytes, want;
  };
  const Case cases[] = {
      {"abc", "truncated safetensors file"},
      {std::string("\xff\xff\xff\xff\x00\x00\x00\x00", 8) + "{}", "header length"},
      {with_header("{\"a\": {\"dtype\": \"F32\", \"shape\": [2], \"data_offsets\": [0, 8]}", ""), "malformed"},
      {with_header("{\"a\": {\"dtype\": \"F32\", \"shape\": [2], \"data_offsets\": [0, 8]}}", "1234"),
       "tensor 'a': data_offsets [0, 8) lie outside the data area of 4 bytes"},
      {with_header("{\"a\": {\"dtype\": \"F32\", \"shape\": [3], \"data_offsets\": [0, 8]}}", "12345678"),
       "tensor 'a': data_offsets span 8 bytes, but F32 shape needs 12"},
      {with_header("{\"a\": {\"dtype\": \"F32\", \"shape\": [-1], \"data_offsets\": [0, 8]}}", "12345678"),
       "non-negative integers"},
      {with_header("{\"a\": {\"dtype\": \"F32\", \"shape\": [2]}}", "12345678"), "data_offsets"},
      {with_header("[1, 2]", ""), "not a JSON object"},
      // Aliasing, overlapping and duplicate entries (one tensor's bytes exported under another name).
      {with_header("{\"a\": {\"dtype\": \"F32\", \"shape\": [2], \"data_offsets\": [0, 8]}, "
                   "\"b\": {\"dtype\": \"F32\", \"shape\": [2], \"data_offsets\": [0, 8]}}",
                   "12345678"),
       "tensors 'a' data_offsets [0, 8) and 'b' [0, 8) overlap"},
      {with_header("{\"a\": {\"dtype\": \"F32\", \"shape\": [2], \"data_offsets\": [0, 8]}, "
                   "\"b\": {\"dtype\": \"F32\", \"shape\": [2], \"data_offsets\": [4, 12]}}",
                   "123456789012"),
       "tensors 'a' data_offsets [0, 8) and 'b' [4, 12) overlap"},
      {with_header("{\"a\": {\"dtype\": \"F32\", \"shape\": [1], \"data_offsets\": [0, 4]}, "
                   "\"a\": {\"dtype\": \"F32\", \"shape\": [1], \"data_offsets\": [4, 8]}}",
                   "12345678"),
       "duplicate key \"a\" in object (top level)"},
      {with_header("{\"a\": {\"dtype\": \"F32\", \"dtype\": \"F16\", \"shape\": [1], \"data_offsets\": [0, 4]}}",
                   "1234"),
       "duplicate key \"dtype\" in object [\"a\"]"},
  };
  for (const auto& c : cases) {
    const std::string p = write_raw(dir, c.bytes);
    auto f = SafetensorsFile::open(p);
    ASSERT_FALSE(f.is_ok()) << c.want;
    EXPECT_NE(f.message().find(c.want), std::string::npos) << f.message();
    EXPECT_NE(f.message().find(p), std::string::npos) << f.message();
  }
  test::remove_tree(dir);
}

// Zero-size tensors own no bytes, so two of them at one offset are fine; adjacent tensors are fine.
TEST(Safetensors, EmptyAndAdjacentTensorsAreNotOverlaps) {
  const std::string dir = test::temp_dir("stok");
  const std::string p = write_raw(
      dir, with_header("{\"a\": {\"dtype\": \"F32\", \"shape\": [2], \"data_offsets\": [0, 8]}, "
                       "\"e\": {\"dtype\": \"F32\", \"shape\": [0], \"data_offsets\": [8, 8]}, "
                       "\"f\": {\"dtype\": \"F32\", \"shape\": [0], \"data_offsets\": [8, 8]}, "
                       "\"b\": {\"dtype\": \"F32\", \"shape\": [1], \"data_offsets\": [8, 12]}}",
                       "123456789012"));
  auto f = SafetensorsFile::open(p);
  EXPECT_TRUE(f.is_ok()) << f.message();
  test::remove_tree(dir);
}

}  // namespace
}  // namespace lewam::exporter
