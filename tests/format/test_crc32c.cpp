#include <gtest/gtest.h>

#include <cstring>
#include <random>
#include <vector>

#include "lewam/format/file_layout.h"
#include "lewam/format/weight_file.h"

namespace lewam::format {
namespace {

TEST(Crc32c, KnownVectors) {
  // RFC 3720 (iSCSI) appendix B.4 check values and the common "123456789" check value.
  EXPECT_EQ(crc32c("123456789", 9), 0xE3069283u);
  EXPECT_EQ(crc32c_table("123456789", 9), 0xE3069283u);
  std::vector<uint8_t> zeros(32, 0), ones(32, 0xff), inc(32), dec(32);
  for (int i = 0; i < 32; ++i) inc[i] = static_cast<uint8_t>(i), dec[i] = static_cast<uint8_t>(31 - i);
  EXPECT_EQ(crc32c(zeros.data(), 32), 0x8A9136AAu);
  EXPECT_EQ(crc32c(ones.data(), 32), 0x62A8AB43u);
  EXPECT_EQ(crc32c(inc.data(), 32), 0x46DD794Eu);
  EXPECT_EQ(crc32c(dec.data(), 32), 0x113FDB5Cu);
  EXPECT_EQ(crc32c(nullptr, 0), 0u);
}

TEST(Crc32c, HardwarePathMatchesTableAtEveryAlignmentAndLength) {
  std::mt19937 rng(7);
  std::vector<uint8_t> buf(110000);
  for (auto& b : buf) b = static_cast<uint8_t>(rng());
  for (size_t off = 0; off < 9; ++off)
    for (size_t len : {0, 1, 3, 7, 8, 9, 15, 16, 17, 63, 64, 65, 1000, 4096, 24575, 24576, 24577, 50000, 100000})
      EXPECT_EQ(crc32c(buf.data() + off, len), crc32c_table(buf.data() + off, len)) << crc32c_impl() << off << "/" << len;
}

TEST(Crc32c, ChainingAndCombine) {
  std::mt19937 rng(11);
  std::vector<uint8_t> buf(10000);
  for (auto& b : buf) b = static_cast<uint8_t>(rng());
  const uint32_t whole = crc32c(buf.data(), buf.size());
  for (size_t cut : {0, 1, 100, 4096, 9999, 10000}) {
    const uint32_t a = crc32c(buf.data(), cut);
    const uint32_t b = crc32c(buf.data() + cut, buf.size() - cut);
    EXPECT_EQ(crc32c(buf.data() + cut, buf.size() - cut, a), whole) << cut;
    EXPECT_EQ(crc32c_combine(a, b, buf.size() - cut), whole) << cut;
  }
}

}  // namespace
}  // namespace lewam::format
