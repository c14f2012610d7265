// Whether a weight file holds random weights (lewam-export --synthetic, the demo model) rather than a trained policy.
// The file format has no provenance field, so the file's own action statistics tell: the synthetic exporter draws
// every action mean as k/1000 - 1 (k in 0..1999) and every std as 0.1 + k/1000 (k in 0..499), stored as float32.
// A trained checkpoint's dataset statistics landing on that grid in all 2 x 14 values has a probability far below
// 1e-50 (each float32 near 1 has ~10^7 neighbours, 1 in ~10^4 of them on the grid). Header-only: lewam-run and its
// test use it.
#pragma once

#include <cmath>
#include <cstddef>
#include <string>

#include "lewam/format/weight_file.h"
#include "lewam/status.h"

namespace lewam::run {

// True when all n means and stds sit on the synthetic exporter's grid (see above).
inline bool synthetic_action_stats(const float* mean, const float* stdev, size_t n) {
  if (n == 0) return false;
  for (size_t i = 0; i < n; ++i) {
    const double m = mean[i], s = stdev[i];
    if (!std::isfinite(m) || !std::isfinite(s)) return false;
    const long long km = std::llround((m + 1.0) * 1000.0), ks = std::llround((s - 0.1) * 1000.0);
    if (km < 0 || km >= 2000 || ks < 0 || ks >= 500) return false;
    if (static_cast<float>(static_cast<double>(km) / 1000.0 - 1.0) != mean[i]) return false;
    if (static_cast<float>(0.1 + static_cast<double>(ks) / 1000.0) != stdev[i]) return false;
  }
  return true;
}

// Opens the file (mapped, checksums not verified: the policy's own load verifies them) and reads its statistics.
inline Result<bool> weights_look_synthetic(const std::string& path) {
  format::OpenOptions o;
  o.verify_checksums = false;
  auto wf = format::WeightFile::open(path, o);
  if (!wf) return Status::error(wf.message());
  const format::TensorView* m = (*wf)->find("action.mean");
  const format::TensorView* s = (*wf)->find("action.std");
  if (!m || !s || m->dtype != format::DType::f32 || s->dtype != format::DType::f32 || m->elements() != s->elements())
    return Status::error(path + ": no float32 action.mean / action.std of one size");
  return synthetic_action_stats(m->f32(), s->f32(), static_cast<size_t>(m->elements()));
}

}  // namespace lewam::run
