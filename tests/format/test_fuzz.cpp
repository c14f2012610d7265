// Random corruption of a valid tiny file: open() must return an error or a file whose every tensor lies inside the
// mapping, and never crash (the asan preset runs this under ASan + UBSan).
#include <gtest/gtest.h>

#include <cstdio>
#include <random>

#include "lewam/format/file_layout.h"
#include "lewam/format/weight_file.h"
#include "tiny_file.h"

namespace lewam::format {
namespace {

TEST(WeightFileFuzz, RandomByteFlipsNeverCrash) {
  const std::string good = test::temp_path("fuzz_src"), bad = test::temp_path("fuzz");
  test::write_tiny_file(good, test::tiny_config());
  const std::vector<uint8_t> base = test::read_bytes(good);
  const uint64_t dir_off = load_u64(base.data() + hdr::directory_offset);
  std::mt19937_64 rng(2026);
  int opened = 0, rejected = 0;
  for (int iter = 0; iter < 500; ++iter) {
    std::vector<uint8_t> b = base;
    const int flips = 1 + static_cast<int>(rng() % 4);
    for (int k = 0; k < flips; ++k) {
      // Bias toward the metadata (header, config, directory), where the parsing happens.
      size_t pos;
      switch (rng() % 4) {
        case 0: pos = rng() % kHeaderBytes; break;
        case 1: pos = kHeaderBytes + rng() % kConfigBytesV1; break;
        case 2: pos = dir_off + rng() % (b.size() - dir_off); break;
        default: pos = rng() % b.size();
      }
      b[pos] ^= static_cast<uint8_t>(1u << (rng() % 8));
    }
    if (iter % 7 == 3) b.resize(rng() % b.size());  // and some truncations
    // Half the time re-seal the metadata checksums so the structural checks behind them are exercised too.
    if (iter % 2 == 0 && b.size() >= kHeaderBytes + kConfigBytesV1) test::reseal_metadata(b);
    test::write_bytes(bad, b);
    OpenOptions o;
    o.verify_checksums = (iter % 3 != 0);
    auto r = WeightFile::open(bad, o);
    if (!r.is_ok()) {
      ++rejected;
      EXPECT_FALSE(r.message().empty());
      continue;
    }
    ++opened;
    const WeightFile& f = **r;
    const auto* begin = static_cast<const uint8_t*>(f.tensors().front().data) - f.tensors().front().offset;
    uint64_t sum = 0;
    for (const auto& t : f.tensors()) {
      ASSERT_LE(t.offset + t.nbytes, f.file_bytes()) << t.name;
      ASSERT_EQ(static_cast<const uint8_t*>(t.data), begin + t.offset);
      const auto* p = static_cast<const uint8_t*>(t.data);
      for (uint64_t i = 0; i < t.nbytes; i += 509) sum += p[i];
    }
    EXPECT_GE(sum, 0u);
  }
  EXPECT_GT(rejected, 400);
  std::printf("fuzz: %d rejected, %d opened (flips in unchecked bytes with checksums off)\n", rejected, opened);
  std::remove(good.c_str());
  std::remove(bad.c_str());
}

}  // namespace
}  // namespace lewam::format
