// Every kernel against its scalar reference (lewam/kernels/reference.h), on every ISA path this CPU has.
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <bit>
#include <chrono>
#include <thread>
#include <cmath>
#include <cstring>
#include <limits>
#include <random>
#include <string>
#include <vector>

#if defined(__aarch64__)
#include <sys/auxv.h>
#elif defined(__x86_64__)
#include <cpuid.h>
#endif

#include "lewam/kernels/kernels.h"
#include "lewam/kernels/pack.h"
#include "lewam/kernels/probe.h"
#include "lewam/kernels/reference.h"
#include "lewam/kernels/thread_pool.h"

namespace lk = lewam::kernels;

namespace {

std::vector<float> randn(size_t n, uint32_t seed, float scale = 1.f) {
  std::mt19937 g(seed);
  std::normal_distribution<float> d(0.f, scale);
  std::vector<float> v(n);
  for (auto& x : v) x = d(g);
  return v;
}

float max_abs(const std::vector<float>& v) {
  float m = 0;
  for (float x : v) m = std::max(m, std::fabs(x));
  return m;
}

uint32_t bits(float f) {
  uint32_t u;
  std::memcpy(&u, &f, sizeof u);
  return u;
}

std::vector<lk::Isa> isas() {
  const lk::IsaList l = lk::supported_isas();
  return std::vector<lk::Isa>(l.begin(), l.end());
}

struct IsaGuard {
  ~IsaGuard() { lk::set_isa(lk::detected_isa()); }
};

struct GemmCase {
  size_t m, n, k;
};

void check_gemm(lk::WType type, lk::Epi op, const GemmCase& c, uint32_t seed) {
  const auto w = randn(c.n * c.k, seed, 1.f / std::sqrt(static_cast<float>(c.k)));
  const auto x = randn(c.m * c.k, seed + 1);
  const auto bias = randn(c.n, seed + 2);
  const auto gate = randn(c.n, seed + 3);
  const auto y0 = randn(c.m * c.n, seed + 4);
  std::vector<float> packed_f(lk::packed_bytes(c.n, c.k, 4) / 4);
  std::vector<uint16_t> packed_h(lk::packed_bytes(c.n, c.k, 2) / 2);
  lk::pack_panel16_f32(w.data(), c.n, c.k, packed_f.data());
  lk::pack_panel16_bf16(w.data(), c.n, c.k, packed_h.data());
  const void* data = type == lk::WType::f32 ? static_cast<const void*>(packed_f.data()) : packed_h.data();
  const lk::Panels p = lk::weight_panels(data, type, c.n, c.k);
  const lk::Epilogue ep{op, bias.data(), gate.data()};
  std::vector<float> want = y0;
  lk::ref::gemm(x.data(), c.k, c.m, p, ep, want.data(), c.n);
  const size_t ld16 = (c.k + 1) / 2 * 2 + 2;
  std::vector<uint16_t> x16(c.m * ld16);
  lk::to_bf16_rows(x.data(), c.k, c.k, x16.data(), ld16, 0, c.m);
  IsaGuard guard;
  for (lk::Isa isa : isas()) {
    lk::set_isa(isa);
    std::vector<float> got = y0;
    // Two column ranges, as two threads would split it.
    const size_t half = (c.n / 2) / 16 * 16;
    lk::gemm(x.data(), c.k, x16.data(), ld16, c.m, p, ep, got.data(), c.n, 0, half);
    lk::gemm(x.data(), c.k, x16.data(), ld16, c.m, p, ep, got.data(), c.n, half, c.n);
    const float scale = std::max(1.f, max_abs(want));
    float err = 0;
    for (size_t i = 0; i < got.size(); ++i) err = std::max(err, std::fabs(got[i] - want[i]));
    EXPECT_LE(err / scale, 2e-5f) << lk::isa_name(isa) << " m=" << c.m << " n=" << c.n << " k=" << c.k
                                  << " op=" << static_cast<int>(op) << " type=" << static_cast<int>(type);
  }
}

}  // namespace

TEST(Gemm, MatchesReferenceAllEpiloguesAndShapes) {
  // The last two are long enough in k for the AVX2 bf16 kernels' k blocks (512 k) and column blocks (8 panels).
  const GemmCase cases[] = {{1, 1, 1},    {3, 14, 7},     {8, 32, 64},     {13, 50, 33},    {32, 80, 96},
                            {17, 48, 128}, {9, 16, 5},    {11, 300, 1101}, {32, 144, 1280}};
  uint32_t seed = 1;
  for (auto type : {lk::WType::f32, lk::WType::bf16})
    for (auto op : {lk::Epi::store, lk::Epi::gelu, lk::Epi::add, lk::Epi::gated_add})
      for (const auto& c : cases) check_gemm(type, op, c, seed++);
}

// Epilogue::y16: the result rounded to bf16 for the next GEMM is exactly to_bf16_rows of the f32 result (store
// and gelu, with bias), column range by column range as two threads split it, the pad column of an odd n zeroed
// (it holds garbage before), on every path; on AVX512-BF16 the tile writes only y16 and leaves y as it was.
TEST(Gemm, Bf16OutputEpilogueIsTheRoundedResult) {
  const GemmCase cases[] = {{1, 16, 32}, {13, 50, 33}, {32, 144, 1280}, {40, 33, 64}, {256, 96, 80}};
  uint32_t seed = 300;
  IsaGuard guard;
  for (const auto& c : cases)
    for (auto op : {lk::Epi::store, lk::Epi::gelu}) {
      const auto w = randn(c.n * c.k, seed, 1.f / std::sqrt(static_cast<float>(c.k)));
      const auto x = randn(c.m * c.k, seed + 1);
      const auto bias = randn(c.n, seed + 2);
      ++seed;
      std::vector<uint16_t> packed(lk::packed_bytes(c.n, c.k, 2) / 2);
      lk::pack_panel16_bf16(w.data(), c.n, c.k, packed.data());
      const lk::Panels p = lk::weight_panels(packed.data(), lk::WType::bf16, c.n, c.k);
      const size_t ld16 = (c.k + 1) / 2 * 2, ldy16 = (c.n + 1) / 2 * 2 + 4;
      std::vector<uint16_t> x16(c.m * ld16);
      lk::to_bf16_rows(x.data(), c.k, c.k, x16.data(), ld16, 0, c.m);
      const size_t half = (c.n / 2) / 16 * 16;
      for (lk::Isa isa : isas()) {
        lk::set_isa(isa);
        const lk::Epilogue plain{op, bias.data(), nullptr};
        std::vector<float> y(c.m * c.n, 0.f);
        lk::gemm(nullptr, 0, x16.data(), ld16, c.m, p, plain, y.data(), c.n, 0, c.n);
        std::vector<uint16_t> want(c.m * ldy16, 0xbeef);
        lk::to_bf16_rows(y.data(), c.n, c.n, want.data(), ldy16, 0, c.m);  // zero from n to ldy16
        std::vector<uint16_t> got(c.m * ldy16, 0xbeef);
        std::vector<float> y2(c.m * c.n, 7.f);
        lk::Epilogue ep = plain;
        ep.y16 = got.data();
        ep.ldy16 = ldy16;
        lk::gemm(nullptr, 0, x16.data(), ld16, c.m, p, ep, y2.data(), c.n, 0, half);
        lk::gemm(nullptr, 0, x16.data(), ld16, c.m, p, ep, y2.data(), c.n, half, c.n);
        const size_t cols = (c.n + 1) / 2 * 2;  // the columns the next GEMM reads
        for (size_t i = 0; i < c.m; ++i)
          for (size_t j = 0; j < cols; ++j)
            ASSERT_EQ(got[i * ldy16 + j], want[i * ldy16 + j])
                << lk::isa_name(isa) << " m=" << c.m << " n=" << c.n << " op=" << static_cast<int>(op) << " at " << i
                << "," << j;
        if (isa == lk::Isa::avx512_bf16) {
          for (float v : y2) ASSERT_EQ(v, 7.f) << "the AVX512-BF16 tile wrote y as well";
        }
      }
    }
}

