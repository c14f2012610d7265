// The built-in N(0,1) generator: xoshiro256** seeded by splitmix64, Box–Muller. Allocation-free and deterministic
// for a seed (it does not reproduce PyTorch's CUDA Philox stream; parity tests inject the reference noise).
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>

namespace lewam::model {

class NormalGenerator {
 public:
  explicit NormalGenerator(uint64_t seed = 42) { reseed(seed); }
  void reseed(uint64_t seed) {
    uint64_t x = seed;
    for (auto& s : s_) {
      x += 0x9e3779b97f4a7c15ull;
      uint64_t z = x;
      z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
      z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
      s_[&s - s_] = z ^ (z >> 31);
    }
  }
  // Fills n samples (pairs from one Box–Muller draw; an odd tail discards its partner).
  void fill(float* out, size_t n) {
    for (size_t i = 0; i < n; i += 2) {
      const double u1 = (static_cast<double>(next() >> 11) + 1.0) * 0x1.0p-53;  // (0, 1]
      const double u2 = static_cast<double>(next() >> 11) * 0x1.0p-53;          // [0, 1)
      const double r = std::sqrt(-2.0 * std::log(u1));
      const double a = 6.283185307179586476925 * u2;
      out[i] = static_cast<float>(r * std::cos(a));
      if (i + 1 < n) out[i + 1] = static_cast<float>(r * std::sin(a));
    }
  }

 private:
  static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  uint64_t next() {
    const uint64_t result = rotl(s_[1] * 5, 7) * 9;
    const uint64_t t = s_[1] << 17;
    s_[2] ^= s_[0];
    s_[3] ^= s_[1];
    s_[1] ^= s_[2];
    s_[0] ^= s_[3];
    s_[2] ^= t;
    s_[3] = rotl(s_[3], 45);
    return result;
  }
  uint64_t s_[4] = {};
};

}  // namespace lewam::model
