#include "lewam/hal/arm_limits.h"

#include <algorithm>
#include <cstdio>

namespace lewam::hal {

namespace {
const char* component_name(int i) {
  static const char* const kNames[kDofPerArm] = {"j1", "j2", "j3", "j4", "j5", "j6", "gripper"};
  return (i >= 0 && i < kDofPerArm) ? kNames[i] : "?";
}
}  // namespace

Status ArmLimits::validate(const char* what) const {
  for (int i = 0; i < kDofPerArm; ++i) {
    const double lo = lower[i], hi = upper[i], st = max_step[i];
    char buf[256];
    if (!std::isfinite(lo) || !std::isfinite(hi) || !(lo < hi)) {
      std::snprintf(buf, sizeof buf, "%s: degenerate limit for %s: lower %.6f >= upper %.6f (or non-finite); refusing to run",
                    what, component_name(i), lo, hi);
      return Status::error(buf);
    }
    if (!std::isfinite(st) || !(st > 0.0)) {
      std::snprintf(buf, sizeof buf, "%s: max_step for %s must be finite and > 0, got %.6f", what, component_name(i), st);
      return Status::error(buf);
    }
  }
  return Status::ok();
}

ArmLimits intersect(const ArmLimits& configured, const std::array<ReportedJointLimit, kJointsPerArm>& reported) {
  ArmLimits out = configured;
  for (int j = 0; j < kJointsPerArm; ++j) {
    if (!reported[j].valid) continue;
    if (!(reported[j].lower < reported[j].upper)) {
      // Corrupted firmware limits: keep them degenerate so validate() refuses to run.
      out.lower[j] = reported[j].lower;
      out.upper[j] = reported[j].upper;
      continue;
    }
    out.lower[j] = std::max(out.lower[j], reported[j].lower);
    out.upper[j] = std::min(out.upper[j], reported[j].upper);
  }
  return out;
}

ClampResult clamp_target(const ArmLimits& lim, const ArmVector& prev, const ArmVector& target,
                         ArmVector& out) noexcept {
  ClampResult r;
  for (int i = 0; i < kDofPerArm; ++i) {
    if (!std::isfinite(target[i])) {
      r.finite = false;
      r.first_bad = static_cast<uint8_t>(i);
      return r;
    }
  }
  for (int i = 0; i < kDofPerArm; ++i) {
    double v = target[i];
    if (v < lim.lower[i]) { v = lim.lower[i]; r.range_clamped = true; }
    if (v > lim.upper[i]) { v = lim.upper[i]; r.range_clamped = true; }
    const double lo = prev[i] - lim.max_step[i], hi = prev[i] + lim.max_step[i];
    if (v < lo) { v = lo; r.step_clamped = true; }
    if (v > hi) { v = hi; r.step_clamped = true; }
    v = std::clamp(v, lim.lower[i], lim.upper[i]);
    out[i] = v;
  }
  return r;
}

}  // namespace lewam::hal