// From 16 rows the AVX2 bf16 kernel widens the activations into k-blocked packs; below, and on AVX-512F, the pairs
// are widened in registers. All run, per output element, the same FMAs in the same order (even k then odd k, k
// ascending), so on a CPU with both paths they must agree bit for bit: on shapes for both AVX2 kernels that cross
// the packed kernel's k and column blocks (with the next block's prefetch) and its row-tile balancing (m = 64 → 13
// tiles of 5 or 4 rows, m = 17 → 5, 4, 4, 4).
TEST(Gemm, Bf16WideningPathsAgreeBitForBit) {
  const auto l = lk::supported_isas();
  const bool both = std::find(l.begin(), l.end(), lk::Isa::avx2) != l.end() &&
                    std::find(l.begin(), l.end(), lk::Isa::avx512) != l.end();
  if (!both) GTEST_SKIP() << "needs the avx2 and avx512f paths";
  IsaGuard guard;
  const GemmCase cases[] = {{32, 160, 1280}, {7, 300, 1537}, {64, 300, 1537}, {256, 48, 600},
                            {1, 17, 2049},   {17, 300, 1537}, {15, 64, 1280}};
  uint32_t seed = 100;
  for (const auto& c : cases)
    for (auto op : {lk::Epi::store, lk::Epi::gelu, lk::Epi::gated_add}) {
      const auto w = randn(c.n * c.k, seed++, 0.05f);
      const auto x = randn(c.m * c.k, seed++);
      const auto bias = randn(c.n, seed++);
      const auto y0 = randn(c.m * c.n, seed++);
      std::vector<uint16_t> packed(lk::packed_bytes(c.n, c.k, 2) / 2);
      lk::pack_panel16_bf16(w.data(), c.n, c.k, packed.data());
      const lk::Panels p = lk::weight_panels(packed.data(), lk::WType::bf16, c.n, c.k);
      const lk::Epilogue ep{op, bias.data(), bias.data()};
      const size_t ld16 = (c.k + 1) / 2 * 2 + 4;
      std::vector<uint16_t> x16(c.m * ld16);
      lk::to_bf16_rows(x.data(), c.k, c.k, x16.data(), ld16, 0, c.m);
      std::vector<float> y[2] = {y0, y0};
      int idx = 0;
      for (lk::Isa isa : {lk::Isa::avx2, lk::Isa::avx512}) {
        lk::set_isa(isa);
        lk::gemm(nullptr, 0, x16.data(), ld16, c.m, p, ep, y[idx++].data(), c.n, 0, c.n);
      }
      size_t diff = 0;
      for (size_t i = 0; i < y0.size(); ++i) diff += std::memcmp(&y[0][i], &y[1][i], 4) != 0;
      EXPECT_EQ(diff, 0u) << "m=" << c.m << " n=" << c.n << " k=" << c.k << " op=" << static_cast<int>(op);
    }
}

TEST(Gemm, DoesNotWriteOutsideColumnRange) {
  const size_t m = 5, n = 40, k = 9;
  const auto w = randn(n * k, 7);
  const auto x = randn(m * k, 8);
  std::vector<float> packed(lk::packed_bytes(n, k, 4) / 4);
  lk::pack_panel16_f32(w.data(), n, k, packed.data());
  const auto p = lk::weight_panels(packed.data(), lk::WType::f32, n, k);
  IsaGuard guard;
  for (lk::Isa isa : isas()) {
    lk::set_isa(isa);
    std::vector<float> y(m * (n + 8), 123.f);  // ldy > n: padding columns must stay untouched
    lk::gemm(x.data(), k, nullptr, 0, m, p, {}, y.data(), n + 8, 16, n);
    for (size_t i = 0; i < m; ++i) {
      for (size_t j = 0; j < 16; ++j) EXPECT_EQ(y[i * (n + 8) + j], 123.f);
      for (size_t j = n; j < n + 8; ++j) EXPECT_EQ(y[i * (n + 8) + j], 123.f);
    }
  }
}

// A GEMM's rows are independent: row i of an m-row result is, bit for bit, row i of the same GEMM over more rows,
// whatever tiling, k ranges or prefetch the kernel picks for m. The AVX512-BF16 path takes 9–32 rows with k over
// 1280 in k ranges (accumulators parked between them) and 40 rows in one pass, so this pins the ranged order to
// the one-pass sum: odd k, a k that leaves a short last range, fc2's 5120; one or two panels in the last column
// pair; the f32 and the bf16 (y16) epilogues; two column ranges as two threads split them.
TEST(Gemm, FewRowsEqualTheSameRowsOfALargerGemmBitForBit) {
  const size_t big = 40;
  const GemmCase cases[] = {{9, 48, 1283}, {17, 80, 2049}, {32, 144, 5120}, {24, 32, 1922}};
  uint32_t seed = 500;
  IsaGuard guard;
  for (const auto& c : cases)
    for (auto op : {lk::Epi::store, lk::Epi::gated_add, lk::Epi::gelu}) {
      const auto w = randn(c.n * c.k, seed++, 1.f / std::sqrt(static_cast<float>(c.k)));
      const auto x = randn(big * c.k, seed++);
      const auto bias = randn(c.n, seed++), gate = randn(c.n, seed++), y0 = randn(big * c.n, seed++);
      std::vector<uint16_t> packed(lk::packed_bytes(c.n, c.k, 2) / 2);
      lk::pack_panel16_bf16(w.data(), c.n, c.k, packed.data());
      const lk::Panels p = lk::weight_panels(packed.data(), lk::WType::bf16, c.n, c.k);
      const size_t ld16 = (c.k + 1) / 2 * 2 + 2, ldy16 = (c.n + 1) / 2 * 2;
      std::vector<uint16_t> x16(big * ld16);
      lk::to_bf16_rows(x.data(), c.k, c.k, x16.data(), ld16, 0, big);
      const size_t half = (c.n / 2) / 16 * 16;
      for (lk::Isa isa : isas()) {
        lk::set_isa(isa);
        for (bool to16 : {false, true}) {
          if (to16 && op == lk::Epi::gated_add) continue;  // y16 takes store and gelu only
          std::vector<float> y[2] = {y0, y0};
          std::vector<uint16_t> y16[2] = {std::vector<uint16_t>(big * ldy16), std::vector<uint16_t>(big * ldy16)};
          for (int r = 0; r < 2; ++r) {
            lk::Epilogue ep{op, bias.data(), gate.data()};
            if (to16) {
              ep.y16 = y16[r].data();
              ep.ldy16 = ldy16;
            }
            const size_t m = r == 0 ? big : c.m;
            lk::gemm(nullptr, 0, x16.data(), ld16, m, p, ep, y[r].data(), c.n, 0, half);
            lk::gemm(nullptr, 0, x16.data(), ld16, m, p, ep, y[r].data(), c.n, half, c.n);
          }
          size_t diff = 0;
          for (size_t i = 0; i < c.m * c.n; ++i) diff += bits(y[0][i]) != bits(y[1][i]);
          for (size_t i = 0; i < c.m * ldy16; ++i) diff += y16[0][i] != y16[1][i];
          EXPECT_EQ(diff, 0u) << lk::isa_name(isa) << " m=" << c.m << " n=" << c.n << " k=" << c.k
                              << " op=" << static_cast<int>(op) << " y16=" << to16;
        }
      }
    }
}

TEST(Norms, LayerNormVariantsMatchReference) {
  const size_t rows = 5, n = 77;
  const auto x = randn(rows * n, 11, 3.f);
  const auto w = randn(n, 12), b = randn(n, 13), sh = randn(n, 14), sc = randn(n, 15);
  struct V {
    const float *w, *b, *sh, *sc;
  } vs[] = {{nullptr, nullptr, nullptr, nullptr}, {w.data(), b.data(), nullptr, nullptr},
            {nullptr, nullptr, sh.data(), sc.data()}, {w.data(), b.data(), sh.data(), sc.data()}};
  for (const auto& v : vs) {
    std::vector<float> want(rows * n), got = x;
    lk::ref::layernorm(x.data(), want.data(), rows, n, 1e-5f, v.w, v.b, v.sh, v.sc);
    lk::layernorm(got.data(), n, got.data(), n, n, 1e-5f, v.w, v.b, v.sh, v.sc, 0, rows);  // in place
    for (size_t i = 0; i < got.size(); ++i) EXPECT_NEAR(got[i], want[i], 1e-5f * std::max(1.f, std::fabs(want[i])));
  }
}

TEST(Norms, RmsNormMatchesReference) {
  const size_t rows = 4, n = 160;
  const auto x = randn(rows * n, 21, 2.f), w = randn(n, 22);
  std::vector<float> want(rows * n), got(rows * n);
  lk::ref::rmsnorm(x.data(), want.data(), rows, n, 1e-6f, w.data());
  lk::rmsnorm(x.data(), n, got.data(), n, n, 1e-6f, w.data(), 0, rows);
  for (size_t i = 0; i < got.size(); ++i) EXPECT_NEAR(got[i], want[i], 1e-5f * std::max(1.f, std::fabs(want[i])));
}

