// CRC32C (Castagnoli, reflected polynomial 0x82F63B78, init/final xor 0xFFFFFFFF).
// x86-64: SSE4.2 crc32 instruction, chosen at run time; aarch64: ARMv8 CRC instructions when the compiler targets
// them; otherwise a slice-by-8 table. The combine function lets the reader verify the whole-file checksum from the
// per-region CRCs it computes anyway, so every byte is read once.
#include <cstring>

#include "lewam/format/file_layout.h"
#include "lewam/format/weight_file.h"

#if defined(__x86_64__) || defined(__i386__)
#include <nmmintrin.h>
#define LEWAM_CRC_X86 1
#endif
#if defined(__aarch64__) && defined(__ARM_FEATURE_CRC32)
#include <arm_acle.h>
#define LEWAM_CRC_ARM 1
#endif

namespace lewam::format {
namespace {

constexpr uint32_t kPoly = 0x82F63B78u;

struct Tables {
  uint32_t t[8][256];
  Tables() {
    for (uint32_t i = 0; i < 256; ++i) {
      uint32_t c = i;
      for (int k = 0; k < 8; ++k) c = (c & 1) ? (c >> 1) ^ kPoly : c >> 1;
      t[0][i] = c;
    }
    for (uint32_t i = 0; i < 256; ++i)
      for (int s = 1; s < 8; ++s) t[s][i] = (t[s - 1][i] >> 8) ^ t[0][t[s - 1][i] & 0xff];
  }
};

const Tables& tables() {
  static const Tables tab;
  return tab;
}

uint32_t raw_table(uint32_t crc, const uint8_t* p, size_t n) {
  const Tables& T = tables();
  while (n >= 8) {
    const uint32_t lo = crc ^ load_u32(p);
    const uint32_t hi = load_u32(p + 4);
    crc = T.t[7][lo & 0xff] ^ T.t[6][(lo >> 8) & 0xff] ^ T.t[5][(lo >> 16) & 0xff] ^ T.t[4][lo >> 24] ^
          T.t[3][hi & 0xff] ^ T.t[2][(hi >> 8) & 0xff] ^ T.t[1][(hi >> 16) & 0xff] ^ T.t[0][hi >> 24];
    p += 8;
    n -= 8;
  }
  while (n--) crc = (crc >> 8) ^ T.t[0][(crc ^ *p++) & 0xff];
  return crc;
}

uint32_t gf2_times(const uint32_t* mat, uint32_t vec) {
  uint32_t sum = 0;
  while (vec) {
    if (vec & 1) sum ^= *mat;
    vec >>= 1;
    ++mat;
  }
  return sum;
}

void gf2_square(uint32_t* sq, const uint32_t* mat) {
  for (int n = 0; n < 32; ++n) sq[n] = gf2_times(mat, mat[n]);
}

// The crc32 instruction has a 3-cycle latency but 1-cycle throughput: run three independent lanes over adjacent
// kLane-byte blocks and merge them with the "append kLane zero bytes" operator (linear over GF(2)).
constexpr size_t kLane = 8192;
struct ShiftOp {
  uint32_t m[32];
  explicit ShiftOp(uint64_t len) {
    for (int i = 0; i < 32; ++i) m[i] = crc32c_combine(1u << i, 0, len);
  }
  uint32_t apply(uint32_t v) const { return gf2_times(m, v); }
};
const ShiftOp& lane_shift() {
  static const ShiftOp op(kLane);
  return op;
}

#if LEWAM_CRC_X86
__attribute__((target("sse4.2"))) uint32_t raw_sse42(uint32_t crc, const uint8_t* p, size_t n) {
#if defined(__x86_64__)
  if (n >= 3 * kLane) {
    const ShiftOp& op = lane_shift();
    while (n >= 3 * kLane) {
      uint64_t c0 = crc, c1 = 0, c2 = 0;
      for (size_t i = 0; i < kLane; i += 8) {
        uint64_t v0, v1, v2;
        std::memcpy(&v0, p + i, 8);
        std::memcpy(&v1, p + kLane + i, 8);
        std::memcpy(&v2, p + 2 * kLane + i, 8);
        c0 = _mm_crc32_u64(c0, v0);
        c1 = _mm_crc32_u64(c1, v1);
        c2 = _mm_crc32_u64(c2, v2);
      }
      crc = op.apply(op.apply(static_cast<uint32_t>(c0)) ^ static_cast<uint32_t>(c1)) ^ static_cast<uint32_t>(c2);
      p += 3 * kLane;
      n -= 3 * kLane;
    }
  }
  uint64_t c = crc;
  while (n >= 8) {
    uint64_t v;
    std::memcpy(&v, p, 8);
    c = _mm_crc32_u64(c, v);
    p += 8;
    n -= 8;
  }
  crc = static_cast<uint32_t>(c);
#endif
  while (n--) crc = _mm_crc32_u8(crc, *p++);
  return crc;
}

bool have_sse42() {
  static const bool v = __builtin_cpu_supports("sse4.2");
  return v;
}
#endif

#if LEWAM_CRC_ARM
uint32_t raw_arm(uint32_t crc, const uint8_t* p, size_t n) {
  if (n >= 3 * kLane) {
    const ShiftOp& op = lane_shift();
    while (n >= 3 * kLane) {
      uint32_t c0 = crc, c1 = 0, c2 = 0;
      for (size_t i = 0; i < kLane; i += 8) {
        uint64_t v0, v1, v2;
        std::memcpy(&v0, p + i, 8);
        std::memcpy(&v1, p + kLane + i, 8);
        std::memcpy(&v2, p + 2 * kLane + i, 8);
        c0 = __crc32cd(c0, v0);
        c1 = __crc32cd(c1, v1);
        c2 = __crc32cd(c2, v2);
      }
      crc = op.apply(op.apply(c0) ^ c1) ^ c2;
      p += 3 * kLane;
      n -= 3 * kLane;
    }
  }
  while (n >= 8) {
    uint64_t v;
    std::memcpy(&v, p, 8);
    crc = __crc32cd(crc, v);
    p += 8;
    n -= 8;
  }
  while (n--) crc = __crc32cb(crc, *p++);
  return crc;
}
#endif

}  // namespace

uint32_t crc32c_table(const void* data, size_t n, uint32_t seed) {
  return ~raw_table(~seed, static_cast<const uint8_t*>(data), n);
}

uint32_t crc32c(const void* data, size_t n, uint32_t seed) {
  const uint8_t* p = static_cast<const uint8_t*>(data);
#if LEWAM_CRC_X86
  if (have_sse42()) return ~raw_sse42(~seed, p, n);
#endif
#if LEWAM_CRC_ARM
  return ~raw_arm(~seed, p, n);
#else
  return ~raw_table(~seed, p, n);
#endif
}

const char* crc32c_impl() {
#if LEWAM_CRC_X86
  if (have_sse42()) return "sse4.2";
#endif
#if LEWAM_CRC_ARM
  return "armv8-crc";
#else
  return "table";
#endif
}

// Appending len_b zero bits to a CRC register is a linear map over GF(2); square-and-multiply over the length.
uint32_t crc32c_combine(uint32_t crc_a, uint32_t crc_b, uint64_t len_b) {
  if (len_b == 0) return crc_a;
  uint32_t even[32], odd[32];
  odd[0] = kPoly;  // operator for one zero bit
  uint32_t row = 1;
  for (int n = 1; n < 32; ++n) {
    odd[n] = row;
    row <<= 1;
  }
  gf2_square(even, odd);  // two zero bits
  gf2_square(odd, even);  // four zero bits
  do {
    gf2_square(even, odd);  // first pass: one zero byte
    if (len_b & 1) crc_a = gf2_times(even, crc_a);
    len_b >>= 1;
    if (len_b == 0) break;
    gf2_square(odd, even);
    if (len_b & 1) crc_a = gf2_times(odd, crc_a);
    len_b >>= 1;
  } while (len_b != 0);
  return crc_a ^ crc_b;
}

}  // namespace lewam::format
