#include "lewam/control/schedule.h"

#include <algorithm>
#include <cmath>

namespace lewam::control {

const char* to_string(ScheduleMode m) noexcept {
  switch (m) {
    case ScheduleMode::async: return "async";
    case ScheduleMode::sync: return "sync";
    case ScheduleMode::automatic: return "auto";
  }
  return "?";
}

bool parse_schedule(std::string_view text, ScheduleMode& out) noexcept {
  if (text == "async") out = ScheduleMode::async;
  else if (text == "sync") out = ScheduleMode::sync;
  else if (text == "auto") out = ScheduleMode::automatic;
  else return false;
  return true;
}

namespace {
bool is_gripper(int i) { return (i % hal::kDofPerArm) == hal::kJointsPerArm; }
}  // namespace

void target_to_action(const hal::DualVector& target, const hal::DualVector& obs_state, ActionMode mode,
                      double gripper_scale, float* out14) noexcept {
  for (int i = 0; i < kActionDim; ++i) {
    const size_t u = static_cast<size_t>(i);
    double v = target[u];
    if (mode == ActionMode::delta_joints) v -= obs_state[u];
    if (is_gripper(i)) v /= gripper_scale;
    out14[i] = static_cast<float>(v);
  }
}

GuidanceRows build_async_guidance(const Chunk& old, int64_t old_t0_ns, int64_t new_t_obs_ns,
                                  const hal::DualVector& new_obs_state, ActionMode new_mode, double gripper_scale,
                                  int64_t period_ns, int delay, int horizon, float* target) noexcept {
  GuidanceRows g;
  if (old.id == 0 || old.execute_steps <= 0 || old.horizon <= 0 || horizon <= 0 || !(gripper_scale > 0)) return g;
  horizon = std::min(horizon, kMaxHorizon);
  delay = std::clamp(delay, 0, horizon);
  const int e = std::min(old.execute_steps, old.horizon);
  bool ran_out = false;  // the old chunk runs out before the new one takes over: the arms hold, the plan is void
  int rows = 0;
  for (int k = 0; k < horizon; ++k) {
    int64_t j = action_index_for(old_t0_ns, new_t_obs_ns + static_cast<int64_t>(k) * period_ns, period_ns);
    if (j < 0) j = 0;  // before the old chunk's first action (not expected): its first action
    if (k < delay) {
      // Committed: the loop executes old action j here, or holds its last one once it has run out.
      if (j >= e) {
        j = e - 1;
        ran_out = true;
      }
    } else if (ran_out || j >= old.horizon || (k == 0 && j >= e)) {
      break;  // nothing left of the old plan that the executed trajectory still follows
    }
    target_to_action(action_to_target(old, static_cast<int>(j), gripper_scale), new_obs_state, new_mode,
                     gripper_scale, target + static_cast<size_t>(k) * kActionDim);
    rows = k + 1;
  }
  g.rows = rows;
  g.delay = std::min(delay, rows);
  return g;
}

GuidanceRows build_hold_guidance(const hal::DualVector& held, const hal::DualVector& new_obs_state, ActionMode new_mode,
                                 double gripper_scale, float* target) noexcept {
  GuidanceRows g;
  if (!(gripper_scale > 0)) return g;
  target_to_action(held, new_obs_state, new_mode, gripper_scale, target);
  g.rows = 1;
  g.delay = 1;
  return g;
}

double joint_jump(const hal::DualVector& a, const hal::DualVector& b) noexcept {
  double m = 0.0;
  for (int i = 0; i < kActionDim; ++i) {
    if (is_gripper(i)) continue;
    m = std::max(m, std::fabs(a[static_cast<size_t>(i)] - b[static_cast<size_t>(i)]));
  }
  return m;
}

int64_t camera_aligned_start_ns(int64_t earliest_ns, const int64_t* stamps_ns, int n, int64_t period_ns) noexcept {
  if (period_ns <= 0 || !stamps_ns || n <= 0) return earliest_ns;
  int64_t phase[8];
  int m = 0;
  for (int i = 0; i < n && m < 8; ++i) {
    if (stamps_ns[i] > 0) phase[m++] = stamps_ns[i] % period_ns;
  }
  if (m == 0) return earliest_ns;
  std::sort(phase, phase + m);
  // The gap after phase[i] runs to phase[i + 1] (the last one wraps to phase[0] + P).
  int64_t best_gap = -1, target = 0;
  for (int i = 0; i < m; ++i) {
    const int64_t next = i + 1 < m ? phase[i + 1] : phase[0] + period_ns;
    if (next - phase[i] > best_gap) {
      best_gap = next - phase[i];
      target = (phase[i] + best_gap / 2) % period_ns;
    }
  }
  const int64_t base = earliest_ns - earliest_ns % period_ns + target;  // same grid period as earliest, phase target
  return base >= earliest_ns ? base : base + period_ns;
}

}  // namespace lewam::control