TEST(Activations, GeluAndSiluMatchReference) {
  std::vector<float> x;
  for (int i = -2000; i <= 2000; ++i) x.push_back(static_cast<float>(i) * 0.006f);
  for (float v : {-30.f, -10.f, 10.f, 30.f, 1e-8f, -1e-8f}) x.push_back(v);
  IsaGuard guard;
  for (lk::Isa isa : isas()) {
    lk::set_isa(isa);
    auto g = x;
    lk::gelu(g.data(), g.size());
    for (size_t i = 0; i < x.size(); ++i)
      EXPECT_NEAR(g[i], lk::ref::gelu(x[i]), 3e-7f * std::max(1.f, std::fabs(x[i]))) << lk::isa_name(isa) << " x=" << x[i];
  }
  auto s = x;
  lk::silu(s.data(), s.size());
  for (size_t i = 0; i < x.size(); ++i) EXPECT_NEAR(s[i], lk::ref::silu(x[i]), 1e-6f * std::max(1.f, std::fabs(x[i])));
}

TEST(Softmax, MaskedRowsMatchReference) {
  const size_t rows = 6, n = 45;
  IsaGuard guard;
  for (lk::Isa isa : isas()) {
    lk::set_isa(isa);
    for (auto [base, step] : {std::pair<size_t, size_t>{45, 0}, {30, 1}, {1, 3}}) {
      auto s = randn(rows * n, 31, 4.f);
      auto want = s;
      lk::ref::softmax_rows(want.data(), rows, n, 0.3f, base, step);
      lk::softmax_rows(s.data(), n, rows, n, 0.3f, base, step);
      for (size_t i = 0; i < s.size(); ++i) EXPECT_NEAR(s[i], want[i], 1e-6f) << lk::isa_name(isa);
    }
  }
}

// The fused bf16 softmax (AVX512-BF16) gives the bits of softmax_rows then to_bf16_rows, zero past the valid columns
// and out to the padded row stride; every path runs it. n = 45, 77 cover the 32-column steps' tails.
TEST(Softmax, Bf16OutputIsTheRoundedSoftmax) {
  const size_t rows = 6;
  IsaGuard guard;
  for (lk::Isa isa : isas()) {
    lk::set_isa(isa);
    for (size_t n : {45, 77}) {
      const size_t ld16 = n + 3 + (n + 3) % 2;  // even, past n
      for (auto [base, step] : {std::pair<size_t, size_t>{n, 0}, {30, 1}, {1, 3}}) {
        auto s = randn(rows * n, 32, 4.f);
        auto f = s;
        lk::softmax_rows(f.data(), n, rows, n, 0.3f, base, step);
        std::vector<uint16_t> want(rows * ld16, 0xffff), got(rows * ld16, 0xffff);
        lk::to_bf16_rows(f.data(), n, n, want.data(), ld16, 0, rows);
        lk::softmax_rows_bf16(s.data(), n, rows, n, 0.3f, base, step, got.data(), ld16);
        for (size_t i = 0; i < got.size(); ++i)
          ASSERT_EQ(got[i], want[i]) << lk::isa_name(isa) << " n " << n << " row " << i / ld16 << " col " << i % ld16;
      }
    }
  }
}

// The AVX512-BF16 softmax takes a block of rows' maxima, then their exponentials: over more rows than one block
// (70: two whole blocks and a part), with rows that see no key (base 0), a call over all rows gives the bits of one
// call per row, on every path and for both outputs.
TEST(Softmax, BlocksOfRowsGiveTheBitsOfOneRowAtATime) {
  const size_t rows = 70, n = 77, ld16 = 78;
  IsaGuard guard;
  for (lk::Isa isa : isas()) {
    lk::set_isa(isa);
    for (auto [base, step] : {std::pair<size_t, size_t>{n, 0}, {0, 1}, {40, 1}}) {
      const auto x = randn(rows * n, 33, 4.f);
      auto all = x, one = x;
      lk::softmax_rows(all.data(), n, rows, n, 0.3f, base, step);
      for (size_t r = 0; r < rows; ++r) lk::softmax_rows(one.data() + r * n, n, 1, n, 0.3f, base + r * step, 0);
      for (size_t i = 0; i < all.size(); ++i)
        ASSERT_EQ(std::bit_cast<uint32_t>(all[i]), std::bit_cast<uint32_t>(one[i]))
            << lk::isa_name(isa) << " row " << i / n << " col " << i % n;
      std::vector<uint16_t> got(rows * ld16, 0xffff), want(rows * ld16, 0xffff);
      auto s = x, t = x;
      lk::softmax_rows_bf16(s.data(), n, rows, n, 0.3f, base, step, got.data(), ld16);
      for (size_t r = 0; r < rows; ++r)
        lk::softmax_rows_bf16(t.data() + r * n, n, 1, n, 0.3f, base + r * step, 0, want.data() + r * ld16, ld16);
      for (size_t i = 0; i < got.size(); ++i)
        ASSERT_EQ(got[i], want[i]) << lk::isa_name(isa) << " row " << i / ld16 << " col " << i % ld16;
    }
  }
}

TEST(Rope, TableDrivenMatchesDirectAngles) {
  // dh = 80 → (26, 26, 28); two heads; vision-like and action-like positions (h = w = −1).
  const size_t heads = 2, dh = 80, dt = 26, dhh = 26, dw = 28, rows = 5;
  const float theta = 10000.f;
  const int pos[rows][3] = {{0, 0, 0}, {0, 3, 7}, {0, 15, 15}, {0, -1, -1}, {9, -1, -1}};
  std::vector<float> cos_t(rows * dh / 2), sin_t(rows * dh / 2);
  for (size_t i = 0; i < rows; ++i) {
    size_t col = 0;
    const size_t sizes[3] = {dt, dhh, dw};
    for (int a = 0; a < 3; ++a)
      for (size_t j = 0; j < sizes[a] / 2; ++j, ++col) {
        const float inv = 1.f / std::pow(theta, static_cast<float>(2 * j) / static_cast<float>(sizes[a]));
        const float ang = static_cast<float>(pos[i][a]) * inv;
        cos_t[i * dh / 2 + col] = std::cos(ang);
        sin_t[i * dh / 2 + col] = std::sin(ang);
      }
  }
  const auto x0 = randn(rows * heads * dh, 41);
  auto want = x0;
  lk::ref::rope(want.data(), rows, heads, dh, pos, theta, dt, dhh, dw);
  IsaGuard guard;
  for (lk::Isa isa : isas()) {
    lk::set_isa(isa);
    auto x = x0;
    lk::rope(x.data(), heads * dh, heads, dh, cos_t.data(), sin_t.data(), dh / 2, dt, dhh, dw, 0, rows);
    for (size_t i = 0; i < x.size(); ++i) EXPECT_NEAR(x[i], want[i], 2e-5f) << lk::isa_name(isa) << " " << i;
  }
}

TEST(Rope, EveryPathEqualsThePortableLoopBitForBit) {
  // Chunk halves below, at and above one 16-lane step (13, 16, 20 pairs), an odd chunk (its last channel stays),
  // a row stride wider than the heads, and a row range that starts inside the matrix.
  struct Split {
    size_t dt, dhh, dw;
  };
  const size_t heads = 3, rows = 7, r0 = 2;
  for (const Split sp : {Split{26, 26, 28}, Split{32, 8, 40}, Split{40, 27, 13}}) {
    const size_t dh = sp.dt + sp.dhh + sp.dw, ldx = heads * dh + 5, ldt = dh / 2 + 3;
    const auto cos_t = randn(rows * ldt, 42), sin_t = randn(rows * ldt, 43), x0 = randn(rows * ldx, 44);
    IsaGuard guard;
    lk::set_isa(lk::Isa::portable);
    auto want = x0;
    lk::rope(want.data(), ldx, heads, dh, cos_t.data(), sin_t.data(), ldt, sp.dt, sp.dhh, sp.dw, r0, rows);
    for (lk::Isa isa : isas()) {
      lk::set_isa(isa);
      auto x = x0;
      lk::rope(x.data(), ldx, heads, dh, cos_t.data(), sin_t.data(), ldt, sp.dt, sp.dhh, sp.dw, r0, rows);
      for (size_t i = 0; i < x.size(); ++i)
        ASSERT_EQ(bits(x[i]), bits(want[i])) << lk::isa_name(isa) << " dh " << dh << " element " << i;
    }
  }
}

// One head's attention call over packs of either type (kernels.h Attention).
lk::Attention attention_args(const float* q, size_t ld, size_t dh, lk::WType type, const void* kp, const void* vp,
                             size_t cap, size_t tk, size_t causal, float* out, float scale) {
  lk::Attention a;
  a.q = q;
  a.ldq = ld;
  a.dh = dh;
  a.kv_type = type;
  a.kpack = kp;
  a.vpack = vp;
  a.cap = cap;
  a.tk = tk;
  a.causal_base = causal;
  a.out = out;
  a.ldo = ld;
  a.scale = scale;
  return a;
}

TEST(Attention, FullAndCausalMatchReference) {
  for (auto [tq, tk, causal] : {std::tuple<size_t, size_t, size_t>{20, 20, 0}, {7, 37, 30}, {40, 45, 5}}) {
    const size_t heads = 3, dh = 24, I = heads * dh;
    const auto q = randn(tq * I, 51), k = randn(tk * I, 52), v = randn(tk * I, 53);
    std::vector<float> want(tq * I);
    lk::ref::attention(q.data(), k.data(), v.data(), tq, tk, heads, dh, causal, want.data());
    const size_t cap = tk + 3;
    std::vector<float> kp(lk::k_pack_floats(cap, dh)), vp(lk::v_pack_floats(cap, dh));
    std::vector<float> scratch(lk::attention_scratch_floats(tk, dh)), got(tq * I, -1.f);
    IsaGuard guard;
    for (lk::Isa isa : isas()) {
      lk::set_isa(isa);
      for (size_t h = 0; h < heads; ++h) {
        std::fill(kp.begin(), kp.end(), 0.f);
        std::fill(vp.begin(), vp.end(), 0.f);
        lk::pack_k(k.data(), I, h, dh, kp.data(), 0, tk);
        lk::pack_v(v.data(), I, h, dh, vp.data(), cap, 0, tk);
        const auto a = attention_args(q.data(), I, dh, lk::WType::f32, kp.data(), vp.data(), cap, tk, causal,
                                      got.data(), 1.f / std::sqrt(static_cast<float>(dh)));
        lk::attention(a, h, 0, tq, scratch.data());
      }
      for (size_t i = 0; i < got.size(); ++i) EXPECT_NEAR(got[i], want[i], 2e-5f) << lk::isa_name(isa);
    }
  }
}

// bf16 packs: the queries, keys, values and the softmax probabilities are rounded to bf16 and both products run on
// the bf16 GEMM (f32 accumulation). Against the double reference on the bf16-rounded q, k, v, what remains is the
// probabilities' rounding (≤ 2⁻⁹ relative each, |v| ~ 1): a tolerance of 1e-2, where a wrong pack layout or pad is
// off by O(1). Odd dh and odd capacities check the pad channel and the pad token.
TEST(Attention, Bf16PacksMatchReferenceOnRoundedInputs) {
  auto round_bf16 = [](std::vector<float> x) {
    for (float& f : x) f = lk::bf16_to_f32(lk::f32_to_bf16(f));
    return x;
  };
  for (auto [tq, tk, causal, dh] : {std::tuple<size_t, size_t, size_t, size_t>{20, 20, 0, 24}, {7, 37, 30, 24},
                                    {40, 45, 5, 13}, {33, 64, 0, 80}}) {
    const size_t heads = 3, I = heads * dh;
    const auto q = randn(tq * I, 61), k = randn(tk * I, 62), v = randn(tk * I, 63);
    std::vector<float> want(tq * I);
    lk::ref::attention(round_bf16(q).data(), round_bf16(k).data(), round_bf16(v).data(), tq, tk, heads, dh, causal,
                       want.data());
    const size_t cap = tk + 3;  // odd for tk = 20 and 64: a pad token in the V pairs
    const lk::WType b16 = lk::WType::bf16;
    std::vector<uint16_t> kp(2 * lk::k_pack_floats(cap, dh, b16)), vp(2 * lk::v_pack_floats(cap, dh, b16));
    std::vector<float> scratch(lk::attention_scratch_floats(tk, dh)), got(tq * I, -1.f);
    IsaGuard guard;
    for (lk::Isa isa : isas()) {
      lk::set_isa(isa);
      for (size_t h = 0; h < heads; ++h) {
        std::fill(kp.begin(), kp.end(), uint16_t{0x7fc0});  // NaN everywhere the packs do not write
        std::fill(vp.begin(), vp.end(), uint16_t{0});       // V's pad token is read (times a zero probability)
        lk::pack_k(k.data(), I, h, dh, kp.data(), 0, tk);
        lk::pack_v(v.data(), I, h, dh, vp.data(), cap, 0, tk);
        const auto a = attention_args(q.data(), I, dh, b16, kp.data(), vp.data(), cap, tk, causal, got.data(),
                                      1.f / std::sqrt(static_cast<float>(dh)));
        lk::attention(a, h, 0, tq, scratch.data());
      }
      double worst = 0;
      for (size_t i = 0; i < got.size(); ++i) worst = std::max(worst, std::fabs(double{got[i]} - want[i]));
      EXPECT_LT(worst, 1e-2) << lk::isa_name(isa) << " tq " << tq << " tk " << tk << " dh " << dh;
    }
  }
}

// Attention::out16: the output rounded to bf16 exactly as to_bf16_rows rounds the f32 output, in this head's
// columns only (a sentinel stays in the others and in the row padding), for both pack types, an even and an odd dh
// (whose PV pad column would be the next head's first), causal or not, on every path.
TEST(Attention, Bf16OutputIsTheRoundedOutputInItsHeadsColumns) {
  for (auto [tq, tk, causal, dh] : {std::tuple<size_t, size_t, size_t, size_t>{33, 64, 0, 80}, {7, 37, 30, 24},
                                    {40, 45, 5, 13}}) {
    const size_t heads = 3, I = heads * dh, ld16 = I + 6, cap = tk + 1;
    const auto q = randn(tq * I, 71), k = randn(tk * I, 72), v = randn(tk * I, 73);
    IsaGuard guard;
    for (lk::Isa isa : isas()) {
      lk::set_isa(isa);
      for (lk::WType type : {lk::WType::f32, lk::WType::bf16}) {
        std::vector<float> kp(lk::k_pack_floats(cap, dh, type)), vp(lk::v_pack_floats(cap, dh, type));
        std::vector<float> scratch(lk::attention_scratch_floats(tk, dh)), ref(tq * I, -1.f), out(tq * I, -1.f);
        std::vector<uint16_t> out16(tq * ld16, 0xabcd), want(tq * ld16, 0xabcd);
        const size_t h = 1;  // the middle head: a pad column written past it would land in head 2
        if (type == lk::WType::bf16) {
          lk::pack_k(k.data(), I, h, dh, reinterpret_cast<uint16_t*>(kp.data()), 0, tk);
          lk::pack_v(v.data(), I, h, dh, reinterpret_cast<uint16_t*>(vp.data()), cap, 0, tk);
        } else {
          lk::pack_k(k.data(), I, h, dh, kp.data(), 0, tk);
          lk::pack_v(v.data(), I, h, dh, vp.data(), cap, 0, tk);
        }
        const float scale = 1.f / std::sqrt(static_cast<float>(dh));
        lk::attention(attention_args(q.data(), I, dh, type, kp.data(), vp.data(), cap, tk, causal, ref.data(), scale),
                      h, 0, tq, scratch.data());
        std::vector<uint16_t> row(I);
        for (size_t i = 0; i < tq; ++i) {
          lk::to_bf16_rows(ref.data() + i * I, I, I, row.data(), I, 0, 1);
          for (size_t j = h * dh; j < (h + 1) * dh; ++j) want[i * ld16 + j] = row[j];
        }
        auto a = attention_args(q.data(), I, dh, type, kp.data(), vp.data(), cap, tk, causal, out.data(), scale);
        a.out16 = out16.data();
        a.ldo16 = ld16;
        lk::attention(a, h, 0, tq, scratch.data());
        for (size_t i = 0; i < out16.size(); ++i)
          ASSERT_EQ(out16[i], want[i]) << lk::isa_name(isa) << (type == lk::WType::bf16 ? " bf16" : " f32")
                                       << " packs, dh " << dh << ", row " << i / ld16 << " col " << i % ld16;
      }
    }
  }
}

// The bf16 packs hold exactly f32_to_bf16 of each input (no denormals here, where vcvtne2ps2bf16 would differ) at
// the layout kernels.h gives, on every path. The ranges split at an odd token, as a prefill of odd length would:
// the V pack then writes lone halves of token pairs.
TEST(Attention, Bf16PackLayout) {
  const size_t dh = 13, cap = 37, ld = 2 * dh, head = 1, split = 19;
  const auto src = randn(cap * ld, 64);
  IsaGuard guard;
  for (lk::Isa isa : isas()) {
    lk::set_isa(isa);
    std::vector<uint16_t> kp(2 * lk::k_pack_floats(cap, dh, lk::WType::bf16), 0xffff);
    std::vector<uint16_t> vp(2 * lk::v_pack_floats(cap, dh, lk::WType::bf16), 0xffff);
    lk::pack_k(src.data(), ld, head, dh, kp.data(), 0, split);
    lk::pack_k(src.data() + split * ld, ld, head, dh, kp.data(), split, cap);
    lk::pack_v(src.data(), ld, head, dh, vp.data(), cap, 0, split);
    lk::pack_v(src.data() + split * ld, ld, head, dh, vp.data(), cap, split, cap);
    const size_t dh2 = 14, cap2 = 38;
    for (size_t t = 0; t < cap; ++t) {
      for (size_t d = 0; d < dh; ++d) {
        const uint16_t want = lk::f32_to_bf16(src[t * ld + head * dh + d]);
        EXPECT_EQ(kp[(t / 16) * dh2 * 16 + (d / 2) * 32 + (t % 16) * 2 + d % 2], want)
            << lk::isa_name(isa) << " K t " << t << " d " << d;
        EXPECT_EQ(vp[(d / 16) * cap2 * 16 + (t / 2) * 32 + (d % 16) * 2 + t % 2], want)
            << lk::isa_name(isa) << " V t " << t << " d " << d;
      }
      EXPECT_EQ(kp[(t / 16) * dh2 * 16 + 6 * 32 + (t % 16) * 2 + 1], 0) << lk::isa_name(isa) << " K pad of key " << t;
    }
    // the pad token of V (t = 37) is not written: what the cache's zeroing put there stays
    EXPECT_EQ(vp[(cap / 2) * 32 + 1], 0xffff) << lk::isa_name(isa);
  }
}

TEST(ThreadPool, EveryChunkRunsExactlyOncePerJob) {
  for (int threads : {1, 2, 3}) {
    lk::ThreadPool pool(threads);
    std::atomic<int> hits[3] = {0, 0, 0};
    std::vector<int> sum(200, 0);  // plain ints: written by chunks, read after run() returns
    for (int rep = 0; rep < 200; ++rep) {
      int parts[3] = {0, 0, 0};
      auto job = [&](int chunk, int n) {
        EXPECT_EQ(n, threads);
        hits[chunk].fetch_add(1);
        parts[chunk] = chunk + 1;
      };
      pool.run(job);
      sum[static_cast<size_t>(rep)] = parts[0] + parts[1] + parts[2];
    }
    for (int t = 0; t < threads; ++t) EXPECT_EQ(hits[t].load(), 200);
    for (int v : sum) EXPECT_EQ(v, threads * (threads + 1) / 2);
  }
}

TEST(ThreadPool, RunChunksRunsEveryChunkOnceWithTheRunningWorkersId) {
  for (int threads : {1, 2, 3})
    for (int chunks : {1, 2, 5, 16, 64}) {
      lk::ThreadPool pool(threads);
      for (int rep = 0; rep < 50; ++rep) {
        std::vector<std::atomic<int>> hits(static_cast<size_t>(chunks));
        // one slot per worker, written without atomics: two chunks running at once on one worker id would race
        // (TSan) and the per-worker counts would not add up
        std::vector<int> per_worker(static_cast<size_t>(threads), 0);
        std::atomic<bool> bad{false};
        auto job = [&](int worker, int chunk, int n) {
          if (n != chunks || worker < 0 || worker >= threads || chunk < 0 || chunk >= chunks) {
            bad = true;
            return;
          }
          hits[static_cast<size_t>(chunk)].fetch_add(1);
          ++per_worker[static_cast<size_t>(worker)];
        };
        pool.run_chunks(job, chunks);
        ASSERT_FALSE(bad.load()) << threads << " threads, " << chunks << " chunks";
        for (int c = 0; c < chunks; ++c) ASSERT_EQ(hits[static_cast<size_t>(c)].load(), 1) << c;
        int total = 0;
        for (int v : per_worker) total += v;
        ASSERT_EQ(total, chunks);
      }
      // a plain run() after run_chunks() still splits into size() chunks
      std::atomic<int> n{0};
      auto job = [&](int, int nt) {
        EXPECT_EQ(nt, threads);
        n.fetch_add(1);
      };
      pool.run(job);
      EXPECT_EQ(n.load(), threads);
    }
}

TEST(ThreadPool, RunChunksBalancesAroundAStalledWorker) {
  // One chunk sleeps; with more chunks than threads the other thread takes the rest meanwhile, so every other
  // chunk is done by a worker other than the stalled one.
  lk::ThreadPool pool(2);
  std::vector<int> ran_on(8, -1);
  std::atomic<int> stalled{-1};
  auto job = [&](int worker, int chunk, int) {
    if (chunk == 0) {
      stalled = worker;
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
    }
    ran_on[static_cast<size_t>(chunk)] = worker;
  };
  pool.run_chunks(job, 8);
  ASSERT_GE(stalled.load(), 0);
  int others = 0;
  for (int c = 1; c < 8; ++c) others += ran_on[static_cast<size_t>(c)] != stalled.load();
  EXPECT_EQ(others, 7);
}

TEST(ThreadPool, IdleWorkersSleepAndWakeUp) {
  lk::ThreadPool pool(2);
  std::atomic<int> n{0};
  auto job = [&](int, int) { n.fetch_add(1); };
  pool.run(job);
  std::this_thread::sleep_for(std::chrono::milliseconds(30));  // workers are asleep on the futex by now
  pool.run(job);
  EXPECT_EQ(n.load(), 4);
}

TEST(ThreadPool, SplitCoversRangeWithoutOverlap) {
  for (size_t n : {0, 1, 15, 16, 17, 100, 1280})
    for (int nt : {1, 2, 3, 16}) {
      size_t covered = 0, prev_end = 0;
      for (int t = 0; t < nt; ++t) {
        size_t b, e;
        lk::ThreadPool::split(n, t, nt, 16, b, e);
        EXPECT_EQ(b, prev_end);
        if (b < e) {
          EXPECT_EQ(b % 16, 0u);
        }
        covered += e - b;
        prev_end = e;
      }
      EXPECT_EQ(covered, n);
    }
}

TEST(Bf16, RowConversionIsRoundToNearestEvenOnEveryPath) {
  const size_t rows = 3, k = 77, ld = 80;
  auto x = randn(rows * k, 61, 100.f);
  x[5] = 1.00390625f;   // exactly halfway between two bf16 values: ties to even
  x[6] = 1.01171875f;   // halfway, rounds up to even
  x[7] = -0.0f;
  IsaGuard guard;
  for (lk::Isa isa : isas()) {
    lk::set_isa(isa);
    std::vector<uint16_t> got(rows * ld, 0xffff);
    lk::to_bf16_rows(x.data(), k, k, got.data(), ld, 0, rows);
    for (size_t i = 0; i < rows; ++i) {
      for (size_t j = 0; j < k; ++j) ASSERT_EQ(got[i * ld + j], lk::f32_to_bf16(x[i * k + j])) << lk::isa_name(isa);
      for (size_t j = k; j < ld; ++j) ASSERT_EQ(got[i * ld + j], 0) << "padding must be zero";
    }
  }
}

// Stores::streamed (non-temporal stores for whole aligned lines on AVX512-BF16) writes exactly what Stores::cached
// writes, on every path, for 64-byte-aligned outputs (the streamed stores), a misaligned one (the cached fallback)
// and token ranges that start or end inside a K panel or a V token pair (the partial-line paths).
TEST(Stores, StreamedOutputIsTheCachedOutputOnEveryPath) {
  auto aligned = [](std::vector<uint16_t>& v, size_t shift) {
    const auto a = (reinterpret_cast<uintptr_t>(v.data()) + 63) / 64 * 64;
    return reinterpret_cast<uint16_t*>(a) + shift;
  };
  const size_t rows = 5, k = 1280 + 7, ld = 1312, dh = 80, cap = 57, head = 1, qld = 2 * dh;
  const auto x = randn(rows * k, 71, 3.f);
  const auto src = randn(cap * qld, 72);
  const size_t kf = 2 * lk::k_pack_floats(cap, dh, lk::WType::bf16), vf = 2 * lk::v_pack_floats(cap, dh, lk::WType::bf16);
  IsaGuard guard;
  for (lk::Isa isa : isas()) {
    lk::set_isa(isa);
    for (size_t shift : {size_t{0}, size_t{3}}) {
      std::vector<uint16_t> a(rows * ld + 64, 0xffff), b(rows * ld + 64, 0xffff);
      uint16_t *pa = aligned(a, shift), *pb = aligned(b, shift);
      lk::to_bf16_rows(x.data(), k, k, pa, ld, 0, rows, lk::Stores::cached);
      lk::to_bf16_rows(x.data(), k, k, pb, ld, 0, rows, lk::Stores::streamed);
      lk::stream_fence();
      ASSERT_TRUE(std::equal(pa, pa + rows * ld, pb)) << lk::isa_name(isa) << " to_bf16_rows, shift " << shift;
    }
    // [0, 16) a whole K panel, [16, 41) a panel then a partial one, [41, 57) odd start (a lone V token first)
    const size_t cuts[] = {0, 16, 41, cap};
    std::vector<uint16_t> kc(kf + 64, 0), ks(kf + 64, 0), vc(vf + 64, 0), vs(vf + 64, 0);
    for (size_t c = 0; c + 1 < std::size(cuts); ++c) {
      const float* s0 = src.data() + cuts[c] * qld;
      lk::pack_k(s0, qld, head, dh, aligned(kc, 0), cuts[c], cuts[c + 1], lk::Stores::cached);
      lk::pack_k(s0, qld, head, dh, aligned(ks, 0), cuts[c], cuts[c + 1], lk::Stores::streamed);
      lk::pack_v(s0, qld, head, dh, aligned(vc, 0), cap, cuts[c], cuts[c + 1], lk::Stores::cached);
      lk::pack_v(s0, qld, head, dh, aligned(vs, 0), cap, cuts[c], cuts[c + 1], lk::Stores::streamed);
    }
    lk::stream_fence();
    ASSERT_TRUE(std::equal(aligned(kc, 0), aligned(kc, 0) + kf, aligned(ks, 0))) << lk::isa_name(isa) << " pack_k";
    ASSERT_TRUE(std::equal(aligned(vc, 0), aligned(vc, 0) + vf, aligned(vs, 0))) << lk::isa_name(isa) << " pack_v";
  }
}

// ---- NaN / Inf propagation: a non-finite input must reach the output on every path (the policy's final
// InferStatus::non_finite check is the only guard; a kernel that turns NaN into a finite number defeats it). ----
namespace {
const float kNan = std::numeric_limits<float>::quiet_NaN();
const float kInf = std::numeric_limits<float>::infinity();
}  // namespace

TEST(NonFinite, SoftmaxRowWithNanOrPlusInfBecomesAllNanOnEveryPath) {
  const size_t rows = 3, n = 45;  // 2 full 16-lane blocks + a 13-lane tail
  IsaGuard guard;
  for (lk::Isa isa : isas()) {
    lk::set_isa(isa);
    for (float bad : {kNan, kInf}) {
      for (size_t pos : {size_t{0}, size_t{17}, size_t{40}, size_t{44}}) {
        auto s = randn(rows * n, 71, 4.f);
        s[1 * n + pos] = bad;  // row 1 only
        lk::softmax_rows(s.data(), n, rows, n, 0.3f, n, 0);
        for (size_t j = 0; j < n; ++j) {
          EXPECT_TRUE(std::isnan(s[1 * n + j])) << lk::isa_name(isa) << " bad=" << bad << " at " << pos << ", col " << j
                                                << " = " << s[1 * n + j];
          EXPECT_TRUE(std::isfinite(s[0 * n + j]) && std::isfinite(s[2 * n + j])) << "other rows must stay finite";
        }
      }
    }
  }
}

TEST(NonFinite, AttentionWithNanQueryOrKeyIsNanOnEveryPath) {
  const size_t tq = 5, tk = 37, dh = 16;  // one head
  IsaGuard guard;
  for (lk::Isa isa : isas()) {
    lk::set_isa(isa);
    for (int combo = 0; combo < 4; ++combo) {
      const int which = combo % 2;
      const lk::WType type = combo < 2 ? lk::WType::f32 : lk::WType::bf16;
      auto q = randn(tq * dh, 81), k = randn(tk * dh, 82), v = randn(tk * dh, 83);
      if (which == 0) q[2 * dh + 3] = kNan;   // query row 2
      else k[20 * dh + 1] = kNan;             // key 20: every query row sees it
      std::vector<float> kp(lk::k_pack_floats(tk, dh, type)), vp(lk::v_pack_floats(tk, dh, type));
      std::vector<float> scratch(lk::attention_scratch_floats(tk, dh)), out(tq * dh, 0.f);
      if (type == lk::WType::bf16) {
        lk::pack_k(k.data(), dh, 0, dh, reinterpret_cast<uint16_t*>(kp.data()), 0, tk);
        lk::pack_v(v.data(), dh, 0, dh, reinterpret_cast<uint16_t*>(vp.data()), tk, 0, tk);
      } else {
        lk::pack_k(k.data(), dh, 0, dh, kp.data(), 0, tk);
        lk::pack_v(v.data(), dh, 0, dh, vp.data(), tk, 0, tk);
      }
      const auto a = attention_args(q.data(), dh, dh, type, kp.data(), vp.data(), tk, tk, 0, out.data(), 0.25f);
      lk::attention(a, 0, 0, tq, scratch.data());
      for (size_t i = 0; i < tq; ++i) {
        const bool expect_nan = which == 1 || i == 2;
        for (size_t d = 0; d < dh; ++d)
          EXPECT_EQ(std::isfinite(out[i * dh + d]), !expect_nan)
              << lk::isa_name(isa) << (type == lk::WType::bf16 ? " bf16" : " f32") << (which ? " NaN key" : " NaN query") << " row " << i << " = " << out[i * dh + d];
      }
    }
  }
}

TEST(NonFinite, GeluKeepsNanAndInfOnEveryPath) {
  std::vector<float> x = randn(37, 91, 3.f);
  x[0] = kNan;
  x[5] = kInf;
  x[16] = -kInf;
  x[33] = kNan;  // masked tail
  IsaGuard guard;
  for (lk::Isa isa : isas()) {
    lk::set_isa(isa);
    auto g = x;
    lk::gelu(g.data(), g.size());
    EXPECT_TRUE(std::isnan(g[0])) << lk::isa_name(isa);
    EXPECT_EQ(g[5], kInf) << lk::isa_name(isa);
    EXPECT_FALSE(std::isfinite(g[16])) << lk::isa_name(isa);  // −∞·(1 + erf(−∞)) = −∞·0 = NaN, as the scalar
    EXPECT_TRUE(std::isnan(g[33])) << lk::isa_name(isa);
    // The GEMM epilogue GELU: one row of x holding NaN gives a NaN row.
  }
}

TEST(NonFinite, GemmPropagatesNanAndInfFromActivationsAndWeightsOnEveryPath) {
  const size_t m = 9, n = 40, k = 21;
  IsaGuard guard;
  for (auto type : {lk::WType::f32, lk::WType::bf16})
    for (auto op : {lk::Epi::store, lk::Epi::gelu, lk::Epi::add}) {
      auto w = randn(n * k, 101, 0.2f);
      auto x = randn(m * k, 102);
      x[4 * k + 7] = kNan;    // activation row 4
      w[33 * k + 2] = kInf;   // weight row = output column 33 (inf · x ± … is ±inf or NaN)
      std::vector<float> pf(lk::packed_bytes(n, k, 4) / 4);
      std::vector<uint16_t> ph(lk::packed_bytes(n, k, 2) / 2);
      lk::pack_panel16_f32(w.data(), n, k, pf.data());
      lk::pack_panel16_bf16(w.data(), n, k, ph.data());
      const void* data = type == lk::WType::f32 ? static_cast<const void*>(pf.data()) : ph.data();
      const auto p = lk::weight_panels(data, type, n, k);
      const size_t ld16 = (k + 1) / 2 * 2;
      std::vector<uint16_t> x16(m * ld16);
      for (lk::Isa isa : isas()) {
        lk::set_isa(isa);
        lk::to_bf16_rows(x.data(), k, k, x16.data(), ld16, 0, m);
        std::vector<float> y(m * n, 0.f);
        lk::gemm(x.data(), k, x16.data(), ld16, m, p, {op, nullptr, nullptr}, y.data(), n, 0, n);
        for (size_t i = 0; i < m; ++i)
          for (size_t j = 0; j < n; ++j) {
            const bool bad = i == 4 || j == 33;
            EXPECT_EQ(std::isfinite(y[i * n + j]), !bad)
                << lk::isa_name(isa) << " type " << static_cast<int>(type) << " op " << static_cast<int>(op) << " y["
                << i << "][" << j << "] = " << y[i * n + j];
          }
      }
    }
}

TEST(NonFinite, Bf16ConversionKeepsNanAndInfAndOverflowsToInfOnEveryPath) {
  const size_t k = 40;
  std::vector<float> x = randn(k, 111);
  x[0] = kNan;
  x[3] = kInf;
  x[17] = -kInf;
  x[20] = 3.4e38f;    // finite in f32, rounds to +Inf in bf16 (RNE above the largest bf16, 3.3895e38)
  x[21] = -3.4e38f;
  x[35] = kNan;       // scalar tail on the AVX512-BF16 path
  IsaGuard guard;
  for (lk::Isa isa : isas()) {
    lk::set_isa(isa);
    std::vector<uint16_t> h(k);
    lk::to_bf16_rows(x.data(), k, k, h.data(), k, 0, 1);
    EXPECT_TRUE(std::isnan(lk::bf16_to_f32(h[0]))) << lk::isa_name(isa);
    EXPECT_EQ(lk::bf16_to_f32(h[3]), kInf) << lk::isa_name(isa);
    EXPECT_EQ(lk::bf16_to_f32(h[17]), -kInf) << lk::isa_name(isa);
    EXPECT_EQ(lk::bf16_to_f32(h[20]), kInf) << lk::isa_name(isa);
    EXPECT_EQ(lk::bf16_to_f32(h[21]), -kInf) << lk::isa_name(isa);
    EXPECT_TRUE(std::isnan(lk::bf16_to_f32(h[35]))) << lk::isa_name(isa);
  }
}

TEST(NonFinite, NormsAndRopeKeepNan) {
  const size_t n = 24;
  auto x = randn(2 * n, 121);
  x[n + 5] = kNan;
  std::vector<float> w(n, 1.f), b(n, 0.f), y(2 * n);
  lk::layernorm(x.data(), n, y.data(), n, n, 1e-5f, w.data(), b.data(), nullptr, nullptr, 0, 2);
  for (size_t j = 0; j < n; ++j) EXPECT_TRUE(std::isfinite(y[j]) && std::isnan(y[n + j])) << j;
  lk::rmsnorm(x.data(), n, y.data(), n, n, 1e-6f, w.data(), 0, 2);
  for (size_t j = 0; j < n; ++j) EXPECT_TRUE(std::isfinite(y[j]) && std::isnan(y[n + j])) << j;
  // RMSNorm with a NaN scale: only that channel (the kernel must not sanitise it).
  auto w2 = w;
  w2[3] = kNan;
  lk::rmsnorm(x.data(), n, y.data(), n, n, 1e-6f, w2.data(), 0, 1);
  for (size_t j = 0; j < n; ++j) EXPECT_EQ(std::isnan(y[j]), j == 3) << j;
}

// The AVX2+FMA path is selectable (and so tested by every *OnEveryPath / MatchesReference test above) on any x86-64
// CPU that has it, including AVX-512 machines, where it is forced for controllers without AVX-512.
TEST(Isa, EveryPathIsSelectableAndNamed) {
  IsaGuard guard;
  const lk::IsaList l = lk::supported_isas();
  ASSERT_GE(l.count, 1);
  EXPECT_EQ(l.isa[0], lk::Isa::portable);
  EXPECT_EQ(l.isa[l.count - 1], lk::detected_isa());
  for (lk::Isa isa : l) {
    lk::set_isa(isa);
    EXPECT_EQ(lk::active_isa(), isa) << lk::isa_name(isa);
    lk::Isa back{};
    ASSERT_TRUE(lk::isa_from_name(lk::isa_name(isa), back)) << lk::isa_name(isa);
    EXPECT_EQ(back, isa);
  }
#if defined(__x86_64__)
  if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) {
    EXPECT_NE(std::find(l.begin(), l.end(), lk::Isa::avx2), l.end());
  }
  if (!__builtin_cpu_supports("avx512f")) {
    lk::set_isa(lk::Isa::avx512);  // not on this CPU: clamped, never an illegal instruction
    EXPECT_NE(lk::active_isa(), lk::Isa::avx512);
  }
#elif defined(__aarch64__)
  // FEAT_BF16 (qemu -cpu max has it, cortex-a57 does not): listed when the kernel reports it, clamped otherwise.
  const bool bf16 = (getauxval(AT_HWCAP2) & (1UL << 14)) != 0;  // HWCAP2_BF16
  EXPECT_EQ(std::find(l.begin(), l.end(), lk::Isa::neon_bf16) != l.end(), bf16);
  EXPECT_NE(std::find(l.begin(), l.end(), lk::Isa::neon), l.end());
  lk::set_isa(lk::Isa::neon_bf16);
  EXPECT_EQ(lk::active_isa(), bf16 ? lk::Isa::neon_bf16 : lk::Isa::neon);
#endif
  lk::Isa none{};
  EXPECT_FALSE(lk::isa_from_name("avx1024", none));
  EXPECT_FALSE(lk::isa_from_name(nullptr, none));
}

// The roofline probes answer for every multiply-add path the CPU offers, f32 and bf16, on 1 and 2 threads, and
// give no bound for the portable C++ path; the read probe reads a positive bandwidth. (Whether a probe reads the
// peak is a timing question: lewam-kernel-bench warns when a GEMM runs faster than its probe.)
TEST(Probe, EveryMultiplyAddPathHasAPeakAndPortableHasNone) {
  for (lk::Isa isa : isas())
    for (auto type : {lk::WType::f32, lk::WType::bf16})
      for (int threads : {1, 2}) {
        const double g = lk::probe_peak_gflops(isa, type, threads, 0.005);
        if (isa == lk::Isa::portable)
          EXPECT_EQ(g, 0.0);
        else
          EXPECT_TRUE(std::isfinite(g) && g > 0.0) << lk::isa_name(isa) << " type " << static_cast<int>(type)
                                                   << " threads " << threads << ": " << g;
      }
  const double r = lk::probe_read_gbs(size_t{8} << 20, 2, 0.005);
  EXPECT_TRUE(std::isfinite(r) && r > 0.0) << r;
}

// ---- int8 (W8A8) ----
namespace {
// An independent statement of the row quantizer (kernels.h quantize_rows, format::i8_scale / i8_factor): the
// scale, and q = round-half-even(x · 127 / amax) clamped to ±127.
void quantize_ref(const float* x, size_t k, int* q, float* scale) {
  float amax = 0;
  for (size_t j = 0; j < k; ++j) amax = std::max(amax, std::fabs(x[j]));
  *scale = amax >= 1e-30f ? amax / 127.0f : 0.0f;
  const float f = amax >= 1e-30f ? 127.0f / amax : 0.0f;
  for (size_t j = 0; j < k; ++j) q[j] = static_cast<int>(std::clamp(std::nearbyint(x[j] * f), -127.0f, 127.0f));
}
// The operand's value q at (row i, col j) in the active path's form.
int operand_q(const std::vector<uint8_t>& x8, size_t ld, size_t i, size_t j) {
  const uint8_t b = x8[i * ld + j];
  return std::string(lk::i8_path_name()).find("vnni") != std::string::npos ? int{b} - 128
                                                                             : int{static_cast<int8_t>(b)};
}

struct I8Weights {
  std::vector<int8_t> packed;
  std::vector<float> scale;
  std::vector<int32_t> colsum;
  lk::Panels p;
};
I8Weights make_i8(const std::vector<float>& w, size_t n, size_t k) {
  I8Weights r;
  r.packed.resize(lk::packed_bytes(n, k, 1));
  r.scale.resize(n);
  r.colsum.resize(n);
  EXPECT_TRUE(lewam::format::quantize_panel16_i8(w.data(), n, k, r.packed.data(), r.scale.data()));
  lk::i8_column_sums(r.packed.data(), n, k, r.colsum.data());
  r.p = lk::weight_panels(r.packed.data(), lk::WType::i8, n, k);
  r.p.scale = r.scale.data();
  r.p.colsum = r.colsum.data();
  return r;
}
}  // namespace

TEST(Int8, WeightQuantizationIsPerChannelSymmetricRoundHalfEven) {
  // Row 0: amax 127 (factor 1), so the ties 2.5 / 3.5 / -2.5 round to 2 / 4 / -2; row 1 all zero; row 2 random.
  const size_t n = 3, k = 6;
  std::vector<float> w = {127.0f, 2.5f, 3.5f, -2.5f, -127.0f, 0.49f, 0, 0, 0, 0, 0, 0};
  const auto r = randn(k, 5);
  w.insert(w.end(), r.begin(), r.end());
  const I8Weights q = make_i8(w, n, k);
  EXPECT_EQ(q.scale[0], 1.0f);
  EXPECT_EQ(q.scale[1], 0.0f);
  const int want0[6] = {127, 2, 4, -2, -127, 0};
  for (size_t c = 0; c < k; ++c) EXPECT_EQ(lk::packed_at_i8(q.packed.data(), n, k, 0, c), want0[c]) << c;
  for (size_t c = 0; c < k; ++c) EXPECT_EQ(lk::packed_at_i8(q.packed.data(), n, k, 1, c), 0);
  int qr[6];
  float sr;
  quantize_ref(w.data() + 2 * k, k, qr, &sr);
  EXPECT_EQ(q.scale[2], sr);
  int sum = 0;
  for (size_t c = 0; c < k; ++c) {
    EXPECT_EQ(lk::packed_at_i8(q.packed.data(), n, k, 2, c), qr[c]) << c;
    sum += qr[c];
  }
  EXPECT_EQ(q.colsum[2], sum);
  EXPECT_EQ(q.colsum[0], 127 + 2 + 4 - 2 - 127);
  std::vector<float> bad = w;
  bad[7] = std::numeric_limits<float>::infinity();
  std::vector<int8_t> dst(lk::packed_bytes(n, k, 1));
  std::vector<float> s(n);
  EXPECT_FALSE(lewam::format::quantize_panel16_i8(bad.data(), n, k, dst.data(), s.data()));
}

TEST(Int8, RowQuantizationIsTheSameOnEveryPath) {
  const size_t m = 7, k = 37, ld = lk::i8_stride(k);
  std::vector<float> x = randn(m * k, 11, 3.0f);
  for (size_t j = 0; j < k; ++j) x[1 * k + j] = 0.0f;                               // an all-zero row
  for (size_t j = 0; j < k; ++j) x[2 * k + j] = static_cast<float>(j % 9) - 4.5f;  // ties at amax 4.5 ... none exact
  x[3 * k] = 127.0f, x[3 * k + 1] = 0.5f, x[3 * k + 2] = 1.5f, x[3 * k + 3] = -0.5f;  // factor 1: ties 0, 2, -0
  x[4 * k + 5] = std::numeric_limits<float>::quiet_NaN();
  IsaGuard guard;
  for (lk::Isa isa : isas()) {
    lk::set_isa(isa);
    std::vector<uint8_t> x8(m * ld, 0xEE);
    std::vector<float> scale(m, -1.0f);
    lk::quantize_rows(x.data(), k, k, x8.data(), ld, scale.data(), 0, m);
    for (size_t i = 0; i < m; ++i) {
      if (i == 4) {
        EXPECT_TRUE(std::isnan(scale[i])) << lk::isa_name(isa);
        continue;
      }
      int q[64];
      float s;
      quantize_ref(x.data() + i * k, k, q, &s);
      EXPECT_EQ(bits(scale[i]), bits(s)) << lk::isa_name(isa) << " row " << i;
      for (size_t j = 0; j < k; ++j) ASSERT_EQ(operand_q(x8, ld, i, j), q[j]) << lk::isa_name(isa) << " " << i << "," << j;
      for (size_t j = k; j < (k + 3) / 4 * 4; ++j) EXPECT_EQ(operand_q(x8, ld, i, j), 0);
    }
    EXPECT_EQ(operand_q(x8, ld, 3, 1), 0);
    EXPECT_EQ(operand_q(x8, ld, 3, 2), 2);
  }
}

// Exact integer sums on every path; with Epi::store the float epilogue (product of the scales, then the bias) is
// the same two roundings everywhere, so every path equals this reference bit for bit. The other epilogues within
// float rounding of it (the AVX-512 gated residual is one FMA).
TEST(Int8, GemmIsExactOnEveryPathAndEveryShape) {
  const GemmCase cases[] = {{1, 1, 1}, {3, 14, 7}, {8, 32, 64}, {13, 50, 33}, {32, 80, 96}, {17, 48, 128},
                            {9, 16, 5}, {11, 300, 1101}, {32, 144, 1280}, {40, 96, 66}};
  uint32_t seed = 100;
  IsaGuard guard;
  for (const auto& c : cases) {
    const auto w = randn(c.n * c.k, seed++, 1.f / std::sqrt(static_cast<float>(c.k)));
    const auto x = randn(c.m * c.k, seed++);
    const auto bias = randn(c.n, seed++);
    const auto gate = randn(c.n, seed++);
    const auto y0 = randn(c.m * c.n, seed++);
    const I8Weights q = make_i8(w, c.n, c.k);
    std::vector<int> qx(c.m * c.k);
    std::vector<float> sx(c.m);
    for (size_t i = 0; i < c.m; ++i) quantize_ref(x.data() + i * c.k, c.k, qx.data() + i * c.k, &sx[i]);
    for (auto op : {lk::Epi::store, lk::Epi::gelu, lk::Epi::add, lk::Epi::gated_add}) {
      std::vector<float> want = y0;
      for (size_t i = 0; i < c.m; ++i)
        for (size_t j = 0; j < c.n; ++j) {
          int64_t acc = 0;
          for (size_t t = 0; t < c.k; ++t) acc += int64_t{qx[i * c.k + t]} * lk::packed_at_i8(q.packed.data(), c.n, c.k, j, t);
          volatile float prod = static_cast<float>(acc) * (sx[i] * q.scale[j]);  // no FMA with the sum below
          const float v = prod + bias[j];
          float& o = want[i * c.n + j];
          switch (op) {
            case lk::Epi::store: o = v; break;
            case lk::Epi::gelu: o = 0.5f * v * (1.0f + std::erf(v * 0.70710678f)); break;
            case lk::Epi::add: o += v; break;
            case lk::Epi::gated_add: o += gate[j] * v; break;
          }
        }
      const lk::Epilogue ep{op, bias.data(), gate.data()};
      for (lk::Isa isa : isas()) {
        lk::set_isa(isa);
        const size_t ld = lk::i8_stride(c.k);
        std::vector<uint8_t> x8(c.m * ld);
        std::vector<float> xs(c.m);
        lk::quantize_rows(x.data(), c.k, c.k, x8.data(), ld, xs.data(), 0, c.m);
        std::vector<float> got = y0;
        const size_t half = (c.n / 2) / 16 * 16;  // two column ranges, as two threads split it
        lk::gemm_i8(x8.data(), ld, xs.data(), c.m, q.p, ep, got.data(), c.n, 0, half);
        lk::gemm_i8(x8.data(), ld, xs.data(), c.m, q.p, ep, got.data(), c.n, half, c.n);
        const float scale = std::max(1.f, max_abs(want));
        for (size_t i = 0; i < got.size(); ++i) {
          if (op == lk::Epi::store)
            ASSERT_EQ(bits(got[i]), bits(want[i])) << lk::isa_name(isa) << "/" << lk::i8_path_name() << " m=" << c.m
                                                   << " n=" << c.n << " k=" << c.k << " at " << i;
          else
            ASSERT_LE(std::fabs(got[i] - want[i]) / scale, 1e-6f)
                << lk::isa_name(isa) << "/" << lk::i8_path_name() << " op=" << static_cast<int>(op) << " at " << i;
        }
      }
    }
  }
}

TEST(Int8, EveryIntegerDotProductThisCpuHasIsReachable) {
  IsaGuard guard;
  std::vector<std::string> paths;
  for (lk::Isa isa : isas()) {
    lk::set_isa(isa);
    paths.push_back(lk::i8_path_name());
  }
  EXPECT_EQ(paths.front(), "portable");
#if defined(__x86_64__)
  __builtin_cpu_init();
  auto has = [&](const char* p) { return std::find(paths.begin(), paths.end(), p) != paths.end(); };
  if (__builtin_cpu_supports("avx512vnni") && __builtin_cpu_supports("avx512bw") &&
      lk::detected_isa() != lk::Isa::avx2) {
    EXPECT_TRUE(has("avx512vnni"));
  }
  unsigned ea = 0, eb = 0, ec = 0, ed = 0;  // AVX-VNNI: CPUID.(7, 1):EAX bit 4
  if (__builtin_cpu_supports("avx2") && __get_cpuid_count(7, 1, &ea, &eb, &ec, &ed) && ((ea >> 4) & 1u)) {
    EXPECT_TRUE(has("avxvnni"));
  }
#elif defined(__aarch64__)
  auto has = [&](const char* p) { return std::find(paths.begin(), paths.end(), p) != paths.end(); };
  if (getauxval(AT_HWCAP) & HWCAP_ASIMDDP) {
    EXPECT_TRUE(has("sdot"));
  }
  if ((getauxval(AT_HWCAP2) & HWCAP2_I8MM) && lk::detected_isa() == lk::Isa::neon_bf16) {
    EXPECT_TRUE(has("i8mm"));
  }
#endif
}
